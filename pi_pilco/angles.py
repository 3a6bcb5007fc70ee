"""Angles as angles: PILCO's trigonometric state augmentation (MATLAB pilcoV0.9 ``gTrig.m``).

An observation may hold an angle as a pair ``(cos θ, sin θ)``. A Gaussian over such a pair is a
poor state distribution (it leaves the unit circle) and the GP targets ``Δcos θ``, ``Δsin θ``
are very non-linear in the angular velocity. MATLAB PILCO instead propagates θ itself and
*augments* the state with ``(sin θ, cos θ)`` by exact moment matching wherever a function of the
state needs them (GP inputs, policy inputs, cost); the GP predicts ``Δθ``, near-linear in θ̇.

Vocabulary used below, for an observation with ``k`` angle pairs:

* **observation** ``o`` (``D_o`` entries): what the env emits and what the policy acts on.
* **state** ``z`` (``D_z = D_o - k``): the observation with each ``(cos, sin)`` pair replaced
  by θ (at the position of the cosine; the sine entry is dropped), θ unwrapped along episodes.
* **augmented state** ``x̃ = [z; sin θ_1..θ_k; cos θ_1..θ_k]`` (``D_z + 2k``), a joint Gaussian
  whose entries can be rearranged (:attr:`AngleLayout.obs_from_aug`) into an observation.

This module holds the index bookkeeping and the numpy side (states of real trajectories, the
initial state distribution); the moments of the augmentation are
:func:`pi_pilco.moments.sines.trig_augment`, and :func:`pi_pilco.moments.rollout` propagates
such a state when given an :class:`AngleLayout`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "AngleLayout",
    "angle_pairs",
    "initial_state",
    "initial_state_distribution",
    "model_states",
]


def angle_pairs(pairs: Sequence[Sequence[int]]) -> list[tuple[int, int]]:
    """``pairs`` as a list of ``(cos index, sin index)`` tuples of plain ints.

    :raises ValueError: for anything but pairs of integers (no silent rounding of 0.9 to 0).
    """
    out: list[tuple[int, int]] = []
    for pair in pairs:
        items = list(pair) if isinstance(pair, Sequence | np.ndarray) else [pair]
        if len(items) != 2 or not all(
            isinstance(i, int | np.integer) and not isinstance(i, bool) for i in items
        ):
            raise ValueError(f"angle_observations holds (cos index, sin index) pairs, got {pair!r}")
        out.append((int(items[0]), int(items[1])))
    return out


def _normalise_pairs(pairs: Sequence[Sequence[int]], obs_dim: int) -> tuple[tuple[int, int], ...]:
    out = angle_pairs(pairs)
    flat = [i for pair in out for i in pair]
    if not out:
        raise ValueError("angle_observations must name at least one (cos, sin) pair, or be None")
    if any(i < 0 or i >= obs_dim for i in flat):
        raise ValueError(f"angle_observations {out} index outside the {obs_dim} observations")
    if len(set(flat)) != len(flat):
        raise ValueError(f"angle_observations {out} use an observation index twice")
    return tuple(out)


@dataclass(frozen=True)
class AngleLayout:
    """Index bookkeeping between observations, states and augmented states.

    :param obs_dim: number of observation entries ``D_o``.
    :param pairs: ``(cos index, sin index)`` of each angle in the observation.
    """

    obs_dim: int
    pairs: tuple[tuple[int, int], ...]

    @classmethod
    def make(cls, obs_dim: int, pairs: Sequence[Sequence[int]]) -> AngleLayout:
        """Validated layout (indices in range, each index used once)."""
        return cls(int(obs_dim), _normalise_pairs(pairs, int(obs_dim)))

    @property
    def n_angles(self) -> int:
        return len(self.pairs)

    @property
    def state_dim(self) -> int:
        """``D_z = D_o - k``."""
        return self.obs_dim - self.n_angles

    @property
    def aug_dim(self) -> int:
        """``D_z + 2k``."""
        return self.state_dim + 2 * self.n_angles

    @property
    def state_from_obs(self) -> tuple[int, ...]:
        """For each state entry, the observation index it comes from (the cosine for θ)."""
        sines = {s for _, s in self.pairs}
        return tuple(j for j in range(self.obs_dim) if j not in sines)

    @property
    def angle_state(self) -> tuple[int, ...]:
        """State index of each θ, in the order of :attr:`pairs`."""
        where = {j: i for i, j in enumerate(self.state_from_obs)}
        return tuple(where[c] for c, _ in self.pairs)

    @property
    def obs_from_aug(self) -> tuple[int, ...]:
        """For each observation entry, its index in the augmented state."""
        where = {j: i for i, j in enumerate(self.state_from_obs)}
        Dz, k = self.state_dim, self.n_angles
        for p, (c, s) in enumerate(self.pairs):
            where[c] = Dz + k + p  # cos θ_p
            where[s] = Dz + p  # sin θ_p
        return tuple(where[j] for j in range(self.obs_dim))

    def angles_of(self, obs: np.ndarray) -> np.ndarray:
        """``θ = atan2(sin, cos)`` of each pair, shape ``(..., k)``, in ``(-π, π]``."""
        obs = np.asarray(obs, dtype=np.float64)
        return np.stack([np.arctan2(obs[..., s], obs[..., c]) for c, s in self.pairs], -1)

    def states_of(self, trajectory: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
        """States of a trajectory of observations ``(T, D_o)``, θ unwrapped along time.

        :param trajectory: consecutive observations of one episode.
        :param reference: angles ``(k,)`` the first θ is brought within π of (by multiples of
            2π); default: the first θ stays in ``(-π, π]``.
        :return: ``(T, D_z)`` float64.
        """
        obs = np.asarray(trajectory, dtype=np.float64).reshape(-1, self.obs_dim)
        theta = np.unwrap(self.angles_of(obs), axis=0)
        if reference is not None and len(theta):
            ref = np.asarray(reference, dtype=np.float64)
            theta = theta + 2 * np.pi * np.round((ref - theta[0]) / (2 * np.pi))
        z = obs[:, list(self.state_from_obs)].copy()
        z[:, list(self.angle_state)] = theta
        return z


def initial_state_distribution(
    samples: np.ndarray, layout: AngleLayout
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of sampled initial observations, in state units.

    Each θ is measured from the samples' circular mean (a branch cut opposite the data, so a
    pole hanging at θ ≈ ±π gives one unimodal cluster); a circular mean below ``-π/2`` is moved
    up by 2π, so the hanging start is at ``+π`` whatever the noise.

    :param samples: observations ``(N, D_o)``.
    :return: ``(mean (D_z,), covariance (D_z, D_z))``.
    """
    obs = np.asarray(samples, dtype=np.float64).reshape(-1, layout.obs_dim)
    theta = layout.angles_of(obs)
    centre = np.arctan2(np.sin(theta).mean(0), np.cos(theta).mean(0))
    centre = np.where(centre < -0.5 * np.pi, centre + 2 * np.pi, centre)
    theta = centre + np.angle(np.exp(1j * (theta - centre)))
    z = obs[:, list(layout.state_from_obs)].copy()
    z[:, list(layout.angle_state)] = theta
    D = layout.state_dim
    return z.mean(0), np.cov(z.T).reshape(D, D)


