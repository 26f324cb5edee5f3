# Default TA-MAPPO run on the simple scenario (4 arms, 4 targets, with its entanglement pressure),
# sized for a 2-core CPU: 2 seeds x 64 envs x 8 transitions per update, each action held for the
# 4 control steps of a schedule step (2,048 env steps and arm transitions per seed and update, 8
# epochs of 8 minibatches of 256), the environment batch split over one host device per core
# (devices: auto), stopped by its wall-clock budget of 7.5 minutes (compile included; the final
# evaluation and the GIF follow, about 70 s on a fast day, so that the whole job stays within 10
# minutes on a day that runs 1.5 times slower).
# Holding each action for a schedule step learned about 10 points more completion at equal env
# steps than acting at every control step, and 8 epochs about 6 points more than 4
# (docs/training.md). 64 envs rather than 8: the larger batch kept improving where the 8-env runs
# stalled, and runs more env steps per second on this CPU (docs/training.md). lr 3e-4, not
# Table 3's 1e-4 (docs/training.md compares 1e-4, 3e-4 and 1e-3). Initial log std -1, the widest
# exploration that leaves the hold rule's work intact, and the discount per control step rather
# than per schedule step (a 5-s horizon instead of 20 s): at equal env steps the two together
# learned about 10 points more completion than the earlier -0.5 and discount per schedule step
# (docs/training.md).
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
# the off-policy algorithms (--algo maddpg|masac|qddpg|maac|facmac and their ta_ variants):
# 16 envs x 4 steps per update, 4 gradient steps of 128 joint transitions each (Table 3's batch
# and learning rates), a 50,000-transition replay (10,000 in the risky pool of the TA variants)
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
# the safety layer is off; its monitor pass is skipped in this CPU-sized job's evaluations (it
# would add the lookahead's cost to each, docs/safety.md): set eval_monitor true to report the
# intervention rate, or train with it (--safety active)
safety: {eval_monitor: false}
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
