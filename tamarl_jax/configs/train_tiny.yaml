# Tiny TA-MAPPO run for tests: 2 arms, 1 target (Task 1: processes of 6, 6 and 1 schedule steps),
# no obstacles, no work point beside the neighbour, a 30-schedule-step (6 s) window in which the
# scripted reach controller completes 62 % of the processes (16 layouts, seed 12345).
algo: ta_mappo
scenario: simple
env:
  n_arms: 2
  n_targets: 1
  target_cross: 0.0
  obstacles: {count: 0}
  schedule: {time_window: 30}
mappo:
  num_envs: 4
  rollout_len: 16
  num_updates: 4
  epochs: 2
  minibatch_size: 64
  hidden: [32, 32]
# the tests' evaluations skip the safety layer's monitor pass (its lookahead is compiled and
# tested in tests/test_safety.py)
safety: {eval_monitor: false}
run:
  seeds: 2
  chunk_updates: 2
  eval_every: 2
  eval_episodes: 2
  gif: true
  gif_frames: 4
