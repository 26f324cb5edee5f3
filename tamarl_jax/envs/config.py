"""Scenario configuration of the multi-arm maintenance environment, loaded from YAML and validated.

A config is a tree of frozen dataclasses (hashable, so it is static under jit). Every field is
checked at load; an error names the dotted field path and the allowed range or choices. Unknown
keys are errors too (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import os
import pathlib

import yaml

from tamarl_jax.checks import ConfigError, suggest
from tamarl_jax.checks import fail_at as _fail
from tamarl_jax.checks import number_at as _num


def _config_dir() -> str:
    """Folder of the shipped YAML configs: that of the installed package ``tamarl_jax.configs`` (a
    wheel's, or the repository's ``configs/`` through an editable install); in a source tree run
    without install, the repository's ``configs/`` next to the package."""
    try:
        shipped = importlib.resources.files("tamarl_jax.configs")
    except ModuleNotFoundError:
        shipped = None
    if isinstance(shipped, pathlib.Path) and shipped.is_dir():
        return str(shipped)
    return os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "configs")


CONFIG_DIR = _config_dir()


SCHEDULER_RULES = ("nearest", "no_cross", "shape_check", "external")


@dataclasses.dataclass(frozen=True)
class ObstacleConfig:
    """Spherical obstacles: ``count`` spheres with radius in [radius_min, radius_max] m, kept at
    least ``clearance`` m (plus the arm radius) from every mount, target and other obstacle."""

    count: int = 4
    radius_min: float = 0.03
    radius_max: float = 0.06
    clearance: float = 0.03


