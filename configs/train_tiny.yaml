# Tiny TA-MAPPO run for tests: 2 arms, 1 target, no obstacles, 3-schedule-step episodes.
algo: ta_mappo
scenario: simple
env:
  n_arms: 2
  n_targets: 1
  obstacles: {count: 0}
  schedule: {time_window: 3}
mappo:
  num_envs: 4
  rollout_len: 16
  reset_pool: 2   # 12-step episodes: an env can finish twice in a 16-step rollout
  num_updates: 4
  epochs: 2
  minibatch_size: 64
  hidden: [32, 32]
run:
  seeds: 2
  chunk_updates: 2
  eval_every: 2
  eval_episodes: 2
  gif: true
  gif_frames: 4
