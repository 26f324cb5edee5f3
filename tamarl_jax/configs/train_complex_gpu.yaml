# TA-MAPPO on the complex scenario (10 arms, 8 targets, Tasks 1-8, every work point beside or
# behind a neighbour) sized for one H100 / H200: 4 seeds x 256 envs x 32 steps per update
# (81,920 arm transitions per seed and update, 40 minibatches of 2,048), lr 3e-4, init log std -1
# (the widest exploration that leaves the hold rule's work intact, docs/training.md), the discount
# per schedule step (MAPPOConfig's default, as in the medium GPU runs; the discount per control
# step that the CPU configs use is not measured on a GPU). Stops after
# 15 minutes of wall time (run.max_wall_s, compile included) or 3000 updates; a shorter
# invocation (--time-budget) continues with --resume. bench/gpu_suite.sh complex runs it.
algo: ta_mappo
scenario: complex
env: {}
mappo:
  num_envs: 256
  rollout_len: 32
  num_updates: 3000
  epochs: 4
  minibatch_size: 2048
  lr: 3.0e-4
  init_log_std: -1.0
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