@dataclasses.dataclass(frozen=True)
class ScheduleConfig:
    """Time scales: ``control_steps`` control steps per schedule time step, ``time_window``
    schedule steps per episode, ``latency`` schedule steps between consecutive processes.
    ``rule``: the built-in scheduler, "nearest" (the nearest free arm that can reach the target)
    or "no_cross" (the same, but a process waits rather than go to an arm whose straight path
    from its mount to the target, seen from above, passes within ``clearance`` m of another arm's
    footprint: a busy arm's mount-to-target segment, an idle arm's mount-to-tip segment), or
    "shape_check" (the same, but the arm is not eligible when the static shape it would hold at
    the target comes within ``clearance`` m of another arm or links with it by |Lk| >=
    ``lk_max``: busy arms at their own targets' static shapes, idle arms where they are), or
    "external" (no built-in assignment: a scheduler policy assigns through ``ArmsEnv.assign`` at
    each schedule-step boundary, the learned scheduler of ``algos.scheduler``)."""

    control_steps: int = 4
    time_window: int = 80
    latency: int = 1
    rule: str = "nearest"
    clearance: float = 0.06
    lk_max: float = 0.3


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Weights of the arm reward (eq. 26) and the scheduler reward (eq. 25); see envs/rewards.py."""

    local: float = 1.0
    process_bonus: float = 2.0
    precision: float = 0.5
    safety: float = 0.5
    collab: float = 0.2
    topo_local: float = 0.5
    task: float = 1.0
    throughput: float = 0.1
    topo: float = 0.5
    balance: float = 0.1


@dataclasses.dataclass(frozen=True)
class TopologyConfig:
    """Topology in the loop: risk-score parameters (topology.TopoConfig), braid buffer capacity,
    and whether the observation carries S_topo (``aware``) and the reward the topological
    penalties (``reward``). ``lk_safe``: the dead zone of the arms' topological penalty, |Lk|
    below it is not charged (bent neighbours that reach past each other stay near 0.1-0.2).
    ``c1`` = 20 letters and ``tp_warning`` = 0.6 are calibrated on the scripted baselines
    (``envs/calibrate.py``, docs/environment.md): the no_cross controller's event-free episodes
    are SAFE on >= 95% of steps and WARNING precedes >= 80% of the blind controller's events by
    >= 0.5 s, on the simple and the complex scenario. ``lk_release``: an entangled pair is
    released only when its |Lk| falls below this (hysteresis), so a wrap hovering at
    lk_entangled counts as one event."""

    c1: float = 20.0
    lk_safe: float = 0.25
    lk_entangled: float = 0.5
    lk_release: float = 0.4
    tp_warning: float = 0.6
    braid_capacity: int = 64
    aware: bool = True
    reward: bool = True


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """One scenario. Arms hang from mounts on the top face (z = 0) of the workspace box; targets
    are points the arms' tips must hold within ``target_tolerance`` m while a process runs; each
    is a static equilibrium tip position of its arm (envs/layout.py) moved by up to
    ``target_jitter`` m. A fraction ``target_cross`` of the targets is put in a neighbour's sector:
    the arm's tip is turned towards an adjacent mount (within 1.5 ``mount_spacing``), give or take
    ``target_cross_spread`` rad, and taken from the reach-table entries that reach past that
    mount, so the work point lies beside or behind the neighbour (components reached between
    other arms, as in an engine compartment).
    ``concurrency`` caps the number of busy arms by eq. 27 (from the braid length, which is
    tracked whether or not the observation carries it).
    ``obs_neighbour_closest``: each arm's observation also carries, per other arm, the closest
    pair of nodes of the two centrelines (envs/observations.py).
    ``obs_time_left``: the global state carries the time left of the window (else that entry is 0:
    a learner that bootstraps at the window end must not see it).
    ``physics`` holds physics.RodParams overrides as sorted (field, value) pairs."""

    name: str = "simple"
    n_arms: int = 4
    n_targets: int = 4
    mount_spacing: float = 0.2
    target_tolerance: float = 0.05
    target_jitter: float = 0.01
    target_cross: float = 0.0
    target_cross_spread: float = 0.4
    obs_nodes: int = 5
    obs_obstacles: int = 2
    obs_time_left: bool = True
    obs_neighbour_closest: bool = False
    concurrency: bool = False
    physics: tuple = ()
    obstacles: ObstacleConfig = ObstacleConfig()
    schedule: ScheduleConfig = ScheduleConfig()
    reward: RewardConfig = RewardConfig()
    topology: TopologyConfig = TopologyConfig()

    def physics_overrides(self) -> dict:
        return dict(self.physics)


_SECTIONS = {"obstacles": ObstacleConfig, "schedule": ScheduleConfig, "reward": RewardConfig, "topology": TopologyConfig}


def _check_keys(path: str, data: dict, cls) -> None:
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            raise ConfigError(f"unknown config field '{path}{k}'{suggest(k, names)}; allowed: {sorted(names)}")


def _section(name: str, data: dict, cls):
    if not isinstance(data, dict):
        _fail(name, "a mapping", data)
    _check_keys(name + ".", data, cls)
    out = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        v, path = data[f.name], f"{name}.{f.name}"
        default = f.default
        if isinstance(default, bool):
            if not isinstance(v, bool):
                _fail(path, "true or false", v)
            out[f.name] = v
        elif isinstance(default, str):
            if not isinstance(v, str):
                _fail(path, "a string", v)
            out[f.name] = v
        elif isinstance(default, int):
            out[f.name] = _num(path, v, 0, 10**6, integer=True)
        else:
            out[f.name] = _num(path, v, 0.0, 1e6)
    return cls(**out)


def validate(cfg: EnvConfig) -> EnvConfig:
    """Check cross-field constraints; returns cfg or raises ConfigError naming the field."""
    from tamarl_jax.envs.tasks import MAX_TASKS

    _num("n_arms", cfg.n_arms, 1, 64, integer=True)
    _num("n_targets", cfg.n_targets, 1, MAX_TASKS, integer=True)
    _num("mount_spacing", cfg.mount_spacing, 0.0, 10.0, lo_open=True)
    _num("target_tolerance", cfg.target_tolerance, 0.0, 1.0, lo_open=True)
    _num("target_jitter", cfg.target_jitter, 0.0, 1.0)
    _num("target_cross", cfg.target_cross, 0.0, 1.0)
    _num("target_cross_spread", cfg.target_cross_spread, 0.0, math.pi)
    _num("obs_nodes", cfg.obs_nodes, 2, 1024, integer=True)
    _num("obs_obstacles", cfg.obs_obstacles, 0, 64, integer=True)
    o = cfg.obstacles
    _num("obstacles.count", o.count, 0, 256, integer=True)
    _num("obstacles.radius_min", o.radius_min, 0.0, 10.0, lo_open=True)
    _num("obstacles.radius_max", o.radius_max, o.radius_min, 10.0)
    if cfg.obs_obstacles > o.count and o.count > 0:
        _fail("obs_obstacles", f"<= obstacles.count = {o.count}", cfg.obs_obstacles)
    s = cfg.schedule
    _num("schedule.control_steps", s.control_steps, 1, 10**4, integer=True)
    _num("schedule.time_window", s.time_window, 1, 10**5, integer=True)
    _num("schedule.latency", s.latency, 0, 10**4, integer=True)
    if s.rule not in SCHEDULER_RULES:
        _fail("schedule.rule", f"one of {list(SCHEDULER_RULES)}", s.rule)
    _num("schedule.clearance", s.clearance, 0.0, 10.0)
    _num("schedule.lk_max", s.lk_max, 0.0, 10.0, lo_open=True)
    t = cfg.topology
    _num("topology.c1", t.c1, 0.0, 1e6, lo_open=True)
    _num("topology.lk_entangled", t.lk_entangled, 0.0, 10.0, lo_open=True)
    _num("topology.lk_safe", t.lk_safe, 0.0, t.lk_entangled)
    _num("topology.lk_release", t.lk_release, 0.0, t.lk_entangled, lo_open=True)
    _num("topology.tp_warning", t.tp_warning, 0.0, 1e6, lo_open=True)
    _num("topology.braid_capacity", t.braid_capacity, 1, 4096, integer=True)
    try:
        rod_params(cfg)
    except ValueError as e:
        raise ConfigError(f"config field 'physics': {e}") from None
    return cfg


def rod_params(cfg: EnvConfig):
    """The physics.RodParams of the scenario (n_arms from the config, overrides from 'physics')."""
    from tamarl_jax.physics import RodParams

    return RodParams(n_arms=cfg.n_arms, **cfg.physics_overrides())


def from_dict(data: dict, **overrides) -> EnvConfig:
    """EnvConfig from a mapping (as read from YAML) with keyword overrides applied on top;
    nested overrides use the section name, e.g. ``schedule={'time_window': 40}``."""
    data = dict(data or {})
    for k, v in overrides.items():
        if k in _SECTIONS and isinstance(v, dict):
            data[k] = {**(data.get(k) or {}), **v}
        elif k == "physics" and isinstance(v, dict):
            data[k] = {**(data.get(k) or {}), **v}
        else:
            data[k] = v
    _check_keys("", data, EnvConfig)
    kw = {}
    for name, cls in _SECTIONS.items():
        if name in data:
            kw[name] = _section(name, data.pop(name), cls)
    if "physics" in data:
        phys = data.pop("physics")
        if not isinstance(phys, dict):
            _fail("physics", "a mapping of physics.RodParams fields", phys)
        kw["physics"] = tuple(sorted(phys.items()))
    for f in dataclasses.fields(EnvConfig):
        if f.name in data:
            v = data.pop(f.name)
            if f.name == "name":
                if not isinstance(v, str) or not v:
                    _fail("name", "a non-empty string", v)
                kw[f.name] = v
            elif isinstance(f.default, bool):
                if not isinstance(v, bool):
                    _fail(f.name, "true or false", v)
                kw[f.name] = v
            elif isinstance(f.default, int):
                kw[f.name] = _num(f.name, v, 0, 10**6, integer=True)
            else:
                kw[f.name] = _num(f.name, v, 0.0, 1e6)
    return validate(EnvConfig(**kw))


def load(name_or_path: str, **overrides) -> EnvConfig:
    """Config by scenario name (``configs/<name>.yaml``) or path to a YAML file."""
    path = name_or_path
    if not os.path.exists(path):
        path = os.path.join(CONFIG_DIR, f"{name_or_path}.yaml")
    if not os.path.exists(path):
        known = sorted(f[:-5] for f in os.listdir(CONFIG_DIR) if f.endswith(".yaml")) if os.path.isdir(CONFIG_DIR) else []
        raise ConfigError(f"no scenario config '{name_or_path}'; known scenarios: {known}")
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    env = data.pop("env", data)
    return from_dict(env, **overrides)
