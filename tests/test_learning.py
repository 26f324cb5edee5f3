"""Learning regression: a short, seeded TA-MAPPO run on a small reaching task must beat a random
policy's completion by a clear margin on the same evaluation layouts (a broken loss, advantage,
observation or action path leaves it at the random policy's level)."""

import dataclasses
import os

import jax
import numpy as np

from tamarl_jax.train import build, load_config
from tamarl_jax.train.runner import evaluator, seed_keys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = os.path.join(ROOT, "configs", "train_tiny.yaml")

# train_tiny.yaml (2 arms, 1 target, no obstacles) with one control step per schedule
# step, so a process needs its tip held for 6, 6 and 1 control steps, and a 120-step (6 s)
# window; 1 seed x 32 envs x 16 steps per update, minibatch 256, lr 1e-3, PPO clip 0.2. The
# uniform random policy completes 0 % on the 16 evaluation layouts, and so does the untrained
# policy, which the test evaluates as its random baseline (the same compiled evaluation as the
# trained one). The trained policies' completion depends on the compiled program's rounding
# (training amplifies it), so the test takes the mean of the deterministic and stochastic
# policies. Measured (2-core CPU, JAX 0.10.2), deterministic / stochastic after the 40 updates
# as the test compiles them (level 1 without the fusion emitters, below): 18.8 / 18.8 % on a
# 2-core AMD EPYC host. With the fusion emitters, 18.8 / 35.4 % on a 2-core Xeon and 20.8 / 29.2 %
# on the EPYC; at level 3, 45.8 / 45.8 % after 40, and, another job sharing the cores,
# 43.8 / 20.8 % after 30 and 47.9 / 33.3 % after 50; with clip 0.1, 35.4 / 52.1 % after 100
# updates. The mean is 0 with no learning (lr 1e-12: 0 / 0 % after 40 updates at level 1, with
# the fusion emitters).
UPDATES = 40  # 20,480 env steps
# The suite compiles at LLVM optimisation level 0 (tests/conftest.py), which runs these two
# programs about 4.5 times slower than full optimisation (the tiny env's step: 386 against 1,858
# env steps/s, 2-core CPU): at level 0 its 20,480 training steps alone would take about as long as
# the compiles. So its initial state, training chunk and evaluation are compiled at level 1, a
# per-program XLA option: they run as fast as at level 3 and compile about a quarter faster
# (chunk 35 against 48 s, evaluation 21 against 27 s; training 20.7 against 20.4 s). Like the rest
# of the suite they use XLA's loop emitters instead of its fusion emitters (named here too, so
# that these programs do not depend on the caller's XLA_FLAGS): on the EPYC host, one process
# each, chunk 26.5 against 41.5 s and evaluation 17.0 against 22.5 s of compile, training 23.3 against 30.2 s.
COMPILE_OPTIONS = {"xla_backend_optimization_level": 1, "xla_cpu_use_fusion_emitters": False}


def test_short_training_beats_a_random_policy():
    mcfg, rcfg = load_config(TINY)
    env_o = {**mcfg.env_overrides, "schedule": {"control_steps": 1, "time_window": 120}}
    mcfg = dataclasses.replace(mcfg, env_overrides=env_o, num_envs=32, rollout_len=16, minibatch_size=256,
                               lr=1e-3, epochs=4, hidden=(64, 64), clip_eps=0.2)
    rcfg = dataclasses.replace(rcfg, seeds=1)
    built = build(mcfg)
    # the product's init, evaluation and training chunk, re-jitted with COMPILE_OPTIONS
    # (``__wrapped__``: the function under the product's jax.jit)
    evaluate = jax.jit(evaluator(mcfg, 16, 12345).__wrapped__, compiler_options=COMPILE_OPTIONS)
    chunk = jax.jit(jax.vmap(lambda ts: built.trainer.train_chunk(ts, UPDATES)), compiler_options=COMPILE_OPTIONS)
    state = jax.jit(built.init.__wrapped__, compiler_options=COMPILE_OPTIONS)(seed_keys(rcfg))
    # the untrained policy: a random one (its stochastic policy samples actions around tanh(0))
    _, sto0, _ = evaluate(state.params)
    random_completion = float(np.mean(sto0["completion_rate"]))
    state, _ = chunk(state)
    det, sto, _ = evaluate(state.params)
    trained = float(np.mean(det["completion_rate"])), float(np.mean(sto["completion_rate"]))
    print(f"completion: untrained stochastic {random_completion:.4f}; trained deterministic {trained[0]:.4f}, "
          f"stochastic {trained[1]:.4f}")
    assert random_completion == 0.0
    assert np.mean(trained) >= 0.10, trained
