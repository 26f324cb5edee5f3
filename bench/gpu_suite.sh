#!/usr/bin/env bash
# The GPU figures in one command, for a CUDA host with the package importable.
#   bench/gpu_suite.sh bench   topology, physics, env and training-throughput benchmarks (time limits sum to ~7 min)
#   bench/gpu_suite.sh short   the headline case of each benchmark only (time limits sum to ~5 min)
#   bench/gpu_suite.sh learn   TA-MAPPO and MAPPO learning runs on configs/train_simple_gpu.yaml (BUDGET s each)
#   bench/gpu_suite.sh complex TA-MAPPO on configs/train_complex_gpu.yaml (or CONFIG) for BUDGET s (default 540)
#   bench/gpu_suite.sh claim   TA-MAPPO (BUDGET s) then MAPPO at the same env steps per seed, configs/train_medium_gpu.yaml
#   bench/gpu_suite.sh long    TA-MAPPO and MAPPO side by side on one GPU, configs/train_medium_gpu.yaml, up to STEPS
#                              env steps per seed or BUDGET s each (compare them at the evaluations both reached)
#   bench/gpu_suite.sh safety  the env step with the safety layer off and active (tp, pairs, backup only), and the layer on the
#                              wrap scenario and the blind controller (bench/safety.py; time limits sum to ~8 min)
#   bench/gpu_suite.sh offpolicy  training throughput of the off-policy algorithms against MAPPO in the same process
#                              (simple, 4 seeds x 256 envs x 4 steps, 8 gradient steps per update; bench/train.py)
#   bench/gpu_suite.sh devices training throughput with the env batch split over 1, 2, 4 and 8 GPUs of one host
#                              (bench/train.py --devices; counts above the GPUs present are skipped and said so)
#   bench/gpu_suite.sh ablate  the three single-switch ablations (MAPPO plus S_topo / the topological reward /
#                              the eq. 28 discount) side by side on one GPU, up to STEPS env steps per seed or
#                              BUDGET s each (three processes share the GPU, so the budget may stop them first)
#   bench/gpu_suite.sh full    the full TA model on medium (configs/train_medium_full_gpu.yaml), the residual TA-MAPPO
#                              behind the backup stage on medium and on complex, side by side on one GPU for BUDGET s
#                              each (compare with MAPPO's medium curve of `long` at the same env steps per update)
#   bench/gpu_suite.sh sweep   learning per env step of variants of the CPU main job's config (2 seeds x 64 envs,
#                              STEPS env steps per seed each, default about what the CPU trains in its 8 minutes
#                              on a fast day; bench/sweep.py, BUDGET s in all)
#   bench/gpu_suite.sh psweep  the same as sweep with each variant a separate process, PAR (4) at a time on the one GPU
#                              (the CPU-shaped runs leave most of the GPU idle), each with a GPU memory share of
#                              0.9 / PAR; a variant still training 120 s before BUDGET s have passed since the
#                              first started stops there and is evaluated; JSON and log per variant ($OUT/psweep_I.*);
#                              CONFIG (simple) and EVAL_EVERY (60 updates) choose the base config and the evaluations
#   bench/gpu_suite.sh scheduler  TA-MAPPO with the greedy rule and with the learned scheduler at equal env steps
#                              (configs/train_simple_gpu.yaml, STEPS env steps per seed each; bench/sweep.py)
# Results go to $OUT (default ./gpu_out): JSON and log per benchmark; metrics.csv,
# evals.csv and results.json per learning run and the TA-MAPPO rollout GIF.
# `claim` has run on one H100 (docs/training.md has the figures); `long`, `ablate` and `scheduler` have not run on a GPU yet.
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

# sweep NAME CONFIG EVAL_EVERY: bench/sweep.py on CONFIG with $VARIANTS at $STEPS env steps per seed
# within $BUDGET s, JSON / CSV / log to $OUT/NAME.*, the table to stdout.
sweep() {
  timeout "$BUDGET" "$PY" bench/sweep.py --config "$2" --steps "$STEPS" --eval-every "$3" --variants "$VARIANTS" \
    --out "$OUT/$1.json" --csv "$OUT/$1.csv" > "$OUT/$1.log" 2>&1
  grep -vE "^hardware|Warning|warn" "$OUT/$1.log" | tail -60 | cut -c1-300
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
offpolicy)
  run train_offpolicy 500 train.py --scenarios simple --algos mappo,maddpg,masac,qddpg,maac,facmac,ta_masac --seeds 4 \
    --num-envs 256 --rollout-len 4 --updates 8 --grad-steps 8
  ;;
devices)
  run train_devices 540 train.py --scenarios simple --algos ta_mappo --seeds 1 --num-envs 1024 --updates 2 --devices 1,2,4,8
  ;;
