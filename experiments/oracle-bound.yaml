# The oracle bound: how much does a context that carries the true hidden properties help this generator?
name: oracle-bound
question: How much does a context that carries the true hidden properties help the generator on unseen objects?
budget: >
  2 trainings of 4,000 steps of the cpu preset (32 px, ngf 8, FiLM), one thread each, side by side on
  2 CPU cores (50-70 min each); one evaluation of 10 prior samples per clip (about 5 min on 2 threads).
protocol: >
  Amended on 2026-12-25 before the evaluation ran: the second seed and the two controls (c = 0, c = first
  yaw) moved to experiments/oracle-controls.yaml, which this session's budget could not train; the claims
  here are one training each, and the record's pooled figures (three trainings) are in docs/findings.md.
  LPIPS is left out (--metrics psnr ssim): no claim reads it, and it is most of a swap's time on a CPU.
data:
  omnipush-sim:
    options: --pushes-per-object 100 --workers 2
trainings:
  savp:
    data: omnipush-sim
    options: --model savp --preset cpu --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
  oracle:
    data: omnipush-sim
    options: --model oracle --preset cpu --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
evaluations:
  prediction:
    data: omnipush-sim
    runs: [savp-s0/ema, oracle-s0/ema]
    options: --methods SAVP oracle copy-last-frame --split unseen --samples 10 --horizon 10 20 --clips-per-object 4 --swap --metrics psnr ssim --threads 2
claims:
  oracle_minus_savp_10:
    what: oracle - SAVP, single-sample PSNR over 2 + 10 frames, 80 unseen clips, one training each
    lead: {evaluations: [prediction], method: oracle, reference: SAVP, horizon: 10}
  oracle_minus_savp_20:
    what: oracle - SAVP over 2 + 20 frames, 80 unseen clips, one training each
    lead: {evaluations: [prediction], method: oracle, reference: SAVP, horizon: 20}
  oracle_swap_drop_10:
    what: the oracle's own properties - its twin's over 2 + 10 frames, 80 unseen clips
    swap: {evaluations: [prediction], method: oracle, against: twin, horizon: 10}
