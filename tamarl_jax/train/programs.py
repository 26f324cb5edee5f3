"""The compiled programs of training runs, cached per config: the seed-batched init, the chunks
of updates (per length and device placement) and the evaluations. A ``Programs`` object is the
cache; equal configs share it within one process (the driver's default, ``PROGRAMS``, is shared
by every run of a process, so tests and notebooks compile each config once)."""

from __future__ import annotations

import dataclasses
import json
from typing import Callable

import jax
import numpy as np

from tamarl_jax.algos.core import Trainer
from tamarl_jax.algos.registry import make_train
from tamarl_jax.train import sharding as shd
from tamarl_jax.train.evaluate import make_evaluator, summarize


def config_key(mcfg) -> str:
    """Identity of the compiled program: every field except num_updates (chunks do not use it)."""
    d = dataclasses.asdict(mcfg)
    d.pop("num_updates")
    return json.dumps(d, sort_keys=True, default=str)


def _placement(shardings):
    """Hashable identity of a state placement (None: unplaced)."""
    return None if shardings is None else tuple(jax.tree.leaves(shardings))


@dataclasses.dataclass
class Built:
    """Compiled-once functions of one config: init over a (S, 2) key batch (``lax.map`` over
    seeds, which compiled a little faster than ``vmap`` on the medium scenario) and chunks of n
    updates over a seed-batched state (``chunk(n)``, vmapped over seeds, cached per n and
    placement). With ``shardings`` (``train.sharding``: the state's placement on a device mesh)
    init creates the state in that placement and the chunk is compiled for it."""

    trainer: Trainer
    init: Callable
    chunks: dict
    inits: dict = dataclasses.field(default_factory=dict)

    def shardings(self, keys: jax.Array, devices: int = 1):
        """The state's placement on a mesh of ``devices`` devices (env batch split, rest replicated)."""
        n_envs = self.trainer.config.num_envs
        return shd.state_shardings(jax.eval_shape(self.init, keys), shd.make_mesh(devices, n_envs), n_envs)

    def init_on(self, shardings) -> Callable:
        k = _placement(shardings)
        if k not in self.inits:
            tr = self.trainer
            self.inits[k] = jax.jit(lambda keys: jax.lax.map(tr.init, keys), out_shardings=shardings)
        return self.inits[k]

    def chunk(self, n: int, shardings=None) -> Callable:
        k = (n, _placement(shardings))
        if k not in self.chunks:
            f = jax.vmap(lambda ts: self.trainer.train_chunk(ts, n))
            if shardings is None:
                self.chunks[k] = jax.jit(f)
            else:
                rep = shd.replicated(jax.tree.leaves(shardings)[0].mesh)
                self.chunks[k] = jax.jit(f, in_shardings=(shardings,), out_shardings=(shardings, rep))
        return self.chunks[k]

    def compiled(self, n: int, shardings=None) -> bool:
        return (n, _placement(shardings)) in self.chunks


class Programs:
    """The cache: ``built(config)`` and ``evaluator(config, episodes, seed)``, each made once."""

    def __init__(self):
        self._built: dict[str, Built] = {}
        self._evaluators: dict[tuple, Callable] = {}

    def built(self, mcfg) -> Built:
        """The (cached) Built of ``mcfg``."""
        k = config_key(mcfg)
        if k not in self._built:
            tr = make_train(mcfg)
            self._built[k] = Built(trainer=tr, init=jax.jit(lambda keys: jax.lax.map(tr.init, keys)), chunks={})
        return self._built[k]

    def evaluator(self, mcfg, n_episodes: int, seed: int) -> Callable:
        """The compiled-once evaluation of ``mcfg`` (``evaluate.make_evaluator``)."""
        k = (config_key(mcfg), n_episodes, seed)
        if k not in self._evaluators:
            self._evaluators[k] = make_evaluator(self.built(mcfg).trainer, n_episodes, seed)
        return self._evaluators[k]

    def has_evaluator(self, mcfg, n_episodes: int, seed: int) -> bool:
        return (config_key(mcfg), n_episodes, seed) in self._evaluators


PROGRAMS = Programs()


def host(tree):
    """Host copies (NumPy) of replicated arrays, from this process's first shard (a multi-host
    array is not fully addressable, but each process holds a whole replica)."""
    return jax.tree.map(lambda x: np.asarray(x.addressable_data(0)) if isinstance(x, jax.Array) else x, tree)


def run_eval(mcfg, params_b, n_episodes: int, seed: int, programs: Programs = PROGRAMS):
    """(summary over seeds, stacked states of seed 0's deterministic policy on layout 0: the
    GIF's episode) of one evaluation: the deterministic policy's metrics, and the stochastic
    policy's with the prefix ``stochastic_``. It runs on one device (``sharding.on_one_device``)."""
    det, sto, traj = programs.evaluator(mcfg, n_episodes, seed)(shd.on_one_device(params_b))
    summ = summarize(host(det))
    summ.update({f"stochastic_{k}": v for k, v in summarize(host(sto)).items()})
    return summ, traj
