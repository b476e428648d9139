# paper: the paper's 2048 parallel arenas, for a GPU.
frames: 500000000          # first stage, per role
checkpoint_every: 50
net:
  actor_hidden: [256, 256]
  critic_hidden: [256, 256]
  log_std_init: -1.0
ppo:
  num_envs: 2048
  num_steps: 64
  epochs: 4
  minibatches: 8
  learning_rate: 0.0003
  lr_schedule: constant
curriculum:
  mode: schedule
  anneal_frames: 200000000
convergence:
  window: 50
  min_iterations: 100
refine:
  frames: 100000000
  smooth_weight: 0.3
