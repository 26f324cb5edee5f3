# TA-MAPPO on the complex scenario (10 arms, 8 targets, Tasks 1-8), sized for one H100 / H200.
# 4 seeds x 256 envs x 32 steps per update, minibatch 2048: a GPU-sized batch in PPO-sized steps.
# lr 3e-4: the learning rate of the CPU configs.
# init_log_std -1: the widest exploration that leaves the hold rule's work intact.
# The discount stays per schedule step (MAPPOConfig's default), as in the medium GPU config.
# residual reach, residual_scale 0.3: the policy corrects the scripted reach controller, behind
# the safety layer's backup stage at |Lk| 0.4 in training and evaluation (as the CPU main job).
# max_wall_s 900: stops after 15 minutes (compile included) or 3000 updates; --resume continues a
# run cut short. bench/gpu_suite.sh complex runs it.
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
  residual: reach
  residual_scale: 0.3
safety: {mode: active, constraint: none, backup_tau: 0.4, eval_monitor: false}
run:
  seeds: 4
  chunk_updates: 10
  eval_every: 50
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 900
