# Default TA-MAPPO run (tamarl train) on the simple scenario, sized for a 2-core CPU: a residual
# policy on the scripted reach controller, behind the safety layer's backup stage.
# 2 seeds x 64 envs x 8 transitions per update: a batch large enough to keep improving.
# action_repeat 4: each action is held for the 4 control steps of a schedule step (learns faster).
# epochs 8, 8 minibatches of 256: more learning per env step than 4 epochs.
# lr 3e-4 rather than the paper's Table 3 value of 1e-4.
# init_log_std -1: the widest exploration that leaves the hold rule's work intact.
# discount_per_schedule_step false: the discount applies per control step (a 5-s horizon).
# devices auto: the environment batch is split over one host device per core.
# residual reach, residual_scale 0.3: the policy's output corrects the scripted reach controller,
# clip(reach(s) + 0.3 a, -1, 1), computed at every control step (docs/training.md).
# safety active, constraint none, backup_tau 0.4: the safety layer's backup stage in training and
# in every evaluation (eval_monitor false: no lookahead pass in the evaluations).
# max_wall_s 450: a 7.5-minute budget (compile included) leaves the final evaluation and GIF room
# within a 10-minute job.
algo: ta_mappo
scenario: simple
env: {}
mappo:
  num_envs: 64
  rollout_len: 8
  action_repeat: 4
  num_updates: 4000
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
# The off-policy algorithms (--algo maddpg|masac|qddpg|maac|facmac and their ta_ variants):
# 16 envs x 4 steps per update, 4 gradient steps of 128 joint transitions each (the paper's
# Table 3 batch and learning rates), a 50,000-transition replay (10,000 in the TA variants'
# risky pool).
offpolicy:
  num_envs: 16
  rollout_len: 4
  grad_steps: 4
  batch_size: 128
  buffer_size: 50000
  risky_buffer_size: 10000
  learning_starts: 1024
  actor_lr: 1.0e-4
  critic_lr: 1.0e-4
safety: {mode: active, constraint: none, backup_tau: 0.4, eval_monitor: false}
run:
  seeds: 2
  chunk_updates: 10
  eval_every: 0
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 450
  devices: auto