safety)
  run env_safety 200 env.py --scenarios simple,medium --batch-sizes 1024,4096 --safety tp,pairs,none --no-reference
  run safety 280 safety.py --scenario simple --episodes 64 --parts wrap,reach --modes "off;monitor;tp;pairs;none"
  ;;
learn)
  BUDGET=${BUDGET:-230}
  for algo in ta_mappo mappo; do
    rm -rf "/tmp/learn_$algo"
    "$PY" -m tamarl_jax.cli train --config simple_gpu --algo $algo --time-budget "$BUDGET" \
      --out "/tmp/learn_$algo" > "/tmp/learn_$algo.log" 2>&1
    echo "$algo: exit $?"
    grep -E "^training|^update [0-9]+0/|eval:|^final|^  [a-zC]|^stopping" "/tmp/learn_$algo.log" | tail -22
    for f in metrics.csv evals.csv results.json; do cp "/tmp/learn_$algo/$f" "$OUT/${algo}_$f" 2>/dev/null; done
  done
  cp /tmp/learn_ta_mappo/rollout.gif "$OUT/ta_mappo_rollout.gif" 2>/dev/null
  ;;
complex)
  BUDGET=${BUDGET:-540}
  rm -rf /tmp/complex
  "$PY" -m tamarl_jax.cli train --config "${CONFIG:-complex_gpu}" --time-budget "$BUDGET" --no-progress \
    --out /tmp/complex > /tmp/complex.log 2>&1
  echo "complex: exit $?"
  grep -E "^training|^update [0-9]+0/|eval:|^final|^  [a-zC]|^stopping" /tmp/complex.log | tail -30
  for f in metrics.csv evals.csv results.json rollout.gif; do cp "/tmp/complex/$f" "$OUT/complex_$f" 2>/dev/null; done
  cp /tmp/complex.log "$OUT/complex.log"
  ;;
claim)
  BUDGET=${BUDGET:-250}
  rm -rf /tmp/claim_ta_mappo /tmp/claim_mappo
  "$PY" -m tamarl_jax.cli train --config medium_gpu --algo ta_mappo --time-budget "$BUDGET" \
    --out /tmp/claim_ta_mappo > /tmp/claim_ta_mappo.log 2>&1
  STEPS=$("$PY" -c "import json; print(json.load(open('/tmp/claim_ta_mappo/results.json'))['env_steps_per_seed'])") \
    || { cp /tmp/claim_ta_mappo.log "$OUT/"; tail -n 30 /tmp/claim_ta_mappo.log; exit 1; }
  "$PY" -m tamarl_jax.cli train --config medium_gpu --algo mappo --steps "$STEPS" \
    --time-budget "$((BUDGET + 60))" --out /tmp/claim_mappo > /tmp/claim_mappo.log 2>&1
  for algo in ta_mappo mappo; do
    grep -E "^training|^update [0-9]+0/|eval:|^final|^  [a-zC]|^stopping" "/tmp/claim_$algo.log" | tail -18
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
  work=$(mktemp -d)
  pids=""
  trap 'kill $pids 2>/dev/null' EXIT INT TERM
  for name in $names; do
    cfg=configs/train_medium_gpu.yaml algo=$name key=""
    if [ "$name" = state_only ]; then key=topology_state
    elif [ "$name" = reward_only ]; then key=topology_reward
    elif [ "$name" = discount_only ]; then key=dynamic_discount
    fi
    if [ -n "$key" ]; then  # MAPPO with one of the three TA-MAPPO switches on
      cfg=$work/$name.yaml algo=mappo
      "$PY" -c "import yaml; d = yaml.safe_load(open('configs/train_medium_gpu.yaml')); d['mappo']['$key'] = True; yaml.safe_dump(d, open('$cfg', 'w'))" \
        || { echo "could not write $cfg" >&2; exit 1; }
    fi
    "$PY" -m tamarl_jax.cli train --config "$cfg" --algo "$algo" --steps "$STEPS" --time-budget "$BUDGET" \
      --out "$work/$name" > "$work/$name.log" 2>&1 &
    pids="$pids $!"
  done
  set -- $pids
  for name in $names; do
    wait "$1" || echo "$name failed (rc $?), see $OUT/$name.log"
    shift
    grep -E "^training|^update [0-9]+00/|eval:|^final|^  [a-zC]|^stopping" "$work/$name.log" | tail -16 | cut -c1-400
    for f in metrics.csv evals.csv results.json; do cp "$work/$name/$f" "$OUT/${name}_$f" 2>/dev/null; done
    cp "$work/$name.log" "$OUT/$name.log"
  done
  trap - EXIT INT TERM
  ;;
