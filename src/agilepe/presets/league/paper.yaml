# League for a GPU: 2048 arenas (the train sub-config comes from presets/paper.yaml).
rounds: 6
round_frames: 100000000
plateau_window: 50
plateau_min_iterations: 100
eval_episodes: 512
checkpoint_every: 50
train:
  # The warm-up (and the scripted share) plays every registered script of the other role in
  # both perceptions, not one: README, "Against opponents outside the league".
  evader_opponent: scripted:evaders
  pursuer_opponent: scripted:pursuers
  frames: 200000000
league:
  scripted_share: 0.25     # fsp/pfsp: a quarter of the arenas keep playing the scripted population
  evader_magnet: 1.0       # fsp/pfsp: the learning evader is pulled towards its warm-up (README)
  exploiter: evader        # fsp/pfsp: an evader trains only against the current pursuer and
  exploiter_init: warmup   #   from the warm-up evader; joins the evader pool each round (README)
  pool_capacity: 32
