# Issue: EVF trained end to end with the set-ELBO ignores its context. Which lever makes it use c on
# unseen objects, and what is c then worth? Pre-registered on 2026-12-25 before any of these trainings.
name: evf-end-to-end
question: Which change makes EVF, trained end to end with the set-ELBO, use its context on unseen objects?
budget: >
  7 EVF trainings (6 of 4,000 steps, one of 1,000 steps on a two-stage start), one thread each, two side
  by side on 2 CPU cores (about 35 min each), beside the oracle-bound spec's SAVP and oracle.
protocol: >
  Phase 1, seed 0: the control (today's recipe, sampled c) and four levers. Phase 2: the lever with the
  largest seed-0 unseen swap drop (own - twin's support, 2 + 10 frames; ties broken by EVF - SAVP) and the
  control are trained again with seed 1, and the claims pool the two trainings. Seed 1 alone is reported
  beside the pooled figure, since seed 0 chose the lever. The winner becomes the default of the evf model
  only if its pooled swap-drop interval excludes 0 and EVF - SAVP is not below the control's.
  Amended before any evaluation ran (2026-12-25, 15:00): the lever evaluations draw 1 prior sample per clip
  instead of 10, since every claim here is single-sample or a swap (best-of-N is the stochastic-latent
  spec's question); this saves the machine 9 of 10 rollouts.
  Amended before any evaluation ran (2026-12-25, 15:35): the control's seed-0 evaluation is its own (control-s0, on the same clips), as is evf-teacher-900's (teacher-900-s0),
  so that the finished levers can be scored while those two train; no lever figure reads LPIPS, so the
  later lever evaluations leave it out (--metrics psnr ssim; the PSNR figures are those of a full run); the two-stage EVF is scored beside the levers (it is the bound an end-to-end EVF is compared with).
  Phase 2 was not run (2026-12-25, 16:20): on 2 cores the seed-0 evaluations ran beside two trainings and
  ended too late for two more 4,000-step trainings in the session; the control's seed 1 was stopped at 670
  steps and deleted. Every claim here is therefore seed 0 alone, and no lever became the default.
imports: [oracle-bound]
data:
  omnipush-sim:
    options: --pushes-per-object 100 --workers 2
  omnipush-sim-900:   # 900 seen objects of the larger catalogue (none shares a shape with the 20 unseen ones)
    options: --catalogue omnipush-sim:1260 --split seen --pushes-per-object 20 --workers 2
trainings:
  evf-sample:         # the control: the command as it stood (c drawn from E(c|S) in training)
    data: omnipush-sim
    options: --model evf --preset cpu --experience-encoder track --context-query --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
  evf-mean:           # lever 1: c = its mean in training too (no sampling noise)
    data: omnipush-sim
    options: --model evf --preset cpu --experience-encoder track --context-query --context-mode mean --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
  evf-teacher:        # lever 2: lever 1 + the teacher head (c regresses the true properties; training only)
    data: omnipush-sim
    options: --model evf --preset cpu --experience-encoder track --context-query --context-mode mean --property-weight 1 --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
  evf-teacher-900:    # lever 3: lever 2 on 900 training objects instead of 50
    data: omnipush-sim-900
    options: --model evf --preset cpu --experience-encoder track --context-query --context-mode mean --property-weight 1 --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
  evf-two-stage:      # stage 2 of the two-stage build: E(c|S) regressed onto oracle-s0's c, in front of its generator
    data: omnipush-sim
    two_stage: {oracle: oracle-s0/ema}
    seeds: [0]
    steps: 4000
    pretrained: [0]
  evf-warm:           # lever 4: the two-stage EVF on oracle-s0 (encoder regressed onto its c), then end to end
    data: omnipush-sim
    options: --model evf --preset cpu --experience-encoder track --context-query --context-mode mean --context-dim 4 --ema-decay 0.999 --threads 1
    init_from: evf-two-stage-s0
    seeds: [0]
    steps: 1000
    pretrained: [0]
evaluations:
  levers-s0:
    data: omnipush-sim
    runs: [savp-s0/ema, oracle-s0/ema, evf-mean-s0/ema, evf-teacher-s0/ema, evf-warm-s0/ema, evf-two-stage-s0]
    options: --methods SAVP oracle EVF --split unseen --samples 1 --horizon 10 20 --clips-per-object 4 --swap --threads 2
  teacher-900-s0:
    data: omnipush-sim
    runs: [savp-s0/ema, evf-teacher-900-s0/ema]
    options: --methods SAVP EVF --split unseen --samples 1 --horizon 10 20 --clips-per-object 4 --swap --metrics psnr ssim --threads 2
  control-s0:
    data: omnipush-sim
    runs: [savp-s0/ema, evf-sample-s0/ema]
    options: --methods SAVP EVF --split unseen --samples 1 --horizon 10 20 --clips-per-object 4 --swap --metrics psnr ssim --threads 2
  levers-seen-s0:
    data: omnipush-sim
    runs: [evf-mean-s0/ema, evf-teacher-s0/ema, evf-teacher-900-s0/ema, evf-warm-s0/ema]
    options: --methods EVF --split seen --samples 1 --horizon 10 --clips-per-object 4 --swap --metrics psnr ssim --threads 2
claims:
  evf_end_to_end_swap_drop_10:
    what: "end-to-end EVF, the protocol's pick (warm start from the two-stage EVF, then 1,000 end-to-end steps with c = its mean): own - twin's support set over 2 + 10 frames, 80 unseen clips, seed 0"
    swap: {evaluations: [levers-s0], method: EVF (evf-warm), against: twin, horizon: 10}
  evf_end_to_end_minus_savp_10:
    what: that EVF - SAVP, single-sample PSNR over 2 + 10 frames, 80 unseen clips, seed 0
    lead: {evaluations: [levers-s0], method: EVF (evf-warm), reference: SAVP, horizon: 10}
  evf_end_to_end_minus_savp_20:
    what: that EVF - SAVP over 2 + 20 frames, 80 unseen clips, seed 0
    lead: {evaluations: [levers-s0], method: EVF (evf-warm), reference: SAVP, horizon: 20}
  evf_end_to_end_share_20:
    what: that EVF's share of the oracle's gain over SAVP, 2 + 20 frames, seed 0
    share: {evaluations: [levers-s0], method: EVF (evf-warm), oracle: oracle, reference: SAVP, horizon: 20}
  evf_mean_c_swap_drop_10:
    what: "lever 1 alone (c = its mean in training, 4,000 end-to-end steps): own - twin's support over 2 + 10, seed 0"
    swap: {evaluations: [levers-s0], method: EVF (evf-mean), against: twin, horizon: 10}
  evf_sampled_c_swap_drop_10:
    what: "the control (sampled c, the paper's recipe): own - twin's support over 2 + 10, seed 0"
    swap: {evaluations: [control-s0], method: EVF (evf-sample), against: twin, horizon: 10}
  evf_two_stage_minus_savp_10:
    what: the two-stage EVF (its encoder regressed onto the oracle's c, the oracle's generator) - SAVP over 2 + 10, seed 0
    lead: {evaluations: [levers-s0], method: EVF (evf-two-stage), reference: SAVP, horizon: 10}
  evf_two_stage_swap_drop_10:
    what: the two-stage EVF's own - twin's support over 2 + 10 frames, seed 0
    swap: {evaluations: [levers-s0], method: EVF (evf-two-stage), against: twin, horizon: 10}
  evf_teacher_swap_drop_10:
    what: "lever 2 (c = its mean + the teacher head, 4,000 end-to-end steps from scratch): own - twin's support over 2 + 10, seed 0"
    swap: {evaluations: [levers-s0], method: EVF (evf-teacher), against: twin, horizon: 10}
  evf_teacher_minus_savp_20:
    what: lever 2 - SAVP over 2 + 20 frames, 80 unseen clips, seed 0
    lead: {evaluations: [levers-s0], method: EVF (evf-teacher), reference: SAVP, horizon: 20}
