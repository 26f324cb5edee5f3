"""Training-run configuration: a YAML file with ``algo``, ``scenario``, ``env`` (env config
overrides), one section per algorithm family (``mappo``: ``MAPPOConfig`` fields, the on-policy
algorithms; ``offpolicy``: ``OffPolicyConfig`` fields, the off-policy algorithms; the sections
are those of ``algos.registry``), ``safety`` (``safety.SafetyConfig`` fields), ``scheduler``
(``algos.scheduler.SchedulerConfig`` fields) and ``run`` (``RunConfig`` fields). A file may hold
every algorithm section, so one config serves every algorithm: the section of the chosen
``algo`` is used, the others are checked for unknown fields and otherwise unused.

Dotted overrides (``section.field=value``, ``env.schedule.time_window=40``, ``algo=mappo``; the
value parsed as YAML) change the parsed mapping before it is validated, so they are checked
exactly like the file (``apply_overrides``)."""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import yaml

import copy

from tamarl_jax.algos import registry
from tamarl_jax.algos.cost import CostConfig
from tamarl_jax.algos.pretrain import PretrainConfig
from tamarl_jax.algos.scheduler import SchedulerConfig
from tamarl_jax.checks import Checker, ConfigError, is_int, suggest, unknown_field
from tamarl_jax.safety import SafetyConfig

# the package's one configuration error, under the name the training API has always used
TrainConfigError = ConfigError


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
        c = Checker("run", self)
        c.flags("gif", "tensorboard")
        v = self.max_wall_s
        c.need(not isinstance(v, bool) and isinstance(v, (int, float)) and v >= 0, "max_wall_s",
               "a number of seconds >= 0 (0: no budget)")
        c.need(self.devices == "auto" or (is_int(self.devices) and self.devices >= 1), "devices",
               'an integer >= 1 or "auto"')
        for f in ("seeds", "seed", "chunk_updates", "eval_every", "eval_episodes", "eval_seed", "gif_frames",
                  "keep_checkpoints"):
            lo = 0 if f in ("seed", "eval_every", "eval_seed") else 1
            c.need(is_int(getattr(self, f)) and getattr(self, f) >= lo, f, f"an integer >= {lo}")
        c.need(self.eval_every % self.chunk_updates == 0, "eval_every",
               f"a multiple of run.chunk_updates = {self.chunk_updates}")
        return self


def top_keys() -> tuple[str, ...]:
    """The top-level fields of a training config (the algorithm sections are the registry's, so
    an algorithm registered with a section of its own gets it)."""
    return ("algo", "scenario", "env") + registry.sections() + tuple(NESTED) + ("run",)
# an algorithm config's fields that a config file sets at the top level or in their own section
# the sections that are fields of an algorithm config, each set at the top level (safety: ...)
NESTED = {"safety": SafetyConfig, "scheduler": SchedulerConfig, "pretrain": PretrainConfig, "cost": CostConfig}
SET_ELSEWHERE = {"algo", "scenario", "env_overrides"} | set(NESTED)
SECTION_CLASSES = {**NESTED, "run": RunConfig}


def _section_class(name: str):
    """The dataclass whose fields make up section ``name``."""
    if name in SECTION_CLASSES:
        return SECTION_CLASSES[name]
    return next(r.config_class for r in registry.TABLE.values() if r.config_class.SECTION == name)


def _fields(section: str, data: Any, cls) -> dict:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{section} must be a mapping, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            raise unknown_field(section, k, names - SET_ELSEWHERE)
    out = dict(data)
    for k in ("hidden", "critic_hidden"):
        if k in out and isinstance(out[k], list):
            out[k] = tuple(out[k])
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    """(key path, value) of one ``a.b.c=value`` override; the value is parsed as YAML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must be key=value, e.g. mappo.lr=1e-3 or run.seeds=5")
    key, _, raw = text.partition("=")
    path = key.strip().split(".")
    if not all(path):
        raise ConfigError(f"override {text!r}: the key must be dotted field names, e.g. mappo.lr")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as e:
        raise ConfigError(f"override {text!r}: the value is not valid YAML ({str(e).splitlines()[0]})") from None
    if isinstance(value, bool) and raw.strip().lower() not in ("true", "false"):
        value = raw.strip()  # YAML 1.1 reads off / on / yes / no as booleans; a word was meant (safety.mode=off)
    if isinstance(value, str):
        try:  # YAML 1.1 reads 1e-3 (no dot) as a string; a number was meant (nan / inf are refused by the checks)
            value = float(value)
        except ValueError:
            pass
    return path, value


def apply_overrides(data: dict, overrides) -> dict:
    """A copy of the config mapping ``data`` with the dotted ``overrides`` set (see
    ``parse_override``). The first key must be a top-level field; a section's field must be one
    of its class's (one line naming the section and the nearest valid name otherwise); ``env``
    takes any depth (the environment's loader checks its fields)."""
    data = copy.deepcopy(data)
    for text in overrides:
        path, value = parse_override(text)
        top = path[0]
        if top not in top_keys():
            raise unknown_field("", top, top_keys())
        if top in ("algo", "scenario"):
            if len(path) > 1:
                raise ConfigError(f"override {text!r}: {top} has no fields (write {top}=...)")
            data[top] = value
            continue
        if len(path) == 1:
            raise ConfigError(f"override {text!r}: name a field of {top}, e.g. {top}.<field>=value")
        if top != "env":
            names = {f.name for f in dataclasses.fields(_section_class(top))}
            if path[1] not in names:
                raise unknown_field(top, path[1], names - SET_ELSEWHERE)
            if len(path) > 2:
                raise ConfigError(f"override {text!r}: {top}.{path[1]} has no fields")
        node = data
        for i, k in enumerate(path[:-1]):
            nxt = node.get(k)
            if nxt is None:
                nxt = node[k] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"override {text!r}: {'.'.join(path[:i + 1])} is not a mapping")
            node = nxt
        node[path[-1]] = value
    return data


