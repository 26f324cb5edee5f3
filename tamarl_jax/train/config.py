"""Training-run configuration: a YAML file with ``algo``, ``scenario``, ``env`` (env config
overrides), ``mappo`` (``MAPPOConfig`` fields: the on-policy algorithms), ``offpolicy``
(``algos.off_policy.OffPolicyConfig`` fields: the off-policy algorithms), ``safety``
(``safety.SafetyConfig`` fields), ``scheduler`` (``algos.scheduler.SchedulerConfig`` fields) and
``run`` (``RunConfig`` fields) sections. A file may hold both algorithm sections, so one config
serves every algorithm: the section of the chosen ``algo`` is used, the other is checked for
unknown fields and otherwise unused."""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import yaml

from tamarl_jax.algos import registry
from tamarl_jax.algos.mappo import ConfigError, MAPPOConfig
from tamarl_jax.algos.off_policy import ConfigError as OffPolicyConfigError
from tamarl_jax.algos.off_policy import OffPolicyConfig
from tamarl_jax.algos.scheduler import SchedulerConfig, SchedulerConfigError
from tamarl_jax.safety import SafetyConfig, SafetyConfigError


class TrainConfigError(ConfigError):
    """A training config file or argument is invalid; the message names the field."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Driver settings. seeds: independent runs trained together under vmap. seed: base PRNG
    seed (run i uses fold_in(PRNGKey(seed), i)). chunk_updates: updates per jitted chunk (the
    checkpoint and progress granularity). eval_every: evaluate every this many updates (a
    multiple of chunk_updates; 0 = only at the end). eval_episodes / eval_seed: the fixed
    evaluation layouts. gif: write a rollout GIF of seed 0 after the final evaluation.
    gif_frames: frames of the GIF, chosen where the arms move (see ``envs.render``).
    tensorboard: also write TensorBoard event files to ``<out>/tensorboard``. keep_checkpoints: checkpoints kept on disk.
    max_wall_s: wall-clock budget [s] of one invocation (initialisation and compilation included):
    no new chunk starts once it is spent; the run then evaluates, writes its results with the
    number of updates done, and can be continued with ``--resume`` (0 = no budget). devices:
    devices the environment batch is split over (``train.sharding``; mappo.num_envs must be a
    multiple of it; "auto": for MAPPO and TA-MAPPO all of the default backend's devices, on a
    CPU one host device per core, reduced to the largest count that divides num_envs, and one
    device for the other algorithms); a run may resume on another device count."""

    seeds: int = 2
    seed: int = 0
    chunk_updates: int = 10
    eval_every: int = 0
    eval_episodes: int = 8
    eval_seed: int = 12345
    gif: bool = True
    gif_frames: int = 40
    keep_checkpoints: int = 2
    tensorboard: bool = False
    max_wall_s: float = 0.0
    devices: int | str = 1

    def validate(self) -> "RunConfig":
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("gif", "tensorboard"):
                if not isinstance(v, bool):
                    raise TrainConfigError(f"run.{f.name} must be true or false, got {v!r}")
                continue
            if f.name == "max_wall_s":
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                    raise TrainConfigError(f"run.max_wall_s must be a number of seconds >= 0 (0: no budget), got {v!r}")
                continue
            if f.name == "devices":
                if v != "auto" and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
                    raise TrainConfigError(f"run.devices must be an integer >= 1 or \"auto\", got {v!r}")
                continue
            lo = 0 if f.name in ("seed", "eval_every", "eval_seed") else 1
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise TrainConfigError(f"run.{f.name} must be an integer >= {lo}, got {v!r}")
        if self.eval_every % self.chunk_updates:
            raise TrainConfigError(f"run.eval_every must be a multiple of run.chunk_updates = {self.chunk_updates}, "
                                   f"got {self.eval_every}")
        return self


TOP_KEYS = ("algo", "scenario", "env", "mappo", "offpolicy", "safety", "scheduler", "run")


