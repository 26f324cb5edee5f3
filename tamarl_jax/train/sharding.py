"""Placement of a seed-batched training state on a device mesh (``jax.sharding``).

The mesh is one axis, ``"data"``, over K devices. The environment batch is split across it:
every array of the state's ``env_state`` whose axis 1 (after the seed axis 0) is the
num_envs axis is sharded along that axis, K devices holding num_envs / K environments each;
everything else (parameters, optimiser and value-norm state, keys, counters) is replicated. The
training chunk is compiled for these shardings (``jit`` in/out shardings), so XLA's SPMD
partitioner runs each device's rollout on its own environments and turns the PPO loss, a mean
over the global minibatch, into per-device partial sums reduced across the mesh: K devices train
one model on K times the environments, with gradients averaged over the whole batch. Seeds stay
independent (vmapped, replicated). One code path: K = 1 is a one-device mesh.

Multi-host: with ``jax.distributed.initialize()`` called first (``init_distributed``), the mesh
spans every process's devices; states are created by a jitted init with these output shardings,
so each process holds only its own shards.
"""

from __future__ import annotations

import math
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "data"


class DeviceError(ValueError):
    """The requested device count does not fit the machine or the environment batch."""


def make_mesh(n_devices: int, num_envs: int) -> Mesh:
    """A 1-D mesh over the first ``n_devices`` of ``jax.devices()`` (all processes' devices);
    ``num_envs`` must be a multiple of it."""
    avail = jax.devices()
    if not 1 <= n_devices <= len(avail):
        raise DeviceError(f"run.devices must be an integer in [1, {len(avail)}] (the devices JAX sees: "
                          f"{len(avail)} x {avail[0].platform}), got {n_devices}")
    if num_envs % n_devices:
        raise DeviceError(f"mappo.num_envs = {num_envs} must be a multiple of run.devices = {n_devices}")
    return Mesh(np.asarray(avail[:n_devices]), (AXIS,))


def cpu_cores() -> int:
    """CPU cores this process may run on: its affinity set (all cores where that is not known),
    capped by a cgroup v2 CPU quota (``/sys/fs/cgroup/cpu.max``, a container's --cpus)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n = os.cpu_count() or 1
    try:
        with open("/sys/fs/cgroup/cpu.max") as f:
            quota, period = f.read().split()[:2]
        limit = n if quota == "max" else max(1, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError):  # no cgroup v2 quota file (or an unreadable one): no quota
        limit = n
    return min(n, limit)


def request_host_devices() -> bool:
    """Ask JAX for one CPU device per core (``jax_num_cpu_devices``), so that ``run.devices:
    auto`` on a CPU splits the environment batch over the cores (XLA:CPU runs each device's
    part of the program on its own thread; one device keeps most of a 2-core CPU idle, as
    the rod solves are sequential). Only possible before JAX has started its backends; returns
    whether it was set (False: the backends were running already, or the count was set by the
    caller, e.g. ``XLA_FLAGS=--xla_force_host_platform_device_count``). Harmless on a GPU
    machine: the default backend stays the GPU."""
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "") or jax.config.jax_num_cpu_devices != -1:
        return False
    try:
        jax.config.update("jax_num_cpu_devices", cpu_cores())
    except RuntimeError:  # JAX refuses the setting once its backends run
        return False
    return True


def resolve_devices(requested, num_envs: int) -> int:
    """The device count of ``run.devices``: an integer as given; "auto" the largest count of
    the default backend's devices (on a CPU: host devices, see ``request_host_devices``) that
    divides ``num_envs``."""
    if requested != "auto":
        return requested
    n = len(jax.devices())
    return max(d for d in range(1, n + 1) if num_envs % d == 0)


def state_shardings(like, mesh: Mesh, num_envs: int):
    """Shardings (a pytree of ``NamedSharding`` matching ``like``, a seed-batched TrainState or
    its ``jax.eval_shape``): ``env_state`` arrays with axis 1 of size num_envs split along it,
    the rest replicated."""
    replicated = NamedSharding(mesh, P())
    split = NamedSharding(mesh, P(None, AXIS))

    def env_leaf(x):
        return split if len(x.shape) >= 2 and x.shape[1] == num_envs else replicated

    env = jax.tree.map(env_leaf, like.env_state)
    rest = jax.tree.map(lambda _: replicated, like.replace(env_state=None))
    return rest.replace(env_state=env)


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def on_one_device(tree):
    """``tree`` with each array that spans several devices (a replicated one) replaced by its
    copy on this process's first device, placed as a one-device mesh's replicated array (the
    placement of a one-device run, so both share a compiled program); arrays on one device and
    other leaves are returned as they are. Evaluation runs this way: its few episodes gain nothing
    from the mesh, and on replicated inputs every device would run all of them."""
    target = replicated(Mesh(np.asarray(jax.local_devices()[:1]), (AXIS,)))

    def one(x):
        if not isinstance(x, jax.Array) or len(x.sharding.device_set) == 1:
            return x
        return jax.device_put(x.addressable_data(0), target)

    return jax.tree.map(one, tree)


def init_distributed() -> bool:
    """Call ``jax.distributed.initialize()`` when the standard variables of a multi-process run
    are set (``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``; or a cluster
    JAX detects itself, e.g. SLURM, with ``TAMARL_DISTRIBUTED=1``). Returns whether it did."""
    if os.environ.get("JAX_COORDINATOR_ADDRESS"):
        jax.distributed.initialize(coordinator_address=os.environ["JAX_COORDINATOR_ADDRESS"],
                                   num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
                                   process_id=int(os.environ["JAX_PROCESS_ID"]))
        return True
    if os.environ.get("TAMARL_DISTRIBUTED") == "1":
        jax.distributed.initialize()
        return True
    return False


def is_main_process() -> bool:
    """Process 0 writes the logs, CSV/JSON, plots and videos (every process takes part in
    checkpoints, which orbax writes shard by shard)."""
    return jax.process_index() == 0
