"""MAAC (Iqbal & Sha 2019, "Actor-Attention-Critic"), adapted to continuous actions.

The paper's MAAC has discrete actions: each agent's critic outputs Q for every action of that
agent, attending over the other agents' encoded observation-action pairs, and its soft policy
gradient uses a counterfactual baseline summed over the discrete actions. With continuous
actions that sum is an integral, so the adaptation here is MASAC's soft actor-critic
(``masac``: tanh-Gaussian actors, twin critics, learned temperature, reparameterised policy
gradient) with MASAC's centralised MLP critics replaced by twin attention critics
(``critics.AttentionQ``): arm i's Q_i takes (o_i, a_i, s) and ``attention_heads`` heads of
attention over the other arms' encoded (o_j, a_j). The reparameterised gradient needs no
baseline.
"""

from __future__ import annotations

from tamarl_jax.algos import critics, masac


def make(cfg, action_size: int):
    return masac.make(cfg, action_size, critics.AttentionQ, embed=cfg.attention_embed, heads=cfg.attention_heads,
                      hidden=cfg.critic_hidden[-1:])
