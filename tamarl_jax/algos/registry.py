"""Every training algorithm, as one table: its name, config class, ``make_train``, the metrics it
logs and what it can do. The CLI's choices, the config loader's sections, the driver's log
columns and its device rule all read this table; adding an algorithm is one module (its
``make_train``, or an ``on_policy.ActorUpdate`` / an off-policy ``Losses``) plus one row
(``register``).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from tamarl_jax.algos import facmac, happo, maac, maddpg, mappo, masac, off_policy, on_policy, qddpg
from tamarl_jax.algos.core import TOPOLOGY_SWITCHES, CommonConfig, Trainer
from tamarl_jax.checks import ConfigError

# metrics every algorithm logs (per update; algos.rollout), before its own
COMMON_METRIC_KEYS = ("update", "env_steps", "episodes", "episode_return", "episode_return_eval", "completion_rate",
                      "episode_entangled", "idle_rate", "step_reward", "nonfinite_steps", "reset_pool_reused")
# the PPO update's metrics (algos.mappo)
PPO_METRIC_KEYS = ("loss", "pg_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "grad_norm", "log_std",
                   "risk_head_loss")
# the on-policy family's metrics of the safety layer, the cost and the warm start in learning
# (algos.on_policy; each logged where its feature is on)
SIGNAL_METRIC_KEYS = ("executed_moved", "executed_saturated", "intervention_loss", "ratio_capped", "cost_episode",
                      "lagrange_multiplier", "cost_value_loss", "dapg_weight", "residual_clipped")
# HAPPO / HATRPO's own metrics (algos.happo): the critic's loss, the mean M-factor and ratio, and
# HATRPO's line-search outcome
TRUST_REGION_METRIC_KEYS = ("critic_loss", "factor_mean", "ratio_mean", "accepted", "kl", "surrogate_gain",
                            "step_fraction")


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """One row of the table.

    name: the algorithm's name (``--algo``, the config's ``algo``). config_class: its config (a
    ``core.CommonConfig``; its ``SECTION`` is the YAML section of its fields). make_train:
    (config, env or None) -> ``core.Trainer``. switches: the config fields the name sets (the
    TA variants' topology switches). metric_keys: the metrics it logs beyond the common ones, in
    the order of the metrics.csv columns. multi_device: ``run.devices: auto`` splits its
    environment batch over every device (the others take one device unless a count is given).
    trust_region: it reports trust-region metrics (HAPPO / HATRPO). replay: it keeps a replay
    buffer in its state (the checkpoints carry it).
    """

    name: str
    config_class: type
    make_train: Callable[..., Trainer]
    switches: dict = dataclasses.field(default_factory=dict)
    metric_keys: tuple = ()
    multi_device: bool = False
    trust_region: bool = False
    replay: bool = False


def _on_policy(plugin: on_policy.ActorUpdate) -> Callable[..., Trainer]:
    return lambda cfg, env=None: on_policy.make_train(cfg, plugin, env)


def _off_policy(family: Callable) -> Callable[..., Trainer]:
    return lambda cfg, env=None: off_policy.make_train(cfg, family, env)


def _ta(on: bool, extra: tuple = ()) -> dict:
    return {k: on for k in TOPOLOGY_SWITCHES + extra}


_ROWS = [
    Algorithm("mappo", on_policy.MAPPOConfig, _on_policy(mappo.PPO), _ta(False), PPO_METRIC_KEYS + SIGNAL_METRIC_KEYS,
              multi_device=True),
    Algorithm("ta_mappo", on_policy.MAPPOConfig, _on_policy(mappo.PPO), _ta(True), PPO_METRIC_KEYS + SIGNAL_METRIC_KEYS,
              multi_device=True),
    Algorithm("happo", on_policy.MAPPOConfig, _on_policy(happo.HAPPO), _ta(False),
              PPO_METRIC_KEYS + TRUST_REGION_METRIC_KEYS + SIGNAL_METRIC_KEYS, trust_region=True),
    Algorithm("hatrpo", on_policy.MAPPOConfig, _on_policy(happo.HATRPO), _ta(False),
              PPO_METRIC_KEYS + TRUST_REGION_METRIC_KEYS + SIGNAL_METRIC_KEYS, trust_region=True),
]
for _family in (maddpg, masac, qddpg, maac, facmac):
    _name = _family.__name__.rsplit(".", 1)[-1]
    for _prefix, _on in (("", False), ("ta_", True)):
        _ROWS.append(Algorithm(_prefix + _name, off_policy.OffPolicyConfig, _off_policy(_family.make),
                               _ta(_on, ("dual_pool",)), off_policy.METRIC_KEYS + off_policy.COST_METRIC_KEYS,
                               replay=True))

TABLE: dict[str, Algorithm] = {row.name: row for row in _ROWS}


def register(row: Algorithm) -> None:
    """Add ``row`` to the table (a name already taken is refused)."""
    if row.name in TABLE:
        raise ConfigError(f"algorithm {row.name!r} is registered already")
    if not (isinstance(row.config_class, type) and issubclass(row.config_class, CommonConfig)):
        raise ConfigError(f"algorithm {row.name!r}: config_class must be a core.CommonConfig subclass")
    TABLE[row.name] = row


def names() -> tuple[str, ...]:
    """Every algorithm's name, in the table's order."""
    return tuple(TABLE)


def get(algo: str) -> Algorithm:
    """The row of ``algo``; ConfigError naming the known algorithms otherwise."""
    if algo not in TABLE:
        raise ConfigError(f"algo must be one of {list(TABLE)}, got {algo!r}")
    return TABLE[algo]


def sections() -> tuple[str, ...]:
    """The YAML sections of the algorithms' own fields (``mappo``, ``offpolicy``, ...)."""
    return tuple(dict.fromkeys(row.config_class.SECTION for row in TABLE.values()))


def config_for(algo: str, **fields) -> CommonConfig:
    """The validated config of ``algo``: its class with the row's switches, then ``fields``."""
    row = get(algo)
    return row.config_class(algo=algo, **{**row.switches, **fields}).validate()


def config_class(algo: str) -> type:
    return get(algo).config_class


def config_section(algo: str) -> str:
    """The YAML section holding ``algo``'s fields."""
    return get(algo).config_class.SECTION


def make_train(cfg: CommonConfig, env=None) -> Trainer:
    """The ``Trainer`` of ``cfg`` (its ``algo``'s row)."""
    row = get(cfg.algo)
    if not isinstance(cfg, row.config_class):
        raise ConfigError(f"algo {cfg.algo!r} takes a {row.config_class.__name__}, got a {type(cfg).__name__}")
    return row.make_train(cfg, env)


# the order of the metrics.csv columns: the episode metrics interleaved with PPO's as they have
# always been written, then the trust-region, scheduler, off-policy and safety metrics
_COLUMN_ORDER = (COMMON_METRIC_KEYS[:9] + PPO_METRIC_KEYS[:-1] + COMMON_METRIC_KEYS[9:] + PPO_METRIC_KEYS[-1:]
                 + TRUST_REGION_METRIC_KEYS)


def log_keys(algo: str, extra: tuple = ()) -> tuple[str, ...]:
    """metrics.csv's columns for ``algo`` (those present in an update's metrics are written):
    the common metrics, the algorithm's own and ``extra`` (the scheduler's, the safety
    layer's), the known ones in their usual order, new ones after them in the order given."""
    keys = dict.fromkeys(COMMON_METRIC_KEYS + get(algo).metric_keys + extra)
    known = [k for k in _COLUMN_ORDER if k in keys]
    return tuple(known + [k for k in keys if k not in known])
