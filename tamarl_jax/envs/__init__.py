"""Multi-arm maintenance environment: task chains, scheduling and allocation (``tasks``)."""

from tamarl_jax.envs import tasks
