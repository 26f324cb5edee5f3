# One-hour TA-MAPPO run from scratch (no residual, no safety layer) on the simple scenario for a
# 2-core CPU: the default config (train_simple.yaml) without its residual policy and its layer,
# with these changes:
# seeds 3; epochs 4 (fewer epochs per update suit the longer run).
# lr_schedule linear: the learning rate is annealed linearly to 0 over the 1,400 updates.
# ent_coef 0.01: an entropy bonus on the executed (tanh-squashed) action keeps the policy
# exploring.
# max_wall_s 3450: a 57.5-minute budget (compile included), so that the run with its final
# evaluation and GIF stays within an hour; on a slower machine it stops before the rate reaches 0.
algo: ta_mappo
scenario: simple
env: {}
mappo:
  num_envs: 64
  rollout_len: 8
  action_repeat: 4
  num_updates: 1400
  lr_schedule: linear
  epochs: 4
  minibatch_size: 256
  lr: 3.0e-4
  init_log_std: -1.0
  discount_per_schedule_step: false
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.10
  ent_coef: 0.01
  hidden: [128, 128]
# The safety layer is off, and eval_monitor false skips its monitor pass in the evaluations (the
# lookahead's cost), as in train_simple.yaml.
safety: {eval_monitor: false}
run:
  seeds: 3
  chunk_updates: 10
  eval_every: 200
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 3450
  devices: auto
