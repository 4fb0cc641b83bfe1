# Visual MPC at the paper's protocol: does a context help push unseen objects to their goals?
name: control
question: At the paper's CEM budget, does a world model with a context re-position unseen objects closer to their goals than SAVP?
budget: >
  20 re-positioning episodes on the 20 unseen objects (goals 9 cm away, at most 4 pushes), CEM with 200
  samples refit to the best 10 in 3 iterations, replanning after every push; one process per learned
  model, one thread each.
protocol: >
  Not run to the end on 2026-12-25: beside three evaluations on 2 cores it had finished the first object's
  no-motion, SAVP and oracle episodes after 21 minutes (of 20 objects x 5 methods), and was stopped; its
  journal resumes a cut-off run. The record's control tables are in docs/findings.md.
imports: [oracle-bound, evf-end-to-end]
evaluations:
  reposition:
    command: plan
    data: omnipush-sim
    runs: [savp-s0/ema, oracle-s0/ema, evf-warm-s0/ema]
    options: --methods no-motion SAVP oracle EVF simulator --task reposition --split unseen --seeds 1 --objects-per-seed 20 --max-pushes 4 --num-candidates 200 --top-k 10 --optim-steps 3 --threads 2
claims:
  control_oracle_over_savp:
    what: the oracle's mean final distance to the goal / SAVP's, paired over 20 unseen episodes
    ratio: {evaluation: reposition, method: oracle, reference: SAVP, metric: final_error_mm}
  control_evf_over_savp:
    what: end-to-end EVF's (the evf-end-to-end pick, seed 0) mean final distance to the goal / SAVP's, paired over 20 unseen episodes
    ratio: {evaluation: reposition, method: EVF, reference: SAVP, metric: final_error_mm}
