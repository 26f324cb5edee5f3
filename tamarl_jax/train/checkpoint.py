"""Orbax checkpoints of a (seed-batched) TrainState with its JSON metadata.

Each checkpoint is one orbax step directory (written to a temporary name and renamed on
completion, so a killed run never leaves a partial checkpoint as the latest) holding the state
pytree (params, optimiser state, value norm, env states, PRNG keys, update counters) and a JSON
item (config, update index, metric history).
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


def manager(directory: str, keep: int = 2) -> ocp.CheckpointManager:
    """The checkpoint manager of ``directory`` (close it when done, or use it with ``with``)."""
    opts = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=False)
    return ocp.CheckpointManager(os.path.abspath(directory), options=opts, item_names=("state", "meta"))


def save(mgr: ocp.CheckpointManager, step: int, state: Any, meta: dict) -> None:
    """Write checkpoint ``step`` and wait until it is complete on disk."""
    mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)))
    mgr.wait_until_finished()


def latest_step(directory: str) -> int | None:
    if not os.path.isdir(directory):
        return None
    with manager(directory) as mgr:
        return mgr.latest_step()


def all_steps(directory: str) -> list[int]:
    """The steps of the checkpoints in ``directory``, ascending ([] when there is none)."""
    if not os.path.isdir(directory):
        return []
    with manager(directory) as mgr:
        return sorted(mgr.all_steps())


def restore_meta(directory: str, step: int | None = None) -> dict:
    """The JSON metadata of checkpoint ``step`` (default: the latest)."""
    with manager(directory) as mgr:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {directory}")
        return mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]


def restore(directory: str, like: Any, step: int | None = None, shardings: Any = None) -> tuple[Any, dict, int]:
    """(state, meta, step) of checkpoint ``step`` (default: the latest); ``like`` is a state
    (or its ``jax.eval_shape``) giving the tree structure, shapes and dtypes; ``shardings`` (a
    matching pytree of ``jax.sharding.Sharding``, e.g. ``train.sharding.state_shardings``) the
    placement to restore into, whatever the device count the checkpoint was written with
    (default: placed as a freshly initialised state is, uncommitted on the default device, so
    that a program compiled for the fresh state runs the restored one without compiling again;
    an array placed on an explicit device would count as committed, and jit compiles anew for it)."""
    if shardings is None:  # read into host arrays, then placed uncommitted
        target = jax.tree.map(lambda x: np.empty(x.shape, x.dtype), like)
    else:
        target = jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), like, shardings)
    with manager(directory) as mgr:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {directory}")
        out = mgr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target),
                                                         meta=ocp.args.JsonRestore()))
    state = out["state"] if shardings is not None else jax.device_put(out["state"])
    return state, out["meta"], step
