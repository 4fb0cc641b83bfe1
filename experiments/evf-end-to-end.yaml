# Issue: EVF trained end to end with the set-ELBO ignores its context. Which lever makes it use c on
# unseen objects, and what is c then worth? Pre-registered on 2026-12-25 before any of these trainings.
name: evf-end-to-end
question: Which change makes EVF, trained end to end with the set-ELBO, use its context on unseen objects?
budget: >
  7 EVF trainings (6 of 4,000 steps, one of 1,000 steps on a two-stage start), one thread each, two side
  by side on 2 CPU cores (about 35 min each), beside the oracle-bound spec's SAVP and oracle (seeds 0, 1).
protocol: >
  Phase 1, seed 0: the control (today's recipe, sampled c) and four levers. Phase 2: the lever with the
  largest seed-0 unseen swap drop (own - twin's support, 2 + 10 frames; ties broken by EVF - SAVP) and the
  control are trained again with seed 1, and the claims pool the two trainings. Seed 1 alone is reported
  beside the pooled figure, since seed 0 chose the lever. The winner becomes the default of the evf model
  only if its pooled swap-drop interval excludes 0 and EVF - SAVP is not below the control's.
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
    seeds: [0, 1]
    steps: 4000
  evf-mean:           # lever 1: c = its mean in training too (no sampling noise)
    data: omnipush-sim
    options: --model evf --preset cpu --experience-encoder track --context-query --context-mode mean --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
  evf-teacher:        # lever 2: lever 1 + the teacher head (c regresses the true properties; training only)
    data: omnipush-sim
    options: --model evf --preset cpu --experience-encoder track --context-query --context-mode mean --property-weight 1 --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
  evf-teacher-900:    # lever 3: lever 2 on 900 training objects instead of 50
    data: omnipush-sim-900
    options: --model evf --preset cpu --experience-encoder track --context-query --context-mode mean --property-weight 1 --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
  evf-warm:           # lever 4: the two-stage EVF on oracle-s0 (encoder regressed onto its c), then end to end
    data: omnipush-sim
    options: --model evf --preset cpu --experience-encoder track --context-query --context-mode mean --context-dim 4 --ema-decay 0.999 --threads 1
    init_from: evf-two-stage-s0
    seeds: [0]
    steps: 1000
evaluations:
  levers-s0:
    data: omnipush-sim
    runs: [savp-s0/ema, oracle-s0/ema, evf-sample-s0/ema, evf-mean-s0/ema, evf-teacher-s0/ema, evf-teacher-900-s0/ema, evf-warm-s0/ema]
    options: --methods SAVP oracle EVF --split unseen --samples 10 --horizon 10 20 --clips-per-object 4 --swap --threads 2
  levers-seen-s0:
    data: omnipush-sim
    runs: [evf-sample-s0/ema, evf-mean-s0/ema, evf-teacher-s0/ema, evf-teacher-900-s0/ema, evf-warm-s0/ema]
    options: --methods EVF --split seen --samples 1 --horizon 10 --clips-per-object 4 --swap --threads 2
