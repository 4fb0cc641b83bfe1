# The paper's gradient-based adaptation baselines against SAVP, on the same unseen clips and support sets.
name: baselines
question: Do SAVP finetuned on the support set (SAVP-F) and SAVP meta-trained with first-order MAML (SAVP-MAML) predict unseen objects better than SAVP?
budget: >
  One meta-training of 40 first-order MAML steps from the averaged SAVP (5 Adam inner steps at 5e-4, the
  test-time rule; about 5 min on one thread); one evaluation that finetunes each model on each of the 20
  unseen objects' support sets (about 5 min on 2 threads).
imports: [oracle-bound]
trainings:
  savp-maml:
    data: omnipush-sim
    options: --model savp --preset cpu --meta fomaml --inner-steps 5 --threads 1
    init_from: savp-s0/ema
    seeds: [0]
    steps: 40
    pretrained: [0]
evaluations:
  adaptation:
    data: omnipush-sim
    runs: [savp-s0/ema, savp-maml-s0]
    options: --methods SAVP SAVP-F SAVP-MAML --split unseen --samples 1 --horizon 10 20 --clips-per-object 4 --finetune-steps 5 --finetune-lr 5e-4 --threads 2
claims:
  savp_f_minus_savp_10:
    what: SAVP-F (5 Adam steps on the support set) - SAVP, single-sample PSNR over 2 + 10 frames, 80 unseen clips
    lead: {evaluations: [adaptation], method: SAVP-F, reference: SAVP, horizon: 10}
  savp_maml_minus_savp_10:
    what: SAVP-MAML (the same adaptation after first-order meta-training) - SAVP over 2 + 10 frames
    lead: {evaluations: [adaptation], method: SAVP-MAML, reference: SAVP, horizon: 10}