def initial_state(
    samples: np.ndarray, layout: AngleLayout | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The model's Gaussian initial state (float64, a 1e-8 jitter on the covariance) from
    sampled initial observations: their mean and covariance, in state units with ``layout``
    (:func:`initial_state_distribution`).

    :param samples: observations ``(N, D_o)`` (as the env gives them, float32 or float64).
    :param layout: where the angles are, or None (the state is the observation).
    """
    if layout is not None:
        mean_z, cov_z = initial_state_distribution(samples, layout)
        mean = torch.as_tensor(mean_z, dtype=torch.float64)
        cov = torch.as_tensor(cov_z, dtype=torch.float64)
    else:
        mean = torch.as_tensor(samples.mean(0), dtype=torch.float64)
        D = len(mean)
        cov = torch.as_tensor(np.cov(samples.T).reshape(D, D), dtype=torch.float64)
    return mean, cov + 1e-8 * torch.eye(len(mean), dtype=torch.float64)


def model_states(
    trajectory: np.ndarray, layout: AngleLayout | None, init_mean: torch.Tensor | None
) -> np.ndarray:
    """The model states of one episode's observations ``(T, D_o)``: the observations
    themselves, or with ``layout`` each θ unwrapped along the episode (so that the Δθ targets
    are continuous) and brought near the predicted start ``init_mean`` (for the plots).
    """
    if layout is None:
        return trajectory
    reference = None
    if init_mean is not None:
        reference = init_mean.numpy()[list(layout.angle_state)]
    return layout.states_of(trajectory, reference)
