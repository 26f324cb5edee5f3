"""Every training algorithm by name: its configuration class and its ``make_train``. The
driver (``train.runner``), the config loader and the CLI speak only to this table and to the
``mappo.Trainer`` every ``make_train`` returns (init, train_chunk, act)."""

from __future__ import annotations

from tamarl_jax.algos import mappo, off_policy

ON_POLICY = tuple(sorted(mappo.ALGOS))
OFF_POLICY = tuple(sorted(off_policy.ALGOS))
ALGOS = ON_POLICY + OFF_POLICY


def config_class(algo: str):
    """MAPPOConfig for the on-policy algorithms, OffPolicyConfig for the off-policy ones."""
    if algo in mappo.ALGOS:
        return mappo.MAPPOConfig
    if algo in off_policy.ALGOS:
        return off_policy.OffPolicyConfig
    raise mappo.ConfigError(f"algo must be one of {list(ALGOS)}, got {algo!r}")


def config_section(algo: str) -> str:
    """The YAML section holding ``algo``'s fields: ``mappo`` or ``offpolicy``."""
    return "mappo" if config_class(algo) is mappo.MAPPOConfig else "offpolicy"


def make_train(cfg, env=None):
    """The ``Trainer`` of a MAPPOConfig or an OffPolicyConfig."""
    if isinstance(cfg, off_policy.OffPolicyConfig):
        return off_policy.make_train(cfg, env)
    return mappo.make_train(cfg, env)
