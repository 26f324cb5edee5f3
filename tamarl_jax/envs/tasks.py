"""Maintenance tasks, their precedence chains and the arm allocation (Definition 4, C4, C5).

Notation (paper Definition 4, Section 3.2, eqs. 8-9; Section 3.3, eqs. 10 and 16-18):

- Time is counted in schedule time steps; every duration, latency and counter here uses that unit.
  Step ``t`` covers the interval [t, t + 1).
- Task k (0-based here, "Task k+1" in Table 1) is a chain of processes tau_{k,0}, tau_{k,1}, ...
  with durations ``TASK_DURATIONS[k]``; the DAG Psi is the union of these chains, so
  PRED(tau_{k,m}) = {tau_{k,m-1}}. A scenario with K targets uses tasks 0..K-1.
- ``latency``: mandated gap between consecutive processes of a task. If tau_{k,m-1} ends at time
  t_end, tau_{k,m} can receive work at step t_end + latency at the earliest.
- A: allocation tensor, A[i, k] = m (1-based process index) when arm i does process m of task k,
  else 0. The state stores it compactly as ``assignment[i]`` = task index of arm i or -1; the
  process is always the task's current one. ``allocation_tensor`` expands it.
- C4 (eq. 16): t_start(tau_{k,m}) >= t_end(tau_{k,m-1}) (+ latency). Enforced by only ever
  exposing the current process of a task, and only once its latency countdown is 0.
- C5 (eqs. 17-18): at most one arm per process and one process per arm. Enforced by the
  scheduler mask and by ``apply_schedule``'s conflict resolution.
- TP progress vector (eq. 8): ``progress(state, spec)``, the fraction of each task's work done.
  (``TP`` in ``tamarl_jax.topology`` is the risk score, a different quantity.)

Scheduler action: ``action`` (K,) int32 with action[k] = 0 (wait) or j + 1 (give the ready,
unassigned process of task k to free arm j). ``scheduler_mask`` gives the legal choices as a
(K, N + 1) bool table whose column 0 (wait) is always legal.
"""

from __future__ import annotations

from typing import Optional

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

TASK_DURATIONS: tuple[tuple[int, ...], ...] = (
    (6, 6, 1),
    (3, 2, 4, 13, 6),
    (5, 3),
    (2, 7, 5, 4),
    (1, 10, 8, 3),
    (6, 5, 6, 6, 7, 5),
    (2, 5, 4),
    (7, 3, 4),
)
MAX_TASKS = len(TASK_DURATIONS)


def _require(cond: bool, field: str, allowed: str, value) -> None:
    if not cond:
        raise ValueError(f"TaskSpec.{field} must be {allowed}, got {value!r}")


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


@struct.dataclass
class TaskSpec:
    """Static, hashable task configuration (no traced leaves).

    durations: (K, P_max) process durations in schedule steps, padded with 0.
    n_processes: (K,) number of processes of each task. latency: gap between consecutive
    processes of a task, schedule steps. Build it with ``make_task_spec``.
    """

    durations: tuple = struct.field(pytree_node=False)
    n_processes: tuple = struct.field(pytree_node=False)
    latency: int = struct.field(pytree_node=False, default=1)

    @property
    def n_tasks(self) -> int:
        return len(self.n_processes)

    @property
    def p_max(self) -> int:
        return max(self.n_processes)

    @property
    def duration_array(self) -> np.ndarray:
        """(K, P_max) int32 durations, 0 on padding."""
        return np.asarray(self.durations, np.int32)

    @property
    def valid(self) -> np.ndarray:
        """(K, P_max) bool, True where a process exists."""
        return np.arange(self.p_max)[None, :] < np.asarray(self.n_processes)[:, None]

    @property
    def total_work(self) -> int:
        """Sum of all durations, schedule steps."""
        return int(self.duration_array.sum())


def make_task_spec(n_tasks: int, latency: int = 1) -> TaskSpec:
    """TaskSpec for Table 1 tasks 1..n_tasks with the given inter-process latency (steps)."""
    ok = _is_int(n_tasks) and 1 <= n_tasks <= MAX_TASKS
    _require(ok, "n_tasks", f"an int in 1..{MAX_TASKS}", n_tasks)
    _require(_is_int(latency) and latency >= 0, "latency", "an int >= 0 (schedule steps)", latency)
    chains = TASK_DURATIONS[:n_tasks]
    p_max = max(len(c) for c in chains)
    padded = tuple(tuple(c) + (0,) * (p_max - len(c)) for c in chains)
    n_processes = tuple(len(c) for c in chains)
    return TaskSpec(durations=padded, n_processes=n_processes, latency=int(latency))


