# The oracle bound's replication and controls (pre-registered; not trained in the session that wrote it).
name: oracle-controls
question: Does the oracle's lead over SAVP replicate in a second seed, and does it vanish when c carries no property?
budget: >
  4 trainings of 4,000 steps of the cpu preset, one thread each, two side by side on 2 CPU cores (50-70 min
  each); 2 evaluations of about 5 min.
imports: [oracle-bound]
trainings:
  savp:
    data: omnipush-sim
    options: --model savp --preset cpu --ema-decay 0.999 --threads 1
    seeds: [1]
    steps: 4000
  oracle:
    data: omnipush-sim
    options: --model oracle --preset cpu --ema-decay 0.999 --threads 1
    seeds: [1]
    steps: 4000
  oracle-constant:   # control: the same model and recipe with c = 0 for every object
    data: omnipush-sim
    options: --model oracle --preset cpu --oracle-properties constant --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
  oracle-pose:       # control: c = (cos, sin) of the first frame's yaw, no property
    data: omnipush-sim
    options: --model oracle --preset cpu --oracle-properties pose --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
evaluations:
  controls-s0:
    data: omnipush-sim
    runs: [savp-s0/ema, oracle-s0/ema, oracle-constant-s0/ema, oracle-pose-s0/ema]
    options: --methods SAVP oracle --split unseen --samples 10 --horizon 10 20 --clips-per-object 4 --swap --threads 2
  replication-s1:
    data: omnipush-sim
    runs: [savp-s1/ema, oracle-s1/ema]
    options: --methods SAVP oracle --split unseen --samples 10 --horizon 10 20 --clips-per-object 4 --swap --threads 2
claims:
  oracle_minus_savp_10_pooled:
    what: oracle - SAVP, single-sample PSNR over 2 + 10 frames, 80 unseen clips, pooled over seeds 0 and 1
    lead: {evaluations: [controls-s0, replication-s1], method: oracle (oracle), reference: SAVP, horizon: 10}
  oracle_constant_minus_savp_10:
    what: "control c = 0: - SAVP over 2 + 10 frames"
    lead: {evaluations: [controls-s0], method: oracle (oracle-constant-s0), reference: SAVP, horizon: 10}
  oracle_pose_minus_savp_10:
    what: "control c = first yaw: - SAVP over 2 + 10 frames"
    lead: {evaluations: [controls-s0], method: oracle (oracle-pose-s0), reference: SAVP, horizon: 10}
