"""The multi-arm maintenance environment as a brax ``Env`` (reset / step over stacked arm actions).

One ``step`` is one control step: the rod physics advances 1 / control_hz s under the arms'
actions (N, action_size) in [-1, 1]; the topology (Lk matrix, writhes, braid scanner on the arm
tips, TP, status) is recomputed; every ``schedule.control_steps`` control steps one schedule step
ends: processes whose assigned arm held its tip within ``target_tolerance`` of the target for the
whole schedule step advance, and the built-in scheduler (``schedule.rule``: the greedy
nearest-free-arm rule or one of its variants) assigns ready processes to free arms. With rule
"external" nothing is assigned there: a scheduler policy reads ``scheduler_view`` at each
decision point (a state at a schedule-step boundary, t % control_steps == 0, the reset state
included) and assigns through ``assign`` before the arms act. The episode ends when every
process is done or after ``schedule.time_window`` schedule steps.

The brax ``State`` carries ``obs`` (N, local_size) per-arm observations, ``reward`` the mean arm
training reward, ``done``; ``info`` holds the multi-agent view (per-arm rewards, the global
state, the scheduler reward and its action mask) and ``metrics`` every reward term and metric.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from tamarl_jax.envs.brax_base import Env, State
from flax import struct

from tamarl_jax import physics as P
from tamarl_jax import topology as topo
from tamarl_jax.envs import observations as O
from tamarl_jax.envs import rewards as R
from tamarl_jax.envs import tasks as T
from tamarl_jax.envs.config import EnvConfig, load, rod_params
from tamarl_jax.envs.layout import Layout, mount_positions, n_obstacle_slots, sample_layout
from tamarl_jax.envs.metrics import EpisodeStats, step_metrics, update_stats
from tamarl_jax.envs.reach import ReachTable, reach_error, reach_table
from tamarl_jax.envs.rules import crossing_paths, shape_conflicts


@struct.dataclass
class SchedulerView:
    """What a scheduler policy sees in one state (one environment; K tasks, N arms).

    decide: () bool, the state is a decision point (t % control_steps == 0): an assignment made
    now holds for the coming schedule step. mask: (K, N + 1) bool legal choices
    (``ArmsEnv.scheduler_mask``; column 0, wait, always legal). budget: () int32 arms that may
    still be given a process (eq. 27's cap, or N without it, minus the busy arms). pairs:
    (K, N, 3) float32 per (task, arm): tip-target distance / arm length, tanh(reach error /
    target tolerance), and the task's work left (1 - its TP progress fraction).
    """

    decide: jax.Array
    mask: jax.Array
    budget: jax.Array
    pairs: jax.Array


@struct.dataclass
class EnvState:
    """Traced state of one environment.

    rod: physics state. layout: mounts, targets, obstacles, workspace. tasks: task chains and the
    allocation. braid: braid scanner over the arm tips. topo: S_topo of the current shapes.
    held: (N,) bool tip within tolerance at every control step of the current schedule step.
    dist: (N,) tip-target distance [m] of assigned arms (0 otherwise). t: () control steps since
    reset. stats: episode accumulators. key: PRNG key for the next reset.
    """

    rod: P.RodState
    layout: Layout
    tasks: T.TaskState
    braid: topo.BraidState
    topo: topo.TopoFeatures
    held: jax.Array
    dist: jax.Array
    t: jax.Array
    stats: EpisodeStats
    key: jax.Array


class ArmsEnv(Env):
    """N soft arms doing the task chains of one scenario; see the module docstring."""

    def __init__(self, cfg: EnvConfig):
        self.cfg = cfg
        self.p = rod_params(cfg)
        self.spec = T.make_task_spec(cfg.n_targets, cfg.schedule.latency)
        t = cfg.topology
        self.topo_cfg = topo.TopoConfig(c1=t.c1, lk_entangled=t.lk_entangled, lk_release=t.lk_release,
                                        tp_warning=t.tp_warning, n_max=cfg.n_arms, n_min=1)
        with jax.ensure_compile_time_eval():
            self._reach = reach_table(self.p)
        # braid strands ordered along an in-plane axis on which no two mounts tie
        self.braid_angle = topo.generic_angle(mount_positions(cfg))
        # compiled entry points: called eagerly (a notebook, a test) reset and step run as one
        # XLA program each instead of hundreds of op-by-op dispatches; inside a caller's jit,
        # vmap or grad they are traced through like any other function
        self._reset = jax.jit(self._reset_impl)
        self._reset_to = jax.jit(self._reset_to_impl)
        self._step_jit = jax.jit(self._step)

    @property
    def n_arms(self) -> int:
        return self.cfg.n_arms

    @property
    def action_size(self) -> int:
        """Per-arm action dimension (actions are stacked as (n_arms, action_size))."""
        return self.p.action_size

    @property
    def observation_size(self) -> int:
        """Per-arm observation dimension."""
        c = self.cfg
        return O.local_size(c.n_arms, self.p.n_nodes, self.p.n_sections, c.obs_nodes, c.obs_obstacles, c.topology.aware,
                            c.obs_neighbour_closest)

    @property
    def global_state_size(self) -> int:
        c = self.cfg
        return O.global_size(c.n_arms, c.n_targets, self.p.n_nodes, c.obs_nodes, n_obstacle_slots(c), c.topology.aware)

    @property
    def scheduler_action_shape(self) -> tuple[int, int]:
        """(K, N + 1): per task, wait (0) or arm j (j + 1)."""
        return (self.cfg.n_targets, self.cfg.n_arms + 1)

    @property
    def backend(self) -> str:
        return "tamarl-rods"

    @property
    def control_dt(self) -> float:
        return P.control_dt(self.p)

    @property
    def max_episode_steps(self) -> int:
        return self.cfg.schedule.time_window * self.cfg.schedule.control_steps

    @property
    def control_steps(self) -> int:
        """Control steps per schedule step."""
        return self.cfg.schedule.control_steps

    @property
    def reach(self) -> ReachTable:
        """Static-equilibrium tip table of one arm (computed once per physics config)."""
        return self._reach

    def sample_layout(self, key: jax.Array) -> Layout:
        p = self.p
        return sample_layout(self.cfg, key, self.reach, p.radius, p.length, p.length_max)

    def reset(self, rng: jax.Array) -> State:
        """Initial state on a layout sampled from ``rng``."""
        return self._reset(rng)

    def _reset_impl(self, rng: jax.Array) -> State:
        k_layout, k_next = jax.random.split(rng)
        return self._reset_to_impl(self.sample_layout(k_layout), k_next)

    def reset_to(self, layout: Layout, key: jax.Array) -> State:
        """Initial state on a given layout (e.g. one of ``eval_layouts``)."""
        return self._reset_to(layout, key)

    def _reset_to_impl(self, layout: Layout, key: jax.Array) -> State:
        rod = P.init_state(self.p, P.hanging_bases(layout.mounts))
        tasks = T.init_state(self.spec, self.n_arms)
        tips = rod.x[:, -1]
        braid = topo.braid_init(tips, capacity=self.cfg.topology.braid_capacity, angle=self.braid_angle)
        if self.cfg.schedule.rule != "external":
            n_conc = self._n_concurrent(braid)
            tasks, _ = T.apply_schedule(tasks, self.spec, self.greedy(tasks, layout, tips, n_conc, rod.x),
                                        n_concurrent=n_conc)
        feats = topo.topo_features(rod.x, braid.length, self.topo_cfg)
        s = EnvState(rod=rod, layout=layout, tasks=tasks, braid=braid, topo=feats,
                     held=jnp.ones((self.n_arms,), bool), dist=self._dist(tasks, layout, tips),
                     t=jnp.zeros((), jnp.int32), stats=EpisodeStats.zeros(), key=key)
        zero = jnp.zeros((self.n_arms,), jnp.float32)
        info = {"arm_rewards": zero, "arm_rewards_eval": zero, "scheduler_reward": jnp.zeros(()),
                "global_state": O.global_state(self, s), "scheduler_mask": self.scheduler_mask(s),
                "agent_done": jnp.zeros((self.n_arms,), bool), "truncated": jnp.zeros(())}
        return State(pipeline_state=s, obs=O.local_observations(self, s), reward=jnp.zeros(()),
                     done=jnp.zeros(()), metrics=step_metrics(self, s, None, None), info=info)

    def _dist(self, tasks, layout, tips):
        has = tasks.assignment >= 0
        tgt = layout.targets[jnp.maximum(tasks.assignment, 0)]
        return jnp.where(has, jnp.linalg.norm(tips - tgt, axis=-1), 0.0)

    def greedy(self, tasks: T.TaskState, layout: Layout, tips: jax.Array, n_concurrent, x=None) -> jax.Array:
        """Greedy scheduler action (K,): each ready process goes to the nearest free arm (by tip
        distance) among the arms that can reach its target, i.e. whose reach table has a tip
        within ``target_tolerance`` of it. With ``schedule.rule`` "no_cross" or "shape_check" an
        arm that would cross or link with another arm (``envs/rules.py``; ``x`` (N, M, 3) the
        arms' centrelines) is not eligible either."""
        err = reach_error(self.reach, layout.mounts, layout.targets)
        tip_d = jnp.linalg.norm(layout.targets[:, None] - tips[None], axis=-1)
        ok = err <= self.cfg.target_tolerance
        sc = self.cfg.schedule
        if sc.rule == "no_cross":
            ok &= ~crossing_paths(tasks, layout, tips, sc.clearance)
        elif sc.rule == "shape_check":
            ok &= ~shape_conflicts(self.reach, tasks, layout, x, sc.clearance, sc.lk_max)
        cost = jnp.where(ok, tip_d, jnp.inf)
        return T.greedy_schedule(tasks, self.spec, tips, layout.targets, n_concurrent=n_concurrent, cost=cost)

    def _n_concurrent(self, braid):
        """Eq. 27's cap on busy arms from |Br| when ``concurrency`` is on, else None."""
        return topo.n_concurrent(braid.length, self.topo_cfg) if self.cfg.concurrency else None

    def reachable(self, layout: Layout) -> jax.Array:
        """(K, N) bool: arm j's reach table has a tip within ``target_tolerance`` of task k's target."""
        return reach_error(self.reach, layout.mounts, layout.targets) <= self.cfg.target_tolerance

    def scheduler_mask(self, s: EnvState) -> jax.Array:
        """(K, N + 1) legal scheduler choices; column 0 (wait) is always legal. Arm j may take
        task k's process when the process is ready and unassigned (C4), the arm is free (C5), fewer
        than eq. 27's cap are busy (with ``concurrency``) and the arm can reach the target
        (``reachable``)."""
        return T.scheduler_mask(s.tasks, self.spec, self.n_arms, n_concurrent=self._n_concurrent(s.braid),
                                pair_ok=self.reachable(s.layout))

    def decision_point(self, s: EnvState) -> jax.Array:
        """() bool: ``s`` is at a schedule-step boundary (t % control_steps == 0, the reset state included)."""
        return (s.t % self.cfg.schedule.control_steps) == 0

    def scheduler_view(self, s: EnvState) -> SchedulerView:
        """The scheduler's view of env state ``s`` (see ``SchedulerView``)."""
        tips = s.rod.x[:, -1]
        tgt = s.layout.targets
        dist = jnp.linalg.norm(tgt[:, None] - tips[None], axis=-1) / self.p.length
        err = jnp.tanh(reach_error(self.reach, s.layout.mounts, tgt) / self.cfg.target_tolerance)
        left = jnp.broadcast_to((1.0 - T.progress(s.tasks, self.spec))[:, None], dist.shape)
        pairs = jnp.stack([dist, err, left], axis=-1).astype(jnp.float32)
        return SchedulerView(decide=self.decision_point(s), mask=self.scheduler_mask(s),
                             budget=T.busy_budget(s.tasks, self._n_concurrent(s.braid)), pairs=pairs)

    def assign(self, state: State, scheduler_action: jax.Array) -> State:
        """The state after a scheduler policy's action (K,) int32 (0 = wait, j + 1 = arm j) at a
        decision point: accepted choices set the allocation, and the observations, global state,
        mask and tip-target distances follow it. Choices outside ``scheduler_mask`` (or any
        non-wait choice off a decision point) are rejected, changing nothing, and counted in
        ``metrics["scheduler_rejected"]``. Meant for ``schedule.rule`` "external"."""
        s: EnvState = state.pipeline_state
        act = jnp.asarray(scheduler_action, jnp.int32)
        decide = self.decision_point(s)
        off = jnp.sum((act != 0) & ~decide).astype(jnp.int32)
        act = jnp.where(decide, act, 0)
        tasks, n_rej = T.apply_schedule(s.tasks, self.spec, act, n_concurrent=self._n_concurrent(s.braid),
                                        pair_ok=self.reachable(s.layout))
        tasks = tasks.replace(n_rejected=tasks.n_rejected + off)
        stats = s.stats.replace(rejected=s.stats.rejected + n_rej + off)
        new = s.replace(tasks=tasks, dist=self._dist(tasks, s.layout, s.rod.x[:, -1]), stats=stats)
        info = {**state.info, "global_state": O.global_state(self, new), "scheduler_mask": self.scheduler_mask(new)}
        metrics = {**state.metrics, "scheduler_rejected": stats.rejected.astype(jnp.float32)}
        return state.replace(pipeline_state=new, obs=O.local_observations(self, new), info=info, metrics=metrics)

    def step(self, state: State, action: jax.Array) -> State:
        """One control step with the greedy scheduler."""
        return self._step_jit(state, action, None)

    def step_scheduled(self, state: State, action: jax.Array, scheduler_action: jax.Array) -> State:
        """One control step; at a schedule boundary ``scheduler_action`` (K,) int32 assigns
        processes (0 = wait, j + 1 = arm j); masked choices are rejected and counted."""
        return self._step_jit(state, action, scheduler_action)

    def _step(self, state: State, action: jax.Array, sched) -> State:
        cfg, p = self.cfg, self.p
        s: EnvState = state.pipeline_state
        if action.shape != (self.n_arms, self.action_size):
            raise ValueError(f"action must have shape (n_arms, action_size) = {(self.n_arms, self.action_size)}, got {action.shape}")
        rod, pm = P.step(p, s.rod, action, s.layout.obstacles, s.layout.workspace)
        tips = rod.x[:, -1]
        braid = topo.braid_update(s.braid, tips)
        feats = topo.topo_features(rod.x, braid.length, self.topo_cfg, prev_pairs=s.topo.pairs)
        assigned = s.tasks.assignment >= 0
        d_now = self._dist(s.tasks, s.layout, tips)
        held = s.held & (~assigned | (d_now <= cfg.target_tolerance))
        t = s.t + 1
        boundary = (t % cfg.schedule.control_steps) == 0
        at_target = held & assigned
        ready = T.ready_mask(s.tasks, self.spec)
        worked_arm = boundary & at_target & ready[jnp.maximum(s.tasks.assignment, 0)]
        adv_tasks, adv = T.advance(s.tasks, self.spec, at_target)
        tasks = jax.tree.map(lambda a, b: jnp.where(boundary, a, b), adv_tasks, s.tasks)
        n_conc = self._n_concurrent(braid)
        if sched is not None:
            sched_act = jnp.asarray(sched, jnp.int32)
        elif cfg.schedule.rule == "external":
            sched_act = jnp.zeros((self.spec.n_tasks,), jnp.int32)
        else:
            sched_act = self.greedy(tasks, s.layout, tips, n_conc, rod.x)
        sched_tasks, n_rej = T.apply_schedule(tasks, self.spec, sched_act, n_concurrent=n_conc,
                                              pair_ok=self.reachable(s.layout))
        tasks = jax.tree.map(lambda a, b: jnp.where(boundary, a, b), sched_tasks, tasks)
        n_proc = jnp.where(boundary, adv.n_processes_done, 0)
        n_task = jnp.where(boundary, adv.n_tasks_done, 0)
        work = jnp.where(boundary, adv.work, 0)
        all_done = jnp.all(tasks.current >= jnp.asarray(self.spec.n_processes))
        held = jnp.where(boundary, jnp.ones_like(held), held)
        # idle arm-steps are counted on the allocation the arms work under during the step
        idle = T.idle_arms(s.tasks, self.spec, self.n_arms)
        unsafe = self._unsafe_fraction(rod, s.layout)
        w = cfg.reward
        terms = R.compute(w, topology_reward=cfg.topology.reward, a3=self.topo_cfg.a3, lk_safe=cfg.topology.lk_safe,
                          tol=cfg.target_tolerance, n_arms=self.n_arms, assigned=assigned, d_prev=s.dist, d_now=d_now,
                          work_done_arm=worked_arm, finished_arm=boundary & adv.arm_finished,
                          unsafe_frac=unsafe, n_proc_done=n_proc, n_task_done=n_task, work_total=work,
                          lk=feats.lk, pairs=feats.pairs, tp=feats.tp, idle=idle)
        timeout = tasks.t >= cfg.schedule.time_window
        done = all_done | timeout | pm.nan
        stats = update_stats(s.stats, self, feats, pm, terms, idle, tasks, n_rej * boundary, all_done)
        new = EnvState(rod=rod, layout=s.layout, tasks=tasks, braid=braid, topo=feats, held=held,
                       dist=self._dist(tasks, s.layout, tips), t=t, stats=stats, key=s.key)
        info = {**state.info, "arm_rewards": terms.arm, "arm_rewards_eval": terms.arm_eval,
                "scheduler_reward": terms.scheduler, "global_state": O.global_state(self, new),
                "scheduler_mask": self.scheduler_mask(new), "agent_done": jnp.broadcast_to(done, (self.n_arms,)),
                "truncated": (timeout & ~all_done).astype(jnp.float32)}
        return state.replace(pipeline_state=new, obs=O.local_observations(self, new), reward=jnp.mean(terms.arm),
                             done=done.astype(jnp.float32), metrics=step_metrics(self, new, pm, terms), info=info)

    def _unsafe_fraction(self, rod: P.RodState, layout: Layout) -> jax.Array:
        """(N,) fraction of each arm's nodes violating C1 (obstacle clearance or workspace) plus
        the fraction faster than v_max (C2)."""
        ob = layout.obstacles
        d = jnp.linalg.norm(rod.x[:, :, None] - ob.center, axis=-1)
        clash = jnp.any((d < ob.radius + self.p.radius) & ob.active, axis=-1)
        ws = layout.workspace
        out = jnp.any((rod.x < ws.lo) | (rod.x > ws.hi), axis=-1)
        fast = jnp.linalg.norm(rod.v, axis=-1) > self.p.v_max * (1 + 1e-4)
        return jnp.mean((clash | out).astype(jnp.float32), -1) + jnp.mean(fast.astype(jnp.float32), -1)


@functools.lru_cache(maxsize=None)
def _cached(cfg: EnvConfig) -> ArmsEnv:
    return ArmsEnv(cfg)


def make_arms_env(name: str = "simple", **overrides) -> ArmsEnv:
    """The arms environment of scenario ``name`` ("simple", "medium", "complex" or a YAML path),
    with config overrides, e.g. ``make_arms_env("simple", schedule={"time_window": 40})``."""
    return _cached(load(name, **overrides))


@functools.lru_cache(maxsize=32)
def _layout_sampler(env: ArmsEnv):
    """``sample_layout`` vmapped over keys and jitted, one program per environment (a fresh
    ``jax.jit(jax.vmap(...))`` per call would trace and compile it again every time)."""
    return jax.jit(jax.vmap(env.sample_layout))


def eval_layouts(name_or_env, n: int, seed: int = 0) -> Layout:
    """A fixed, reproducible batch of ``n`` evaluation layouts (leading axis n)."""
    env = name_or_env if isinstance(name_or_env, ArmsEnv) else make_arms_env(name_or_env)
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return _layout_sampler(env)(keys)