def _fields(section: str, data: Any, cls) -> dict:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise TrainConfigError(f"{section} must be a mapping, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            raise TrainConfigError(f"unknown field {section}.{k}; allowed: {sorted(names)}")
    out = dict(data)
    for k in ("hidden", "critic_hidden"):
        if k in out and isinstance(out[k], list):
            out[k] = tuple(out[k])
    return out


def from_dict(data: dict, algo: str | None = None, seeds: int | None = None, updates: int | None = None
              ) -> tuple[MAPPOConfig | OffPolicyConfig, RunConfig]:
    """(MAPPOConfig or OffPolicyConfig, as ``algo`` needs, and RunConfig) from a parsed config
    mapping and command-line overrides (``updates``: num_updates)."""
    if not isinstance(data, dict):
        raise TrainConfigError(f"config top level must be a mapping, got {type(data).__name__}")
    for k in data:
        if k not in TOP_KEYS:
            raise TrainConfigError(f"unknown top-level field {k!r}; allowed: {list(TOP_KEYS)}")
    algo = algo or data.get("algo", "ta_mappo")
    if algo not in registry.ALGOS:
        raise TrainConfigError(f"algo must be one of {list(registry.ALGOS)}, got {algo!r}")
    env = data.get("env") or {}
    if not isinstance(env, dict):
        raise TrainConfigError(f"env must be a mapping of env config overrides, got {type(env).__name__}")
    sections = {"mappo": _fields("mappo", data.get("mappo"), MAPPOConfig),
                "offpolicy": _fields("offpolicy", data.get("offpolicy"), OffPolicyConfig)}
    for name, sec in sections.items():
        for k in ("algo", "scenario", "env_overrides"):
            if k in sec:
                raise TrainConfigError(f"{name}.{k} is set at the top level ({'env' if k == 'env_overrides' else k}:)")
    section = registry.config_section(algo)
    mappo = sections[section]
    if updates is not None:
        mappo["num_updates"] = updates
    run = _fields("run", data.get("run"), RunConfig)
    if seeds is not None:
        run["seeds"] = seeds
    try:
        if "safety" in mappo:
            raise TrainConfigError(f"{section}.safety is set at the top level (safety:)")
        if "scheduler" in mappo:
            raise TrainConfigError(f"{section}.scheduler is set at the top level (scheduler:)")
        safety = SafetyConfig(**_fields("safety", data.get("safety"), SafetyConfig))
        scheduler = SchedulerConfig(**_fields("scheduler", data.get("scheduler"), SchedulerConfig))
        mcfg = registry.config_class(algo).for_algo(algo, scenario=data.get("scenario", "simple"), env_overrides=env, safety=safety,
                                    scheduler=scheduler, **mappo)
        rcfg = RunConfig(**run).validate()
    except (ConfigError, OffPolicyConfigError, SafetyConfigError, SchedulerConfigError) as e:
        raise TrainConfigError(str(e)) from None
    except TypeError as e:
        raise TrainConfigError(f"bad config value: {e}") from None
    return mcfg, rcfg


DEFAULT_CONFIG = "simple"


def config_names() -> list[str]:
    """Names of the training configs shipped with the package (``tamarl_jax/configs/train_<name>.yaml``)."""
    from tamarl_jax.envs.config import CONFIG_DIR

    return sorted(f[len("train_"):-len(".yaml")] for f in os.listdir(CONFIG_DIR)
                  if f.startswith("train_") and f.endswith(".yaml"))


def resolve_config(name_or_path: str) -> str:
    """Path of a training config given as a YAML path, or as the name of a shipped one
    (``simple`` or ``train_simple`` -> ``tamarl_jax/configs/train_simple.yaml``), so that
    ``tamarl train --config simple`` works from any directory."""
    from tamarl_jax.envs.config import CONFIG_DIR

    if os.path.exists(name_or_path):
        return name_or_path
    name = os.path.basename(name_or_path)
    name = name[:-len(".yaml")] if name.endswith(".yaml") else name
    name = name[len("train_"):] if name.startswith("train_") else name
    if os.sep not in name_or_path.rstrip(os.sep) or name_or_path.startswith("configs" + os.sep):
        shipped = os.path.join(CONFIG_DIR, f"train_{name}.yaml")
        if os.path.exists(shipped):
            return shipped
    raise TrainConfigError(f"config file not found: {name_or_path} (give a YAML path, or the name of a shipped "
                           f"config: {', '.join(config_names())})")


def load_config(path: str = DEFAULT_CONFIG, **overrides) -> tuple[MAPPOConfig | OffPolicyConfig, RunConfig]:
    """Parse and validate a training YAML (a path or a shipped config's name, see
    ``resolve_config``); ``overrides`` as in ``from_dict``."""
    path = resolve_config(path)
    with open(path) as f:
        try:
            data = yaml.safe_load(f) or {}
        except yaml.YAMLError as e:
            raise TrainConfigError(f"{path}: not valid YAML: {e}") from None
    return from_dict(data, **overrides)


def to_dict(mcfg: MAPPOConfig | OffPolicyConfig, rcfg: RunConfig) -> dict:
    """The config mapping that ``from_dict`` turns back into (mcfg, rcfg)."""
    m = dataclasses.asdict(mcfg)
    section = registry.config_section(mcfg.algo)
    algo, scenario, env, safety = m.pop("algo"), m.pop("scenario"), m.pop("env_overrides"), m.pop("safety")
    scheduler = m.pop("scheduler")
    for k in ("hidden", "critic_hidden"):
        if k in m:
            m[k] = list(m[k])
    return {"algo": algo, "scenario": scenario, "env": env, section: m, "safety": safety, "scheduler": scheduler,
            "run": dataclasses.asdict(rcfg)}
