# One-hour TA-MAPPO run on the simple scenario (with its entanglement pressure) for a 2-core CPU:
# tamarl_jax/configs/train_simple.yaml (init log std -1, discount per control step, actions held for a
# schedule step, one host device per core) with 3 seeds, 4 epochs (8 plateaued lower over an
# hour), the learning rate annealed linearly to 0 over 1,400 updates, an entropy bonus of 0.01
# on the executed (tanh-squashed) action, and a wall-clock budget of 57.5 minutes (compile
# included), so that the run with its final evaluation and GIF stays within an hour on a slower
# day too (the budget then stops it before the rate has reached 0).
# Measured on a 2-core CPU (docs/training.md has the curves): 90.8 % and 92.1 % deterministic
# completion on the 16 evaluation layouts at 2.87M env steps per seed (all 1,400 updates, 37
# and 41 minutes on a fast day) with run.seed 0 and 1; 87 % for both on 64 layouts. A bonus of
# 0.02 led up to 1.64M env steps and ended at 89.1 % (84.6 % on 64 layouts, more tangles).
# Without the bonus (ent_coef 0) the same config ended at 87.9 % and 86.8 % on the two seed
# sets (87 % and 81 % on 64 layouts), the log std fell from -1.0 to -1.3 (in its 1,550-update
# run; the bonus raised it to -0.7), and its variants ended at or below it: PPO clip 0.2, 8
# epochs, 256-256 hidden layers, the neighbours' closest nodes in the observation, minibatch
# 512, the topology-risk head (risk_head_coef 0.02), the unclipped value loss (value_clip 0),
# 1,550 planned updates and the discount per schedule step (0.99 per held transition).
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
# the safety layer is off; its monitor pass is skipped in the evaluations, as in train_simple.yaml
# (an evaluation with it took about 5 of the hour's minutes, compile included; it changes no
# metric but the intervention rate it adds, docs/safety.md)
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