@struct.dataclass
class TaskState:
    """Traced scheduling state for K tasks and N arms (all times in schedule steps).

    remaining: (K, P_max) int32 work left per process (0 on padding and when done).
    done: (K, P_max) bool. current: (K,) int32 index of each task's current process
    (= number of its processes done; n_processes[k] once the task is complete).
    countdown: (K,) int32 latency steps left before the current process becomes ready.
    assignment: (N,) int32 task index each arm works on, or -1 (compact form of A).
    t_start, t_end: (K, P_max) int32 time a process first received work / finished, -1 if not yet.
    t: () int32 schedule steps elapsed. n_rejected: () int32 scheduler choices rejected so far.
    """

    remaining: jax.Array
    done: jax.Array
    current: jax.Array
    countdown: jax.Array
    assignment: jax.Array
    t_start: jax.Array
    t_end: jax.Array
    t: jax.Array
    n_rejected: jax.Array


@struct.dataclass
class StepInfo:
    """Per-step counts from ``advance``: processes and tasks completed in the step, work done in
    the step (schedule steps of work, summed over processes), whether every task is done, and
    ``arm_finished`` (N,) bool: the arms whose process was completed in the step."""

    n_processes_done: jax.Array
    n_tasks_done: jax.Array
    work: jax.Array
    all_done: jax.Array
    arm_finished: jax.Array


def _n_arms(state: TaskState, n_arms: Optional[int]) -> int:
    n = state.assignment.shape[-1]
    if n_arms is not None and n_arms != n:
        raise ValueError(f"n_arms must equal state.assignment.shape[-1] = {n}, got {n_arms!r}")
    return n


def init_state(spec: TaskSpec, n_arms: int) -> TaskState:
    """Initial state: no work done, every first process ready, all arms free."""
    if not (_is_int(n_arms) and n_arms >= 1):
        raise ValueError(f"n_arms must be an int >= 1, got {n_arms!r}")
    k, p = spec.n_tasks, spec.p_max
    never = jnp.full((k, p), -1, jnp.int32)
    return TaskState(
        remaining=jnp.asarray(spec.duration_array),
        done=jnp.zeros((k, p), bool),
        current=jnp.zeros((k,), jnp.int32),
        countdown=jnp.zeros((k,), jnp.int32),
        assignment=jnp.full((n_arms,), -1, jnp.int32),
        t_start=never,
        t_end=never,
        t=jnp.zeros((), jnp.int32),
        n_rejected=jnp.zeros((), jnp.int32),
    )


def _task_onehot(state: TaskState, spec: TaskSpec) -> jax.Array:
    return state.assignment[:, None] == jnp.arange(spec.n_tasks)[None, :]


def allocation_tensor(state: TaskState, spec: TaskSpec, n_arms: Optional[int] = None) -> jax.Array:
    """(N, K) int32 A of Definition 4: A[i, k] = 1-based index of the process of task k that arm
    i does, else 0."""
    _n_arms(state, n_arms)
    return jnp.where(_task_onehot(state, spec), state.current[None, :] + 1, 0).astype(jnp.int32)


def ready_mask(state: TaskState, spec: TaskSpec) -> jax.Array:
    """(K,) bool: task k's current process exists, is not done, and its latency has elapsed (C4)."""
    return (state.current < jnp.asarray(spec.n_processes)) & (state.countdown == 0)


def pending_mask(state: TaskState, spec: TaskSpec) -> jax.Array:
    """(K,) bool: task k has a ready process that no arm is assigned to."""
    return ready_mask(state, spec) & ~jnp.any(_task_onehot(state, spec), axis=0)


def _n_busy(state: TaskState) -> jax.Array:
    return jnp.sum(state.assignment >= 0).astype(jnp.int32)


