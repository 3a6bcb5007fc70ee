"""A Π-GP for any Π-policy: transitions of a wrapped env at the nominal context and the GP
fitted on them (what :class:`~pi_pilco.GPContextEstimator` needs besides a PiPILCO model)."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from pi_mdp import PiMDPWrapper
from pi_pilco.gp import GPDynamicsModel

__all__ = ["collect_pi_transitions", "fit_pi_dynamics"]


def collect_pi_transitions(
    env: PiMDPWrapper,
    n_episodes: int = 3,
    steps: int = 100,
    seed: int = 0,
    actor: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Π-unit GP data ``(inputs, targets)`` from a few episodes of a wrapped env.

    :param env: a :class:`~pi_mdp.PiMDPWrapper` env at the context the data are for.
    :param n_episodes: episodes to run.
    :param steps: env steps per episode (fewer if it ends).
    :param seed: seed of the resets and of the random actions.
    :param actor: Π observation -> Π action (e.g. an SB3 model's ``predict``); default
        uniformly random Π actions.
    :return: inputs ``[obs_Π, action_Π]`` and targets ``next_obs_Π - obs_Π``.
    """
    if not isinstance(env, PiMDPWrapper):
        raise ValueError(f"collect_pi_transitions needs a PiMDPWrapper env, got {env!r}")
    space = env.action_space
    assert isinstance(space, gym.spaces.Box)
    space.seed(seed)
    inputs, targets = [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        for _ in range(steps):
            action = space.sample() if actor is None else np.asarray(actor(obs))
            nxt, _, terminated, truncated, _ = env.step(action)
            inputs.append(np.concatenate([obs, action]).astype(np.float64))
            targets.append(np.asarray(nxt, dtype=np.float64) - obs)
            obs = nxt
            if terminated or truncated:
                break
    return np.stack(inputs), np.stack(targets)


def fit_pi_dynamics(
    inputs: np.ndarray, targets: np.ndarray, iterations: int = 100, seed: int = 0
) -> GPDynamicsModel:
    """Fit a GP of the Π-dynamics on ``(inputs, targets)`` from :func:`collect_pi_transitions`
    (or an SB3 replay buffer of a wrapped env: Π observations, unscaled Π actions).

    :param inputs: ``[obs_Π, action_Π]`` rows.
    :param targets: ``next_obs_Π - obs_Π`` rows.
    :param iterations: L-BFGS iterations of the hyperparameter fit.
    :param seed: seed of the GP (inducing subset above its sparse threshold).
    """
    model = GPDynamicsModel(inputs.shape[1], targets.shape[1], seed=seed)
    model.fit(inputs, targets, iterations=iterations)
    return model
