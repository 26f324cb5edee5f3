# Tiny TA-MAPPO run for the tests: 2 arms, 1 target (Task 1: processes of 6, 6 and 1 schedule
# steps), no obstacles, no work point beside the neighbour (target_cross 0), a 30-schedule-step
# (6 s) window, and a small network and batch so that it compiles and runs in seconds.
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
# The tests' evaluations skip the safety layer's monitor pass (tests/test_safety.py compiles and
# tests its lookahead).
safety: {eval_monitor: false}
run:
  seeds: 2
  chunk_updates: 2
  eval_every: 2
  eval_episodes: 2
  gif: true
  gif_frames: 4
