"""Throughput of the whole training program (rollout + update) for every algorithm: the PPO
family (MAPPO, TA-MAPPO, HAPPO, HATRPO) and the off-policy algorithms (MADDPG, MASAC, QDDPG,
MAAC, FACMAC and their ``ta_`` variants; ``--grad-steps`` gradient steps of ``--batch-size``
joint transitions per update, learning from the first update on).

For each scenario, algorithm and number of seeds trained together under vmap, compiles one
chunk of ``--updates`` updates, runs it once to warm up and once timed, and reports env steps
per second summed over seeds (seeds x num_envs x rollout_len x action_repeat x updates / wall), with the
compile time; for the off-policy algorithms also gradient steps per second summed over seeds,
and each algorithm's env steps/s against MAPPO's measured in the same process where
``--algos`` includes mappo. Runs unchanged on CPU or GPU. ``--devices 1,2,4`` splits the environment batch over
that many devices (``train.sharding``; num_envs is the global batch) and prints each count's
throughput against one device's, measured in the same process; on a CPU, host devices for this
come from ``XLA_FLAGS=--xla_force_host_platform_device_count=K`` (they share the same cores, so
this checks the sharded program, not a speed-up).

    python bench/train.py --scenarios simple,medium,complex --seeds 1,4,16 --num-envs 16 --updates 2 --out bench_train.json
    python bench/train.py --scenarios simple --algos mappo,maddpg,masac,qddpg,maac,facmac,ta_masac --seeds 1 \
        --rollout-len 4 --grad-steps 4
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax

from bench.common import csv_ints, hardware, write_json
from tamarl_jax.algos import OffPolicyConfig, config_for, make_train
from tamarl_jax.algos.registry import get
from tamarl_jax.train import build


def off_policy_config(scenario: str, algo: str, num_envs: int, rollout_len: int, updates: int, grad_steps: int,
                      batch_size: int) -> OffPolicyConfig:
    """An off-policy config that learns from its first update (learning_starts 0)."""
    return config_for(algo, scenario=scenario, num_envs=num_envs, rollout_len=rollout_len,
                      num_updates=updates, grad_steps=grad_steps, batch_size=batch_size,
                      learning_starts=0)


def measure(scenario: str, algo: str, seeds: int, num_envs: int, rollout_len: int, updates: int, epochs: int,
            minibatch: int = 0, devices: int = 1, grad_steps: int = 4, batch_size: int = 128,
            action_repeat: int = 1) -> dict:
    """Figures of one configuration; ``minibatch`` 0 keeps MAPPOConfig's default minibatch size
    (or the whole batch where that does not divide it)."""
    off = get(algo).replay
    if off:
        cfg = off_policy_config(scenario, algo, num_envs, rollout_len, updates, grad_steps, batch_size)
    else:
        cfg = config_for(algo, scenario=scenario, num_envs=num_envs, rollout_len=rollout_len,
                         num_updates=updates, epochs=epochs, action_repeat=action_repeat)
    tr = make_train(cfg) if not off else None
    n = (tr.env if tr else build(cfg).trainer.env).n_arms
    batch = rollout_len * num_envs * n
    if not off:
        if minibatch and batch % minibatch:
            raise SystemExit(f"--minibatch-size {minibatch} must divide the batch of {batch} agent transitions")
        mb = minibatch or (cfg.minibatch_size if batch % cfg.minibatch_size == 0 else batch)
        if mb != cfg.minibatch_size:
            cfg = dataclasses.replace(cfg, minibatch_size=mb)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    b = build(cfg)  # the training driver's programs, placed as it places them
    sh = b.shardings(keys, devices)
    t0 = time.perf_counter()
    state = jax.block_until_ready(b.init_on(sh)(keys))
    init_s = time.perf_counter() - t0
    chunk = b.chunk(updates, sh)
    t0 = time.perf_counter()
    compiled = chunk.lower(state).compile()
    compile_s = time.perf_counter() - t0
    state, _ = jax.block_until_ready(compiled(state))
    t0 = time.perf_counter()
    state, metrics = jax.block_until_ready(compiled(state))
    wall = time.perf_counter() - t0
    steps = seeds * num_envs * rollout_len * updates * (1 if off else action_repeat)
    loss = metrics["critic_loss"] if off else metrics["loss"]
    return {"scenario": scenario, "algo": algo, "seeds": seeds, "devices": devices, "num_envs": num_envs,
            "rollout_len": rollout_len, "action_repeat": None if off else action_repeat,
            "updates": updates, "epochs": None if off else epochs, "n_arms": n,
            "minibatch_size": batch_size if off else cfg.minibatch_size,
            "grad_steps_per_update": grad_steps if off else None,
            "grad_steps_per_s": seeds * updates * grad_steps / wall if off else None,
            "agent_transitions_per_update": batch, "init_s": init_s, "compile_s": compile_s, "wall_s": wall,
            "env_steps": steps, "env_steps_per_s": steps / wall, "updates_per_s": seeds * updates / wall,
            "finite_loss": bool(jax.numpy.all(jax.numpy.isfinite(loss)))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", default="simple,medium,complex")
    ap.add_argument("--algos", default="mappo,ta_mappo")
    ap.add_argument("--seeds", default="1,4,16", help="comma-separated seeds-under-vmap counts")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--rollout-len", type=int, default=32)
    ap.add_argument("--updates", type=int, default=2, help="updates per timed chunk")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--action-repeat", type=int, default=1,
                    help="control steps each action is held (PPO family; env steps count control steps)")
    ap.add_argument("--minibatch-size", type=int, default=0,
                    help="minibatch size (0: MAPPOConfig's default; the simple config uses 1024)")
    ap.add_argument("--grad-steps", type=int, default=4, help="off-policy gradient steps per update")
    ap.add_argument("--batch-size", type=int, default=128, help="off-policy joint transitions per gradient step")
    ap.add_argument("--devices", default="1", help="comma-separated device counts to split the env batch over")
    ap.add_argument("--out", help="write results JSON here")
    args = ap.parse_args(argv)
    hw = hardware()
    print(f"hardware: {hw}  devices: {jax.devices()}")
    rows = []
    for seeds in csv_ints(args.seeds):  # outermost, so a time-limited run covers every scenario and algo first
        for scenario in [s for s in args.scenarios.split(",") if s]:
            for algo in [a for a in args.algos.split(",") if a]:
                for dev in csv_ints(args.devices):
                    if dev > len(jax.devices()):
                        print(f"devices {dev}: skipped, JAX sees {len(jax.devices())} device(s)", flush=True)
                        continue
                    r = measure(scenario, algo, seeds, args.num_envs, args.rollout_len, args.updates, args.epochs,
                                args.minibatch_size, dev, args.grad_steps, args.batch_size, args.action_repeat)
                    rows.append(r)
                    grad = f"  {r['grad_steps_per_s']:8.1f} grad steps/s" if r["grad_steps_per_s"] else ""
                    print(f"{scenario:8s} {algo:9s} seeds {seeds:3d} devices {dev:2d} envs {args.num_envs:4d} "
                          f"T {args.rollout_len:3d} arms {r['n_arms']:2d} batch {r['agent_transitions_per_update']:6d} "
                          f"mb {r['minibatch_size']:5d}: {r['env_steps_per_s']:10.1f} env steps/s  compile "
                          f"{r['compile_s']:6.1f}s  wall {r['wall_s']:6.2f}s  finite {r['finite_loss']}{grad}", flush=True)
    by = {(r["scenario"], r["seeds"], r["algo"], r["devices"]): r["env_steps_per_s"] for r in rows}
    for (scenario, seeds, algo, dev), v in by.items():  # against the same process's references
        ref = by.get((scenario, seeds, "mappo", dev))
        if algo != "mappo" and ref:
            print(f"{scenario:8s} seeds {seeds:3d} devices {dev:2d}: {algo} / mappo env steps/s = {v / ref:.2f}")
        one = by.get((scenario, seeds, algo, 1))
        if dev > 1 and one:
            print(f"{scenario:8s} {algo:9s} seeds {seeds:3d}: {dev} devices / 1 device env steps/s = {v / one:.2f} "
                  f"(linear: {dev})")
    write_json(args.out, {"hardware": hw, "devices": [str(d) for d in jax.devices()], "jax": jax.__version__,
                          "args": vars(args), "results": rows})


if __name__ == "__main__":
    main()
