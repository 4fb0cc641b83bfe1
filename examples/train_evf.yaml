# Small CPU recipe for examples/train_evf.py (a few minutes on 2 cores).
seed: 0
preset: cpu
data:
  path: data/example
  objects: [0, 1, 2, 3, 4, 5, 50, 51]   # six seen and two unseen objects of omnipush-sim
  pushes_per_object: 20
  image_size: 64
  workers: 2
overrides:
  optim: {steps: 100, ema_decay: 0.99}   # also keep a moving average of the weights (runs/.../ema)
  log: {checkpoint_every: 50, gif_every: 100}
eval:
  samples: 8
