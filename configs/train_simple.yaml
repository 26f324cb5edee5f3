# Default TA-MAPPO run on the simple scenario (4 arms, 4 targets), sized for about 2 minutes
# wall on a 2-core CPU (2 seeds x 8 envs x 32 steps x 80 updates = 20480 env steps per seed).
# On a GPU raise seeds / num_envs / num_updates (see docs/training.md). lr is 3e-4, not Table 3's
# 1e-4: at this budget (2,560 Adam steps) 1e-4 barely moves the policy; 3e-4 learned to reach
# (single-seed CPU comparison of 1e-4, 3e-4 and 1e-3 in docs/training.md).
algo: ta_mappo
scenario: simple
env: {}
mappo:
  num_envs: 8
  rollout_len: 32
  num_updates: 80
  epochs: 4
  minibatch_size: 128
  lr: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.10
  ent_coef: 0.0
  hidden: [128, 128]
run:
  seeds: 2
  chunk_updates: 10
  eval_every: 40
  eval_episodes: 8
  eval_seed: 12345
  gif: true
  gif_frames: 40
