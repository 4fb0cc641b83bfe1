# examples/model_based_loop.py: collect pushes -> store them -> train the world model -> plan -> collect again.
# Any field can be overridden on the command line as key=value (e.g. collector.iterations=20 out=runs/mbl);
# --tiny first applies the `tiny` block at the bottom (a CPU smoke run of about a minute).
seed: 0
out: runs/model-based-loop        # the run: data/ (the replay buffer's shards), logs/, checkpoint.pt (a fresh dir)
threads: null                     # torch's CPU threads (null: torch's default)

env:                              # one PushingEnv per object, batched (SerialEnv)
  objects: [50, 51]               # catalogue ids (omnipush-sim: 0-49 seen, 50-69 unseen)
  image_size: 64                  # rendered frame side; the shards store frames at this size
  goal_radius: 0.05               # m from the start to each episode's random goal
  pushes_per_episode: 5           # env steps (one push each) before the env is reset

collector:
  iterations: 8                   # collector batches; each is followed by world-model updates
  random_iterations: 2            # the first batches push at random (init_random_frames), then the MPC policy
  episodes_per_iteration: 1       # episodes of each env per batch

replay_buffer:                    # EpisodicStorage over out/data: a query clip and a support set of the same object
  batch_size: 8                   # B
  clip_length: 10                 # T, query frames (context_frames of them given)
  support_size: 3                 # M, support clips per query (disjoint from it)
  support_length: 10              # T_s, frames per support clip (10: the policy's online support videos)

model:                            # make_world_model's options (evf_rl.config.ModelConfig's fields)
  kind: evf                       # evf | savp | oracle
  image_size: 32                  # the model's frame side (a divisor of env.image_size; frames are area-averaged)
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
  beta_warmup_steps: 0
  free_nats: 0.0

optimization:
  lr: 1.0e-3                      # Adam
  grad_clip: 10.0                 # global gradient-norm clip
  updates_per_iteration: 100      # set-ELBO steps after each collector batch
  compile: false                  # torch.compile the world model's repeated graphs (minutes on a CPU; a C++ compiler)

planner:                          # VisualMPCPolicy's CEM (paper: 200 candidates, the 10 best)
  planning_horizon: 1             # pushes per plan
  num_candidates: 200
  top_k: 10
  optim_steps: 3

logger:
  backend: csv                    # csv | tensorboard | wandb | mlflow (each but csv needs its extra)
  log_every: 10                   # updates between scalar logs

tiny:                             # --tiny: every size cut so the whole loop runs on 2 CPU cores in about a minute
  threads: 1                      # tensors this small gain nothing from a second thread (and lose a lot on a busy machine)
  env: {image_size: 32, pushes_per_episode: 3}
  collector: {iterations: 3, random_iterations: 1}
  replay_buffer: {batch_size: 2, clip_length: 6, support_size: 2}
  model: {image_size: 16, ngf: 4, z_dim: 2, context_dim: 2, nef: 4, encoder_conv_channels: [4, 4, 4, 4],
          encoder_feature_dim: 4, encoder_hidden_dim: 4}
  optimization: {updates_per_iteration: 4}
  planner: {num_candidates: 8, top_k: 2, optim_steps: 1}
  logger: {log_every: 2}
