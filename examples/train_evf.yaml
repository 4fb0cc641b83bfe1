# examples/train_evf.py: generate pushes -> train EVF with the set-ELBO -> score its imagined futures on unseen objects.
# Any field can be overridden on the command line as key=value (e.g. optimization.steps=2000 out=runs/my-evf);
# --tiny first applies the `tiny` block at the bottom (a CPU smoke run of about a minute).
seed: 0
out: runs/example-evf             # the run: checkpoint.pt (resumed from if present), logs/, example.gif
threads: 1                        # torch's CPU threads (null: torch's default); 1 suits these small models

data:                             # simulated pushes (evf_rl.data.generate_dataset; objects already done are kept)
  path: data/example
  objects: [0, 1, 2, 3, 4, 5, 50, 51]   # six seen and two unseen objects of omnipush-sim (0-49 seen, 50-69 unseen)
  pushes_per_object: 20
  image_size: 64                  # stored frame side
  workers: 2                      # generator processes

replay_buffer:                    # EpisodicStorage over the seen objects' shards
  batch_size: 8                   # B, query clips per batch (all of one object)
  clip_length: 10                 # T, query frames (context_frames of them given)
  support_size: 3                 # M, support clips per query (disjoint from it)
  support_length: 10              # T_s, frames per support clip

model:                            # make_world_model's options (evf_rl.config.ModelConfig's fields)
  kind: evf                       # evf | savp | oracle
  image_size: 32                  # the model's frame side (a divisor of data.image_size; frames are area-averaged)
  ngf: 8
  z_dim: 8
  context_dim: 5
  conditioning: film
  context_query: true
  lstm_kernel_size: 3
  nef: 16
  encoder_conv_channels: [8, 16, 16, 16]
  encoder_feature_dim: 32
  encoder_hidden_dim: 32

loss:                             # SetELBOLoss's options
  beta: 1.0e-3                    # weight of KL(z)
  gamma: 1.0e-3                   # weight of KL(c) before the 1/|D| rescaling
  beta_warmup_steps: 50           # linear ramp of beta from 0
  free_nats: 0.0

optimization:
  lr: 1.0e-3                      # Adam
  grad_clip: 10.0                 # global gradient-norm clip
  steps: 100                      # set-ELBO steps in total (a resumed run trains up to this)
  compile: false                  # torch.compile the world model's repeated graphs (minutes on a CPU; a C++ compiler)

logger:
  backend: csv                    # csv | tensorboard | wandb | mlflow (each but csv needs its extra)
  log_every: 10                   # steps between scalar logs
  checkpoint_every: 50            # steps between checkpoints (one is always written at the end)

eval:                             # best-of-N of prior samples on unseen objects' clips
  batch: 4                        # query clips
  samples: 8                      # N prior samples per clip
  metrics: [psnr, ssim, lpips]

tiny:                             # --tiny: every size cut so the whole recipe runs on 2 CPU cores in about a minute
  data: {objects: [0, 1, 50], pushes_per_object: 4, image_size: 32, workers: 1}
  replay_buffer: {batch_size: 2, clip_length: 6, support_size: 2, support_length: 6}
  model: {image_size: 16, ngf: 4, z_dim: 2, context_dim: 2, nef: 4, encoder_conv_channels: [4, 4, 4, 4],
          encoder_feature_dim: 4, encoder_hidden_dim: 4}
  loss: {beta_warmup_steps: 0}
  optimization: {steps: 4}
  logger: {log_every: 2, checkpoint_every: 2}
  eval: {batch: 2, samples: 2, metrics: [psnr, ssim]}
