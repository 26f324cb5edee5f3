"""A fast two-agent point-mass task with the arms environment's interface, for checking that a
learner learns (tests, quick experiments): its step is a few dozen flops, so a test measures the
algorithm, not the rod physics.

Each agent i moves a point p_i in the plane [m] by p_i <- p_i + ``step_size`` a_i, a_i in
(-1, 1)^2, towards its own goal g_i; positions and goals are drawn uniformly in
[-``extent``, ``extent``]^2. Reward of agent i per step: -|p_i - g_i| [m], minus
``collision_penalty`` for both agents while the points are closer than ``collision_radius``
(their paths often cross, so the task couples them). An episode is ``horizon`` steps; its end
is a time limit (``info["truncated"]`` = 1).

The interface the training programs read: ``obs`` (N, 8) = [p_i, g_i - p_i, p_j - p_i,
one-hot of i], ``info["global_state"]`` (9,) = [p_1, p_2, g_1, g_2, time left / horizon],
``info["arm_rewards"]`` (N,), and a stand-in for the topology, ``pipeline_state.topo``, whose
``tp`` is max(0, 1 - |p_1 - p_2| / risk_radius) and whose ``status`` is WARNING while the points
are within ``risk_radius`` (ENTANGLED within ``collision_radius``), so the topology-aware
switches (dynamic discount, dual pool) have something to act on. ``metrics["episode_return"]``
is the return so far (mean over agents), ``metrics["final_distance"]`` the mean distance to the
goals.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from tamarl_jax.envs.brax_base import Env, State
from tamarl_jax.topology import ENTANGLED, SAFE, WARNING
from tamarl_jax.topology.risk import TopoConfig


@struct.dataclass
class PointTopo:
    status: jax.Array
    tp: jax.Array


@struct.dataclass
class PointState:
    pos: jax.Array  # (2, 2) [m]
    goal: jax.Array  # (2, 2) [m]
    t: jax.Array
    key: jax.Array
    topo: PointTopo
    ret: jax.Array


@dataclasses.dataclass(frozen=True)
class PointMassEnv(Env):
    """See the module docstring; every field is a length [m] except horizon (steps) and the
    penalty (reward units)."""

    horizon: int = 25
    step_size: float = 0.1
    extent: float = 0.8
    collision_radius: float = 0.15
    risk_radius: float = 0.4
    collision_penalty: float = 1.0
    topo_cfg: TopoConfig = TopoConfig()

    n_arms = 2
    action_size = 2
    observation_size = 8
    global_state_size = 9
    control_steps = 1

    @property
    def max_episode_steps(self) -> int:
        return self.horizon

    @property
    def backend(self) -> str:
        return "jax"

    def _topo(self, pos):
        d = jnp.linalg.norm(pos[0] - pos[1])
        status = jnp.where(d < self.collision_radius, ENTANGLED, jnp.where(d < self.risk_radius, WARNING, SAFE))
        return PointTopo(status=status.astype(jnp.int32), tp=jnp.maximum(0.0, 1.0 - d / self.risk_radius))

    def _obs(self, s: PointState):
        p, g = s.pos, s.goal
        other = p[::-1] - p
        return jnp.concatenate([p, g - p, other, jnp.eye(2)], axis=-1)

    def _gs(self, s: PointState):
        left = (self.horizon - s.t) / self.horizon
        return jnp.concatenate([s.pos.reshape(-1), s.goal.reshape(-1), left[None]])

    def _state(self, s: PointState, reward, done, truncated):
        dist = jnp.linalg.norm(s.pos - s.goal, axis=-1)
        return State(pipeline_state=s, obs=self._obs(s), reward=jnp.mean(reward), done=done,
                     metrics={"episode_return": s.ret, "final_distance": jnp.mean(dist)},
                     info={"arm_rewards": reward, "global_state": self._gs(s), "truncated": truncated})

    def reset(self, rng: jax.Array) -> State:
        k_p, k_g, key = jax.random.split(rng, 3)
        pos = jax.random.uniform(k_p, (2, 2), minval=-self.extent, maxval=self.extent)
        goal = jax.random.uniform(k_g, (2, 2), minval=-self.extent, maxval=self.extent)
        s = PointState(pos=pos, goal=goal, t=jnp.zeros((), jnp.int32), key=key, topo=self._topo(pos),
                       ret=jnp.zeros(()))
        z = jnp.zeros(())
        return self._state(s, jnp.zeros((2,)), z, z)

    def step(self, state: State, action: jax.Array) -> State:
        s = state.pipeline_state
        pos = s.pos + self.step_size * action
        d = jnp.linalg.norm(pos[0] - pos[1])
        reward = -jnp.linalg.norm(pos - s.goal, axis=-1) - self.collision_penalty * (d < self.collision_radius)
        t = s.t + 1
        done = (t >= self.horizon).astype(jnp.float32)
        s = s.replace(pos=pos, t=t, topo=self._topo(pos), ret=s.ret + jnp.mean(reward))
        return self._state(s, reward, done, done)
