# One-hour TA-MAPPO run on the complex scenario (10 arms, 8 tasks) for a 2-core CPU: the residual
# policy on the scripted reach controller behind the safety layer's backup stage, as in the
# main job (train_simple.yaml) and the GPU config (train_complex_gpu.yaml), at a CPU's batch:
# 3 seeds x 32 envs x 16 steps per update, 4 epochs of minibatches of 256.
# num_updates 3000 with a constant learning rate: the 57.5-minute budget (max_wall_s 3450,
# compile included) ends the run, so that with its final evaluation and GIF it stays within an
# hour.
# eval_every 100: a learning curve on the 16 fixed layouts.
algo: ta_mappo
scenario: complex
env: {}
mappo:
  num_envs: 32
  rollout_len: 16
  num_updates: 3000
  epochs: 4
  minibatch_size: 256
  lr: 3.0e-4
  init_log_std: -1.0
  hidden: [128, 128]
  residual: reach
  residual_scale: 0.3
safety: {mode: active, constraint: none, backup_tau: 0.4, eval_monitor: false}
run:
  seeds: 3
  chunk_updates: 10
  eval_every: 100
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 3450
  devices: auto
