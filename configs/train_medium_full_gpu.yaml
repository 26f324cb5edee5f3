# TA-MAPPO's complete model on the medium scenario (6 arms, Tasks 1-6), sized for one H100 / H200:
# the medium GPU config (5 seeds x 256 envs x 32 steps, minibatch 2048) with every component of
# the full model on, each a switch of its own (configs/train_simple_full.yaml lists them):
# the risk head, the backup stage in training and evaluation with the executed action's likelihood
# and the intervention regulariser, the learned scheduler with eq. 27's cap, PPO-Lagrangian on
# entanglement events, and the warm start (reach behind the backup stage, 3 rounds of DAgger).
# bench/gpu_suite.sh full runs it beside MAPPO at equal env steps.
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
  risk_head_coef: 0.02
  dynamic_concurrency: true
  learn_from: executed
  dual_clip: 3.0
  intervention_coef: 0.1
safety: {mode: active, constraint: none, backup_tau: 0.4, eval_monitor: false}
scheduler: {mode: learned}
cost: {kind: entangle, budget: 0.05}
pretrain: {demonstrator: reach, backup_tau: 0.4, rounds: 3, envs: 256, decisions: 400, minibatch_size: 1024, epochs: 10}
run:
  seeds: 5
  chunk_updates: 10
  eval_every: 50
  eval_episodes: 32
  eval_seed: 12345
  gif: false
  max_wall_s: 900
