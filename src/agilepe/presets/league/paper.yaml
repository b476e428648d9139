# League for a GPU: 2048 arenas (the train sub-config comes from presets/paper.yaml).
rounds: 6
round_frames: 100000000
plateau_window: 50
plateau_min_iterations: 100
eval_episodes: 512
checkpoint_every: 50
train:
  frames: 200000000
league:
  pool_capacity: 32
