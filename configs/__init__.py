"""Scenario and training configs (YAML), shipped in the wheel as the package ``tamarl_jax.configs``."""
