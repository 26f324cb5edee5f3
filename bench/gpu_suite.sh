#!/usr/bin/env bash
# The GPU figures in one command, for a CUDA host with the package importable.
#   bench/gpu_suite.sh bench   topology, physics, env and training-throughput benchmarks (time limits sum to ~7 min)
#   bench/gpu_suite.sh short   the headline case of each benchmark only (time limits sum to ~5 min)
#   bench/gpu_suite.sh learn   TA-MAPPO and MAPPO learning runs on configs/train_simple_gpu.yaml (BUDGET s each)
#   bench/gpu_suite.sh claim   TA-MAPPO (BUDGET s) then MAPPO at the same env steps per seed, configs/train_medium_gpu.yaml
#   bench/gpu_suite.sh long    TA-MAPPO and MAPPO side by side on one GPU, configs/train_medium_gpu.yaml, up to STEPS
#                              env steps per seed or BUDGET s each (compare them at the evaluations both reached)
#   bench/gpu_suite.sh ablate  the three single-switch ablations (MAPPO plus S_topo / the topological reward /
#                              the eq. 28 discount) side by side on one GPU, STEPS env steps per seed each
# Results go to $OUT (default ./gpu_out): JSON and log per benchmark; metrics.csv,
# evals.csv and results.json per learning run and the TA-MAPPO rollout GIF.
# `claim` has run on one H100 (docs/training.md has the figures).
set -u
OUT=${OUT:-gpu_out}
PY=${PY:-python3}  # the interpreter that has JAX (a symlink to a venv's python would lose the venv)
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null

# run NAME SECONDS SCRIPT ARGS...: one benchmark under a time limit, JSON and log to $OUT, table to stdout.
run() {
  local name=$1 limit=$2 script=$3
  shift 3
  timeout "$limit" "$PY" "bench/$script" "$@" --out "$OUT/$name.json" > "$OUT/$name.log" 2>&1
  grep -v '^{' "$OUT/$name.log" | tail -22
}

case "${1:-bench}" in
bench)
  run topo 60 topology.py --n-arms 10,4 --nodes 21,41 --batch-sizes 1024,4096,16384 --peer-batch 0
  run phys 125 physics.py --scenarios complex,simple,medium --batch-sizes 4096,16384 --no-peer --budget-s 90
  run env 110 env.py --scenarios complex,simple,medium --batch-sizes 4096
  run train 120 train.py --scenarios simple,complex --algos ta_mappo,mappo --seeds 4,1,16 --num-envs 256 --updates 2
  ;;
short)
  run topo 40 topology.py --n-arms 10 --nodes 21 --batch-sizes 1024,4096,16384 --peer-batch 0
  run phys 90 physics.py --scenarios complex,simple --batch-sizes 4096 --no-peer
  run env 90 env.py --scenarios complex,simple --batch-sizes 4096
  run train 60 train.py --scenarios simple --algos ta_mappo --seeds 4 --num-envs 256 --updates 2
  ;;
learn)
  BUDGET=${BUDGET:-230}
  for algo in ta_mappo mappo; do
    "$PY" -m tamarl_jax.cli train --config configs/train_simple_gpu.yaml --algo $algo --time-budget "$BUDGET" \
      --out "/tmp/learn_$algo" > "/tmp/learn_$algo.log" 2>&1
    grep -E "^training|^update [0-9]+0/|eval:|^final|^stopping" "/tmp/learn_$algo.log" | tail -14
    for f in metrics.csv evals.csv results.json; do cp "/tmp/learn_$algo/$f" "$OUT/${algo}_$f" 2>/dev/null; done
  done
  cp /tmp/learn_ta_mappo/rollout.gif "$OUT/ta_mappo_rollout.gif" 2>/dev/null
  ;;
claim)
  BUDGET=${BUDGET:-250}
  "$PY" -m tamarl_jax.cli train --config configs/train_medium_gpu.yaml --algo ta_mappo --time-budget "$BUDGET" \
    --out /tmp/claim_ta_mappo > /tmp/claim_ta_mappo.log 2>&1
  STEPS=$("$PY" -c "import json; print(json.load(open('/tmp/claim_ta_mappo/results.json'))['env_steps_per_seed'])") \
    || { cp /tmp/claim_ta_mappo.log "$OUT/"; tail -n 30 /tmp/claim_ta_mappo.log; exit 1; }
  "$PY" -m tamarl_jax.cli train --config configs/train_medium_gpu.yaml --algo mappo --steps "$STEPS" \
    --time-budget "$((BUDGET + 60))" --out /tmp/claim_mappo > /tmp/claim_mappo.log 2>&1
  for algo in ta_mappo mappo; do
    grep -E "^training|^update [0-9]+0/|eval:|^final|^stopping" "/tmp/claim_$algo.log" | tail -10
    for f in metrics.csv evals.csv results.json; do cp "/tmp/claim_$algo/$f" "$OUT/claim_${algo}_$f" 2>/dev/null; done
    cp "/tmp/claim_$algo.log" "$OUT/claim_$algo.log"
  done
  ;;
long | ablate)
  # side by side on one GPU: each process takes a share of its memory instead of JAX's default 75 %
  if [ "$1" = long ]; then
    STEPS=${STEPS:-9830400}; BUDGET=${BUDGET:-520}; names="ta_mappo mappo"
    export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45
  else
    STEPS=${STEPS:-4915200}; BUDGET=${BUDGET:-520}; names="state_only reward_only discount_only"
    export XLA_PYTHON_CLIENT_MEM_FRACTION=0.30
  fi
  for name in $names; do
    cfg=configs/train_medium_gpu.yaml algo=$name
    case $name in
    state_only | reward_only | discount_only)
      # MAPPO with one of the three TA-MAPPO switches on
      key=$(case $name in state_only) echo topology_state ;; reward_only) echo topology_reward ;; *) echo dynamic_discount ;; esac)
      cfg=/tmp/$name.yaml algo=mappo
      "$PY" -c "import sys, yaml; d = yaml.safe_load(open('configs/train_medium_gpu.yaml')); d['mappo']['$key'] = True; yaml.safe_dump(d, open('$cfg', 'w'))"
      ;;
    esac
    "$PY" -m tamarl_jax.cli train --config "$cfg" --algo "$algo" --steps "$STEPS" --time-budget "$BUDGET" \
      --out "/tmp/$1_$name" > "/tmp/$1_$name.log" 2>&1 &
  done
  wait
  for name in $names; do
    grep -E "^training|^update [0-9]+00/|eval:|^final|^stopping" "/tmp/$1_$name.log" | tail -8 | cut -c1-400
    for f in metrics.csv evals.csv results.json; do cp "/tmp/$1_$name/$f" "$OUT/$1_${name}_$f" 2>/dev/null; done
    cp "/tmp/$1_$name.log" "$OUT/$1_$name.log"
  done
  ;;
*) echo "usage: $0 bench|short|learn|claim|long|ablate" >&2; exit 2 ;;
esac
