# TA-MAPPO on the simple scenario, sized for one H100 / H200: 4 seeds x 256 envs x 32 steps per
# update. The paper's Table 3 hyperparameters except two:
# lr 3e-4, the learning rate of the CPU configs;
# minibatch 2048 instead of 128: 16 minibatches per epoch, a PPO-sized number of steps on a
# GPU-sized batch.
# max_wall_s 900: stops after 15 minutes of wall time or 2000 updates, whichever comes first.
algo: ta_mappo
scenario: simple
env: {}
mappo:
  num_envs: 256
  rollout_len: 32
  num_updates: 2000
  epochs: 4
  minibatch_size: 2048
  lr: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.10
  ent_coef: 0.0
  hidden: [128, 128]
run:
  seeds: 4
  chunk_updates: 10
  eval_every: 50
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 900
