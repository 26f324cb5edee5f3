# One-hour TA-MAPPO run on the simple scenario (with its entanglement pressure) for a 2-core CPU:
# tamarl_jax/configs/train_simple.yaml (init log std -1, discount per control step, actions held for a
# schedule step, one host device per core) with 3 seeds, 4 epochs (8 plateaued lower over an
# hour), the learning rate annealed linearly to 0 over 1,400 updates (about what the hour
# trains on this CPU: 88 % deterministic completion at 2.79M env steps per seed, 87 % with
# run.seed 1; the constant rate, on slower code, reached 78 % at 1.50M, level with this run at
# equal env steps) and
# a wall-clock budget of 57.5 minutes (compile included), so that the run with its final
# evaluation and GIF stays within an hour (docs/training.md has its curves). On a slower day
# the budget stops it before the rate has reached 0.
# With this rate, PPO clip 0.2 or 8 epochs led early and ended lower; 256-256 hidden layers,
# the neighbours' closest nodes in the observation, minibatch 512 and the topology-risk head
# (risk_head_coef 0.02) ended lower in the hour, the unclipped value loss (value_clip 0)
# fell behind by 1.64M env steps, 1,550 planned updates (all trained on a fast host) ended
# no higher on 13 % more env steps, and the discount per schedule step (0.99 per held
# transition) stopped near 67 % (docs/training.md).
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
