# TA-MAPPO's full configuration on the simple scenario, sized for a 2-core CPU: 2 seeds x 64 envs
# x 32 steps per update. Every component is a switch of its own, for ablation:
# algo ta_mappo: the topology state, the topological reward and the dynamic discount.
# risk_head_coef 0.02: the auxiliary topology-risk head.
# dynamic_concurrency true: eq. 27's dynamic concurrency.
# safety active: the safety layer acts in training and evaluation.
# scheduler learned: the LSTM scheduler assigns processes to arms.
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
  hidden: [128, 128]
  risk_head_coef: 0.02
  dynamic_concurrency: true
safety: {mode: active}
scheduler: {mode: learned}
run:
  seeds: 2
  chunk_updates: 10
  eval_every: 100
  eval_episodes: 16
  eval_seed: 12345
  gif: true
  gif_frames: 40
  max_wall_s: 480