def from_dict(data: dict, algo: str | None = None, seeds: int | None = None, updates: int | None = None,
              overrides=()) -> tuple[Any, RunConfig]:
    """(the chosen algorithm's config, as its registry row names, and RunConfig) from a parsed
    config mapping, dotted ``overrides`` and command-line overrides (``updates``: num_updates)."""
    if not isinstance(data, dict):
        raise ConfigError(f"config top level must be a mapping, got {type(data).__name__}")
    data = apply_overrides(data, overrides)
    for k in data:
        if k not in top_keys():
            raise unknown_field("", k, top_keys())
    algo = algo or data.get("algo", "ta_mappo")
    if algo not in registry.TABLE:
        raise ConfigError(f"algo must be one of {list(registry.TABLE)}, got {algo!r}{suggest(algo, registry.TABLE)}")
    env = data.get("env") or {}
    if not isinstance(env, dict):
        raise ConfigError(f"env must be a mapping of env config overrides, got {type(env).__name__}")
    sections = {name: _fields(name, data.get(name), _section_class(name)) for name in registry.sections()}
    for name, sec in sections.items():
        for k in ("algo", "scenario", "env_overrides"):
            if k in sec:
                raise ConfigError(f"{name}.{k} is set at the top level ({'env' if k == 'env_overrides' else k}:)")
    section = registry.config_section(algo)
    fields = sections[section]
    if updates is not None:
        fields["num_updates"] = updates
    run = _fields("run", data.get("run"), RunConfig)
    if seeds is not None:
        run["seeds"] = seeds
    for name in NESTED:
        if name in fields:
            raise ConfigError(f"{section}.{name} is set at the top level ({name}:)")
    owned = {f.name for f in dataclasses.fields(registry.TABLE[algo].config_class)}
    for name in NESTED:
        if data.get(name) is not None and name not in owned:
            raise ConfigError(f"{name}: is not a setting of algo {algo!r} (the on-policy family has it)")
    try:
        nested = {name: cls(**_fields(name, data.get(name), cls)) for name, cls in NESTED.items() if name in owned}
        mcfg = registry.config_for(algo, scenario=data.get("scenario", "simple"), env_overrides=env, **nested,
                                   **fields)
        rcfg = RunConfig(**run).validate()
    except TypeError as e:
        raise ConfigError(f"bad config value: {e}") from None
    return mcfg, rcfg


DEFAULT_CONFIG = "simple"


def config_names() -> list[str]:
    """Names of the training configs shipped with the package (``configs/train_<name>.yaml``, installed as the package ``tamarl_jax.configs``)."""
    from tamarl_jax.envs.config import CONFIG_DIR

    return sorted(f[len("train_"):-len(".yaml")] for f in os.listdir(CONFIG_DIR)
                  if f.startswith("train_") and f.endswith(".yaml"))


def resolve_config(name_or_path: str) -> str:
    """Path of a training config given as a YAML path, or as the name of a shipped one
    (``simple`` or ``train_simple`` -> ``configs/train_simple.yaml``), so that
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
    raise ConfigError(f"config file not found: {name_or_path} (give a YAML path, or the name of a shipped "
                           f"config: {', '.join(config_names())})")


def load_config(path: str = DEFAULT_CONFIG, **overrides) -> tuple[Any, RunConfig]:
    """Parse and validate a training YAML (a path or a shipped config's name, see
    ``resolve_config``); ``overrides`` as in ``from_dict`` (``overrides=[...]``: dotted ones)."""
    path = resolve_config(path)
    with open(path) as f:
        try:
            data = yaml.safe_load(f) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML: {e}") from None
    return from_dict(data, **overrides)


def to_dict(mcfg, rcfg: RunConfig) -> dict:
    """The config mapping that ``from_dict`` turns back into (mcfg, rcfg)."""
    m = dataclasses.asdict(mcfg)
    section = registry.config_section(mcfg.algo)
    algo, scenario, env = m.pop("algo"), m.pop("scenario"), m.pop("env_overrides")
    nested = {name: m.pop(name) for name in NESTED if name in m}
    for k in ("hidden", "critic_hidden"):
        if k in m:
            m[k] = list(m[k])
    return {"algo": algo, "scenario": scenario, "env": env, section: m, **nested, "run": dataclasses.asdict(rcfg)}