def scheduler_mask(
    state: TaskState,
    spec: TaskSpec,
    n_arms: Optional[int] = None,
    arm_free: Optional[jax.Array] = None,
    n_concurrent: Optional[jax.Array] = None,
    pair_ok: Optional[jax.Array] = None,
) -> jax.Array:
    """(K, N + 1) bool legal scheduler choices; column 0 (wait) is always legal.

    Column j + 1 is legal for task k when k has a ready, unassigned process, arm j has no process
    and ``arm_free[j]`` (optional (N,) bool, e.g. arms held back by the safety layer), fewer
    than ``n_concurrent`` arms (optional, eq. 27) are busy, and ``pair_ok[k, j]`` (optional
    (K, N) bool, e.g. arm j can reach task k's target).
    """
    n = _n_arms(state, n_arms)
    free = state.assignment < 0
    if arm_free is not None:
        free = free & arm_free
    if n_concurrent is not None:
        free = free & (_n_busy(state) < n_concurrent)
    arms = pending_mask(state, spec)[:, None] & free[None, :]
    if pair_ok is not None:
        chex.assert_shape(pair_ok, (spec.n_tasks, n))
        arms = arms & pair_ok
    return jnp.concatenate([jnp.ones((spec.n_tasks, 1), bool), arms], axis=1)


def busy_budget(state: TaskState, n_concurrent: Optional[jax.Array] = None) -> jax.Array:
    """() int32 arms that may still be given a process: n_concurrent (eq. 27; the number of arms
    without a cap) minus the busy arms, at least 0."""
    cap = state.assignment.shape[0] if n_concurrent is None else n_concurrent
    return jnp.maximum(jnp.asarray(cap, jnp.int32) - _n_busy(state), 0)


def apply_schedule(
    state: TaskState,
    spec: TaskSpec,
    action: jax.Array,
    arm_free: Optional[jax.Array] = None,
    n_concurrent: Optional[jax.Array] = None,
    pair_ok: Optional[jax.Array] = None,
) -> tuple[TaskState, jax.Array]:
    """Apply a scheduler action (K,) int (0 = wait, j + 1 = arm j); returns (state, n_rejected).

    A non-wait choice is rejected when it is out of range or masked by ``scheduler_mask``, when a
    lower-index task picked the same arm in this action, or when accepting it would make more
    than ``n_concurrent`` arms busy (lower task indices are served first). Accepted choices set
    ``assignment``; rejected ones change nothing but are counted (also in ``state.n_rejected``).
    """
    n = state.assignment.shape[0]
    k = spec.n_tasks
    action = jnp.asarray(action, jnp.int32)
    chex.assert_shape(action, (k,))
    mask = scheduler_mask(state, spec, arm_free=arm_free, n_concurrent=n_concurrent, pair_ok=pair_ok)
    in_range = (action >= 1) & (action <= n)
    legal = in_range & mask[jnp.arange(k), jnp.clip(action, 0, n)]
    earlier = jnp.tril(jnp.ones((k, k), bool), -1)
    clash = jnp.any((action[:, None] == action[None, :]) & legal[None, :] & earlier, axis=1)
    accept = legal & ~clash
    if n_concurrent is not None:
        budget = jnp.asarray(n_concurrent, jnp.int32) - _n_busy(state)
        accept = accept & (jnp.cumsum(accept) <= budget)
    picks = accept[None, :] & (action[None, :] - 1 == jnp.arange(n)[:, None])
    new_task = jnp.max(jnp.where(picks, jnp.arange(k)[None, :], -1), axis=1)
    assignment = jnp.where(new_task >= 0, new_task, state.assignment).astype(jnp.int32)
    n_rejected = jnp.sum((action != 0) & ~accept).astype(jnp.int32)
    state = state.replace(assignment=assignment, n_rejected=state.n_rejected + n_rejected)
    return state, n_rejected


