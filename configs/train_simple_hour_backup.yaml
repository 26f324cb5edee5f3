# One-hour TA-MAPPO run from scratch on the simple scenario behind the safety layer's backup
# stage, for a 2-core CPU: the from-scratch hour config (train_simple_hour_scratch.yaml: 3 seeds,
# 4 epochs, the learning rate annealed linearly to 0 over 1,400 updates, a 57.5-minute budget)
# with the backup stage active in training and evaluation.
# ent_coef 0: without the hour config's entropy bonus, so that the backup stage's effect is not
# mixed with the bonus's.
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
  ent_coef: 0.0
  hidden: [128, 128]
# The safety layer's backup stage alone, in training and in every evaluation: both arms of a pair
# whose |Lk| is at or above backup_tau 0.45 (below the entanglement threshold 0.5) take the
# retracted pose at every such step; constraint none: no lookahead or projection, so the layer
# costs one Gauss-integral evaluation per step.
safety: {mode: active, constraint: none, backup_tau: 0.45, eval_monitor: false}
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
