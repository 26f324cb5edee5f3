# TA-MAPPO's complete model on the simple scenario (paper Table 5's full row), sized for a 2-core
# CPU: 2 seeds x 64 envs x 32 control steps per update. Every component is a switch of its own,
# so an ablation is one override:
#   algo ta_mappo: the topology state, the topological reward and eq. 28's discount (mappo: all off);
#   risk_head_coef 0.02: the topology-risk head, the on-policy counterpart of the dual pool (0: off);
#   safety active, backup stage at |Lk| 0.4: the safety replacement in training and evaluation
#     (safety.mode=off);
#   learn_from executed: the policy learns the executed action's likelihood (proposal: the sample's),
#     with dual-clip PPO (dual_clip 3) bounding its ratio;
#   intervention_coef 0.1: the intervention regulariser (0: off);
#   scheduler learned: the hierarchical control's LSTM scheduler (scheduler.mode=greedy);
#   dynamic_concurrency true: eq. 27's cap on busy arms (false: off);
#   cost entangle, budget 0.05 events per episode: PPO-Lagrangian (cost.kind=none);
#   pretrain reach behind the backup stage: the demonstration warm start (pretrain.demonstrator=none).
# The learned scheduler decides once per schedule step, so actions are not held (action_repeat 1).
algo: ta_mappo
scenario: simple
env: {}
mappo:
  num_envs: 64
  rollout_len: 32
  num_updates: 1000
  epochs: 4
  minibatch_size: 1024
  lr: 3.0e-4
  init_log_std: -1.0
  discount_per_schedule_step: false
  hidden: [128, 128]
  risk_head_coef: 0.02
  dynamic_concurrency: true
  learn_from: executed
  dual_clip: 3.0
  intervention_coef: 0.1
safety: {mode: active, constraint: none, backup_tau: 0.4, eval_monitor: false}
scheduler: {mode: learned}
cost: {kind: entangle, budget: 0.05}
pretrain: {demonstrator: reach, backup_tau: 0.4, envs: 64, decisions: 320}
run:
  seeds: 2
  chunk_updates: 10
  eval_every: 100
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 480
