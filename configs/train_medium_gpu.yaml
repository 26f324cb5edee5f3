# TA-MAPPO against MAPPO on the medium scenario (6 arms, Tasks 1-6), sized for one H100 / H200.
# 5 seeds x 256 envs x 32 steps per update, minibatch 2048: a GPU-sized batch in PPO-sized steps.
# eval_episodes 32: 32 fixed evaluation layouts per seed, so that an entanglement rate is resolved
# in steps of 1/32. bench/gpu_suite.sh claim runs both algorithms at equal env steps.
algo: ta_mappo
scenario: medium
env: {}
mappo:
  num_envs: 256
  rollout_len: 32
  num_updates: 2000
  epochs: 4
  minibatch_size: 2048
  lr: 3.0e-4
  init_log_std: -1.0
  hidden: [128, 128]
run:
  seeds: 5
  chunk_updates: 10
  eval_every: 50
  eval_episodes: 32
  eval_seed: 12345
  gif: false
  max_wall_s: 900
