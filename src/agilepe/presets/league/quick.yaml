# League on a 2-core CPU: the train sub-config comes from presets/quick.yaml.
rounds: 4
round_frames: 2000000      # per role per round (each role trains on half the arenas)
plateau_window: 10
plateau_min_iterations: 40
eval_episodes: 128
checkpoint_every: 50
train:
  frames: 10000000         # warm-up budget per role
  curriculum:
    anneal_frames: 4000000
  convergence:             # the warm-up stops at a plateau, but not before it has learned
    window: 30
    min_iterations: 150
league:
  pool_capacity: 16
