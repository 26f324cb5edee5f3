"""The contract between an environment and the learners: what every training program, the
evaluation and the safety layer read of an environment and of its states.

An environment is a brax ``Env`` (``reset(key) -> State``, ``step(state, action) -> State``)
with the attributes of ``MultiAgentEnv``. Its ``State`` carries the multi-agent view in
``info``; the learners read it only through the accessors below, so its keys are written in one
place. ``ArmsEnv`` (the soft-arm maintenance environment) and ``PointMassEnv`` (a fast
two-agent task for checking learners) both satisfy it; ``tests/test_env_api.py`` checks them.
"""

from __future__ import annotations

from typing import Any, Optional, Protocol, runtime_checkable

import jax


@runtime_checkable
class MultiAgentEnv(Protocol):
    """n_arms: agents N. action_size: A per agent, each entry in (-1, 1). observation_size: O of
    each agent's local observation (``state.obs`` (N, O)). global_state_size: G of the
    centralised critic's input. topo_cfg: the topology thresholds (eq. 28's discounts, the
    status), or None for an environment without topology. control_steps: control steps per
    schedule step (the paper's time unit; 1 where the environment has no schedule).
    max_episode_steps: control steps of the longest episode."""

    n_arms: int
    action_size: int
    observation_size: int
    global_state_size: int
    topo_cfg: Optional[Any]
    control_steps: int
    max_episode_steps: int

    def reset(self, rng: jax.Array) -> Any: ...

    def step(self, state: Any, action: jax.Array) -> Any: ...


def global_state(state) -> jax.Array:
    """The centralised critic's input (..., G)."""
    return state.info["global_state"]


def arm_rewards(state) -> jax.Array:
    """Each agent's reward of the step that led to ``state`` (..., N)."""
    return state.info["arm_rewards"]


def truncated(state) -> jax.Array:
    """1 where the episode ended at the time limit (a truncation, not a terminal state) (...)."""
    return state.info["truncated"]


def status(state) -> jax.Array:
    """The topology status of ``state`` (SAFE / WARNING / ENTANGLED, int) (...)."""
    return state.pipeline_state.topo.status


def topological_pressure(state) -> jax.Array:
    """TP(s), the topology risk score of ``state`` (...)."""
    return state.pipeline_state.topo.tp


def episode_metrics(state) -> dict:
    """The metrics of the episode that ended last (auto-reset wrapper; ``{name: (...)}``)."""
    return state.info["episode_metrics"]


def episode_done(state) -> jax.Array:
    """1 where an episode ended on the step that led to ``state`` (auto-reset wrapper) (...)."""
    return state.info["episode_done"]
