# One-hour TA-MAPPO run on the simple scenario (with its entanglement pressure) for a 2-core CPU:
# tamarl_jax/configs/train_simple.yaml with 3 seeds, an initial log std of -1 (the widest exploration noise
# that leaves the hold rule's work intact, docs/training.md) and a 60-minute wall-clock budget
# (compile included). Measured: 1,100 updates, 58 % deterministic and 57 % stochastic evaluation
# completion (docs/training.md).
algo: ta_mappo
scenario: simple
env: {}
mappo:
  num_envs: 64
  rollout_len: 32
  num_updates: 5000
  epochs: 4
  minibatch_size: 1024
  lr: 3.0e-4
  init_log_std: -1.0
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.10
  ent_coef: 0.0
  hidden: [128, 128]
run:
  seeds: 3
  chunk_updates: 10
  eval_every: 100
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 3600
