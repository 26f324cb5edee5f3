# One-hour TA-MAPPO run on the simple scenario for a 2-core CPU: the default config
# (train_simple.yaml: a residual policy on the scripted reach controller, behind the safety
# layer's backup stage in training and evaluation) with these changes:
# seeds 5: enough seeds for a final claim from one run.
# num_updates 1200, lr_schedule linear: the learning rate is annealed linearly to 0 over 1,200
# updates (about an hour of 5 seeds); on a slower machine the budget stops the run first.
# eval_every 200: a learning curve on the 16 fixed layouts.
# max_wall_s 3450: a 57.5-minute budget (compile included), so that the run with its final
# evaluation and GIF stays within an hour.
algo: ta_mappo
scenario: simple
env: {}
mappo:
  num_envs: 64
  rollout_len: 8
  action_repeat: 4
  num_updates: 1200
  lr_schedule: linear
  epochs: 8
  minibatch_size: 256
  lr: 3.0e-4
  init_log_std: -1.0
  discount_per_schedule_step: false
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.10
  ent_coef: 0.0
  hidden: [128, 128]
  residual: reach
  residual_scale: 0.3
safety: {mode: active, constraint: none, backup_tau: 0.4, eval_monitor: false}
run:
  seeds: 5
  chunk_updates: 10
  eval_every: 200
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 3450
  devices: auto
