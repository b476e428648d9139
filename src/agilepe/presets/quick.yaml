# quick: trains in minutes on a 2-core laptop CPU (about 45 k frames/s here).
frames: 8000000            # first stage, per role
checkpoint_every: 25
net:
  actor_hidden: [128, 128]
  critic_hidden: [128, 128]
  log_std_init: -1.0
ppo:
  num_envs: 256
  num_steps: 64
  epochs: 4
  minibatches: 4
  learning_rate: 0.0003
  lr_schedule: constant
curriculum:
  mode: schedule
  anneal_frames: 4000000
convergence:              # a noisy metric "plateaus" early: demand enough full-curriculum iterations
  window: 30
  min_iterations: 150
refine:
  frames: 2000000
  smooth_weight: 0.3
