# Is the per-frame latent z used, and what does best-of-N then measure? Pre-registered on 2026-12-25.
name: stochastic-latent
question: Does the generator use its stochastic latent z, and can free bits on KL(z) restore it?
budget: >
  One training of 4,000 steps of the cpu preset with free bits on KL(z) (1 nat per predicted frame), one
  thread (about 35 min), beside the oracle-bound spec's SAVP; one evaluation of 10 prior samples per clip.
protocol: >
  KL(z) per predicted frame is read from each run's training log (the mean of the last logging window)
  and from the evaluation (the posterior's KL on the unseen clips). The latent counts as used when
  best-of-10 PSNR exceeds the single sample with a paired interval excluding 0. Free bits is the lever
  tried first; a lower beta or a longer warm-up is tried only if free bits leaves KL(z) below 0.1 nats.
imports: [oracle-bound]
trainings:
  savp-free-bits:
    data: omnipush-sim
    options: --model savp --preset cpu --free-nats 1.0 --ema-decay 0.999 --threads 1
    seeds: [0]
    steps: 4000
    pretrained: [0]
evaluations:
  best-of-n:
    data: omnipush-sim
    runs: [savp-s0/ema, savp-free-bits-s0/ema]
    options: --methods SAVP --split unseen --samples 10 --horizon 10 20 --clips-per-object 4 --threads 2