def greedy_schedule(
    state: TaskState,
    spec: TaskSpec,
    arm_tip: jax.Array,
    targets: jax.Array,
    n_concurrent: Optional[jax.Array] = None,
    arm_free: Optional[jax.Array] = None,
    cost: Optional[jax.Array] = None,
) -> jax.Array:
    """Greedy scheduler action (K,) int32: nearest free arm for each pending process.

    Tasks are served in index order; each takes the free arm (ties: lowest index) whose tip
    (arm_tip (N, 3)) is closest to its target (targets (K, 3)), never an arm taken earlier in the
    same action, and stops assigning once ``n_concurrent`` arms (eq. 27) would be busy. With
    ``cost`` (K, N) that matrix replaces the tip-target distance; an infinite entry means the
    arm cannot serve that task, and a task with no finite, free arm waits.
    """
    n = state.assignment.shape[0]
    chex.assert_shape(arm_tip, (n, 3))
    chex.assert_shape(targets, (spec.n_tasks, 3))
    if cost is None:
        dist = jnp.linalg.norm(targets[:, None, :] - arm_tip[None, :, :], axis=-1)
    else:
        chex.assert_shape(cost, (spec.n_tasks, n))
        dist = cost
    free = state.assignment < 0
    if arm_free is not None:
        free = free & arm_free
    cap = n if n_concurrent is None else n_concurrent
    budget = jnp.asarray(cap, jnp.int32) - _n_busy(state)

    def pick(carry, xs):
        avail, budget = carry
        want, d = xs
        arm = jnp.argmin(jnp.where(avail, d, jnp.inf))
        go = want & (budget > 0) & jnp.any(avail & jnp.isfinite(d))
        avail = avail & ~(go & (jnp.arange(n) == arm))
        return (avail, budget - go), jnp.where(go, arm + 1, 0).astype(jnp.int32)

    _, action = jax.lax.scan(pick, (free, budget), (pending_mask(state, spec), dist))
    return action


def advance(state: TaskState, spec: TaskSpec, at_target: jax.Array) -> tuple[TaskState, StepInfo]:
    """One schedule step of work; at_target (N,) bool says which arm tips are at their target.

    Latency countdowns running at the start of the step tick down by 1. The current process of a
    task loses 1 step of remaining work iff its assigned arm is at the target. A process that
    reaches 0 is done: its arm is released, the task moves to its next process, which becomes
    ready after ``latency`` steps.
    """
    n = state.assignment.shape[0]
    chex.assert_shape(at_target, (n,))
    n_proc = jnp.asarray(spec.n_processes)
    countdown = jnp.maximum(state.countdown - 1, 0)
    onehot = _task_onehot(state, spec)
    worked = ready_mask(state, spec) & jnp.any(onehot & at_target[:, None], axis=0)
    cur = (jnp.arange(spec.p_max)[None, :] == state.current[:, None]) & worked[:, None]
    remaining = state.remaining - cur.astype(jnp.int32)
    finished_p = cur & (remaining == 0)
    finished = jnp.any(finished_p, axis=1)
    current = state.current + finished.astype(jnp.int32)
    t_next = state.t + 1
    new_state = state.replace(
        remaining=remaining,
        done=state.done | finished_p,
        current=current,
        countdown=jnp.where(finished & (current < n_proc), spec.latency, countdown),
        assignment=jnp.where(jnp.any(onehot & finished[None, :], axis=1), -1, state.assignment),
        t_start=jnp.where(cur & (state.t_start < 0), state.t, state.t_start),
        t_end=jnp.where(finished_p, t_next, state.t_end),
        t=t_next,
    )
    all_done = jnp.all(current >= n_proc)
    info = StepInfo(
        n_processes_done=jnp.sum(finished).astype(jnp.int32),
        n_tasks_done=jnp.sum(finished & (current >= n_proc)).astype(jnp.int32),
        work=jnp.sum(worked).astype(jnp.int32),
        all_done=all_done,
        arm_finished=jnp.any(onehot & finished[None, :], axis=1),
    )
    return new_state, info


def progress(state: TaskState, spec: TaskSpec) -> jax.Array:
    """(K,) float32 TP progress vector: fraction of each task's work (schedule steps) done."""
    total = jnp.asarray(spec.duration_array.sum(axis=1), jnp.float32)
    left = jnp.sum(state.remaining, axis=1).astype(jnp.float32)
    return 1.0 - left / total


def completion_rate(state: TaskState, spec: TaskSpec) -> jax.Array:
    """() float32 fraction of all processes that are done."""
    return jnp.sum(state.done & spec.valid) / jnp.float32(spec.valid.sum())


def idle_arms(state: TaskState, spec: TaskSpec, n_arms: Optional[int] = None) -> jax.Array:
    """(N,) bool arms with no process while some ready process is unassigned (idle-rate metric)."""
    _n_arms(state, n_arms)
    return (state.assignment < 0) & jnp.any(pending_mask(state, spec))
