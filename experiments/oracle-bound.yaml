# The oracle bound and its controls: how much do the true hidden properties help this generator?
name: oracle-bound
question: How much does a context that carries the true hidden properties help the generator on unseen objects?
budget: >
  6 trainings of 4,000 steps of the cpu preset (32 px, ngf 8, FiLM), one thread each, two side by side
  on 2 CPU cores (about 30-35 min each); 2 evaluations of about 5 min.
data:
  omnipush-sim:
    options: --pushes-per-object 100 --workers 2
trainings:
  savp:
    data: omnipush-sim
    options: --model savp --preset cpu --ema-decay 0.999 --threads 1
    seeds: [0, 1]
    steps: 4000
    pretrained: [0]
  oracle:
    data: omnipush-sim
    options: --model oracle --preset cpu --ema-decay 0.999 --threads 1
    seeds: [0, 1]
    steps: 4000
    pretrained: [0]
  oracle-constant:   # control: the same model and recipe with c = 0 for every object
    data: omnipush-sim
    options: --model oracle --preset cpu --oracle-properties constant --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
  oracle-pose:       # control: c = (cos, sin) of the first frame's yaw, no property
    data: omnipush-sim
    options: --model oracle --preset cpu --oracle-properties pose --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
evaluations:
  prediction-s0:
    data: omnipush-sim
    runs: [savp-s0/ema, oracle-s0/ema, oracle-constant-s0/ema, oracle-pose-s0/ema]
    options: --methods SAVP oracle --split unseen --samples 10 --horizon 10 20 --clips-per-object 4 --swap --threads 2
  prediction-s1:
    data: omnipush-sim
    runs: [savp-s1/ema, oracle-s1/ema]
    options: --methods SAVP oracle --split unseen --samples 10 --horizon 10 20 --clips-per-object 4 --swap --threads 2
claims:
  oracle_minus_savp_10:
    what: oracle - SAVP, single-sample PSNR over 2 + 10 frames, 80 unseen clips, pooled over 2 trainings
    lead: {evaluations: [prediction-s0, prediction-s1], method: oracle, reference: SAVP, horizon: 10}
  oracle_minus_savp_20:
    what: oracle - SAVP over 2 + 20 frames, pooled over 2 trainings
    lead: {evaluations: [prediction-s0, prediction-s1], method: oracle, reference: SAVP, horizon: 20}
  oracle_constant_minus_savp_10:
    what: "control c = 0: - SAVP over 2 + 10 frames"
    lead: {evaluations: [prediction-s0], method: oracle (oracle-constant-s0), reference: SAVP, horizon: 10}
  oracle_pose_minus_savp_10:
    what: "control c = first yaw: - SAVP over 2 + 10 frames"
    lead: {evaluations: [prediction-s0], method: oracle (oracle-pose-s0), reference: SAVP, horizon: 10}
  oracle_swap_drop_10:
    what: oracle own - twin's properties over 2 + 10 frames (seed 0)
    swap: {evaluation: prediction-s0, method: oracle (oracle-s0), against: twin, horizon: 10}
