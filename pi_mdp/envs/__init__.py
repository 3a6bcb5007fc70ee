"""Contextual versions of the paper's systems, registered with Gymnasium on import."""

from __future__ import annotations

import gymnasium as gym

from pi_mdp.envs.base import ContextualEnv, saturating_reward

__all__ = ["ContextualEnv", "register_envs", "saturating_reward"]

PENDULUM_ID = "pi_mdp/Pendulum-v0"
CARTPOLE_ID = "pi_mdp/CartpoleSwingup-v0"


def register_envs() -> None:
    """Register ``pi_mdp/Pendulum-v0`` and ``pi_mdp/CartpoleSwingup-v0`` (idempotent)."""
    registry = gym.envs.registry
    if PENDULUM_ID not in registry:
        gym.register(
            PENDULUM_ID,
            entry_point="pi_mdp.envs.pendulum:ContextualPendulumEnv",
            max_episode_steps=200,
        )
    if CARTPOLE_ID not in registry:
        gym.register(
            CARTPOLE_ID,
            entry_point="pi_mdp.envs.cartpole:ContextualCartpoleEnv",
            max_episode_steps=200,
        )
