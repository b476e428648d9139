# League on a 2-core CPU: the train sub-config comes from presets/quick.yaml.
rounds: 4
round_frames: 2000000      # per role per round (each role trains on half the arenas)
plateau_window: 10
plateau_min_iterations: 40
eval_episodes: 128
checkpoint_every: 50
train:
  # The warm-up (and the scripted share) plays every registered script of the other role in
  # both perceptions, not one: README, "Against opponents outside the league".
  evader_opponent: scripted:evaders
  pursuer_opponent: scripted:pursuers
  frames: 10000000         # warm-up budget per role
  curriculum:
    anneal_frames: 4000000
  convergence:             # the warm-up stops at a plateau, but not before it has learned
    window: 30
    min_iterations: 150
league:
  scripted_share: 0.25     # fsp/pfsp: a quarter of the arenas keep playing the scripted population
  evader_magnet: 1.0       # fsp/pfsp: the learning evader is pulled towards its warm-up (README)
  exploiter: evader        # fsp/pfsp: an evader trains only against the current pursuer and
  exploiter_init: warmup   #   from the warm-up evader; joins the evader pool each round (README)
  pool_capacity: 16