full)
  # medium: the full TA model (configs/train_medium_full_gpu.yaml) and the residual TA-MAPPO behind the backup
  # stage (train_medium_gpu.yaml + RESIDUAL); complex: the residual TA-MAPPO (train_complex_gpu.yaml + RESIDUAL);
  # side by side on one GPU for BUDGET s each. MAPPO's medium curve at the same env steps per update: `long`/`claim`.
  STEPS=${STEPS:-9830400}; BUDGET=${BUDGET:-500}
  RESIDUAL="mappo.residual=reach safety.mode=active safety.constraint=none safety.backup_tau=0.4 safety.eval_monitor=false"
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.30
  pids=""
  trap 'kill $pids 2>/dev/null' EXIT INT TERM
  "$PY" -m tamarl_jax.cli train --config medium_full_gpu --steps "$STEPS" --time-budget "$BUDGET" --no-progress \
    --out /tmp/full > /tmp/full.log 2>&1 &
  pids="$pids $!"
  "$PY" -m tamarl_jax.cli train --config medium_gpu --steps "$STEPS" --time-budget "$BUDGET" --no-progress \
    --out /tmp/residual $RESIDUAL > /tmp/residual.log 2>&1 &
  pids="$pids $!"
  "$PY" -m tamarl_jax.cli train --config complex_gpu --steps "$STEPS" --time-budget "$BUDGET" --no-progress \
    --out /tmp/complex_residual $RESIDUAL > /tmp/complex_residual.log 2>&1 &
  pids="$pids $!"
  set -- $pids
  for name in full residual complex_residual; do
    wait "$1" || echo "$name failed (rc $?), see $OUT/$name.log"
    shift
    echo "== $name"
    grep -E "^warm|^training|^update [0-9]+00/|eval:|^final|^  [a-zC]|^stopping" "/tmp/$name.log" | tail -40 | cut -c1-300
    for f in evals.csv results.json; do cp "/tmp/$name/$f" "$OUT/${name}_$f" 2>/dev/null; done
  done
  trap - EXIT INT TERM
  ;;
sweep)
  STEPS=${STEPS:-552960}; BUDGET=${BUDGET:-480}
  VARIANTS=${VARIANTS:-"base;action_repeat=1,rollout_len=32,minibatch_size=1024;action_repeat=8,rollout_len=4,minibatch_size=128;action_repeat=4,rollout_len=4,minibatch_size=128;action_repeat=2,rollout_len=16,minibatch_size=512;lr=1e-3;clip_eps=0.2;ent_coef=0.003;gae_lambda=0.9"}
  sweep sweep simple 60
  ;;
psweep)
  STEPS=${STEPS:-552960}; BUDGET=${BUDGET:-570}; PAR=${PAR:-4}; CONFIG=${CONFIG:-simple}
  VARIANTS=${VARIANTS:-"base;action_repeat=1,rollout_len=32,minibatch_size=1024;action_repeat=8,rollout_len=4,minibatch_size=128;action_repeat=4,rollout_len=4,minibatch_size=128;action_repeat=2,rollout_len=16,minibatch_size=512;lr=1e-3;clip_eps=0.2;ent_coef=0.003;gae_lambda=0.9"}
  export XLA_PYTHON_CLIENT_MEM_FRACTION=${MEM_FRACTION:-$(awk "BEGIN {print 0.9 / $PAR}")} OUT STEPS BUDGET CONFIG PY
  export PSWEEP_START=$(date +%s)
  echo "$VARIANTS" | tr ';' '\n' | awk '{print NR-1 "\t" $0}' > "$OUT/psweep_variants.tsv"
  xargs -P "$PAR" -d '\n' -n 1 bash -c '
    i=${1%%$(printf "\t")*}; v=${1#*$(printf "\t")}
    left=$((BUDGET - $(date +%s) + PSWEEP_START)); [ "$left" -gt 240 ] || { echo "variant $i ($v): no time left"; exit 0; }
    timeout -k 30 "$left" "$PY" bench/sweep.py --config "$CONFIG" --steps "$STEPS" --eval-every "${EVAL_EVERY:-60}" --variants "$v" \
      --max-wall-s "$((left - 120))" --out "$OUT/psweep_$i.json" > "$OUT/psweep_$i.log" 2>&1
    echo "variant $i ($v): exit $?"; grep -E "updates,|completion det" "$OUT/psweep_$i.log" | tail -8 | cut -c1-300' _ \
    < "$OUT/psweep_variants.tsv"
  ;;
scheduler)
  STEPS=${STEPS:-1638400}; BUDGET=${BUDGET:-520}
  VARIANTS=${VARIANTS:-"base;scheduler.mode=learned"}
  sweep scheduler simple_gpu 50
  ;;
*) echo "usage: $0 bench|short|learn|claim|long|ablate|full|safety|offpolicy|devices|sweep|psweep|complex|scheduler" >&2; exit 2 ;;
esac
