"""Particle propagation through the GP dynamics (MC-PILCO's estimator, Amadio et al., IEEE
T-RO 2022), beside the analytic moment matching of :mod:`pi_pilco.moments`.

Each particle is a model state ``z``. One step maps it to its observation ``o(z)`` (with
angles: each θ becomes its exact ``(cos θ, sin θ)`` pair), acts with the policy ``u = π(o)``,
and draws ``Δz ~ N(μ([o; u]), diag σ²([o; u]))`` from the GP posterior by reparameterisation
(``μ + σ ε``), so that the predicted return is differentiable in the policy parameters. The
GP's latent variance is used, the convention of the moment matcher, so that both estimate the
same distribution. Nothing is approximated by a Gaussian: the particles keep multi-modal
predictions (a pole that may fall either way), and the cost is evaluated at each particle.

With the base noise ``ε`` held fixed (common random numbers, :class:`ParticleNoise`) the
predicted return is a deterministic, smooth function of the policy parameters, which L-BFGS
can optimise as it optimises the moment-matched one (the PEGASUS idea).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from pi_pilco.gp.posterior import predictive

if TYPE_CHECKING:
    from pi_pilco.angles import AngleLayout
    from pi_pilco.moments.gp0 import GPMomentParams

__all__ = ["ParticleNoise", "observations_of_states", "particle_rollout"]

DTYPE = torch.float64
#: variance floor under the square root (its slope is infinite at 0)
_VAR_FLOOR = 1e-12


@dataclass(frozen=True)
class ParticleNoise:
    """The base noise of a particle rollout, drawn on demand from one seed: the initial
    states' ``(N, D)`` and then each step's ``(N, D)``, so that any horizon sees the same
    noise on the steps it shares with another.

    :param seed: seed of the noise's own generator (never a global stream).
    :param n_particles: number of particles ``N``.
    :param state_dim: entries of the model state ``D``.
    """

    seed: int
    n_particles: int
    state_dim: int

    def draw(self, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(initial (N, D), steps (H, N, D))`` standard normal noise."""
        gen = torch.Generator().manual_seed(self.seed)
        shape = (horizon + 1, self.n_particles, self.state_dim)
        noise = torch.randn(shape, generator=gen, dtype=DTYPE)
        return noise[0], noise[1:]


def observations_of_states(z: torch.Tensor, layout: AngleLayout | None) -> torch.Tensor:
    """The observations ``(N, D_o)`` of model states ``z (N, D)``: ``z`` itself without angles,
    else each θ replaced by its ``(cos θ, sin θ)`` pair at the observation's indices."""
    if layout is None:
        return z
    theta = z[:, list(layout.angle_state)]
    augmented = torch.cat([z, torch.sin(theta), torch.cos(theta)], 1)  # as trig_augment's
    return augmented[:, list(layout.obs_from_aug)]


def particle_rollout(
    m0: torch.Tensor,
    S0: torch.Tensor,
    policy: Callable[[torch.Tensor], torch.Tensor],
    dynamics: GPMomentParams,
    horizon: int,
    noise: ParticleNoise,
    cost: Callable[[torch.Tensor], torch.Tensor] | None = None,
    layout: AngleLayout | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Particles from ``N(m0, S0)`` through ``horizon`` closed-loop steps of the GP dynamics.

    :param m0: initial state mean ``(D,)``.
    :param S0: initial state covariance ``(D, D)`` (positive semi-definite).
    :param policy: actions ``(N, F)`` of observations ``(N, D_o)``.
    :param dynamics: the GP posterior on ``[o; u]`` that predicts ``Δz`` (``D`` outputs).
    :param horizon: number of steps ``H``.
    :param noise: the base noise (fixed noise: a deterministic rollout).
    :param cost: per-particle costs ``(N,)`` of observations ``(N, D_o)``, evaluated after
        each step, or None.
    :param layout: where the angles are in the observation, or None (the state is the
        observation).
    :return: ``(states (H+1, N, D), costs (H, N) or None)``.
    """
    if noise.state_dim != m0.shape[0]:
        raise ValueError(
            f"the particle noise has state_dim={noise.state_dim}, the state has {m0.shape[0]}"
        )
    eps0, eps = noise.draw(horizon)
    z = m0 + eps0 @ _sqrt_psd(S0).mT
    states, costs = [z], []
    o = observations_of_states(z, layout)
    for t in range(horizon):
        mean, var = predictive(dynamics, torch.cat([o, policy(o)], 1))  # (D, N) each
        z = z + (mean + var.clamp_min(_VAR_FLOOR).sqrt() * eps[t].mT).mT
        o = observations_of_states(z, layout)  # the cost's and the next step's policy input
        states.append(z)
        if cost is not None:
            costs.append(cost(o))
    return torch.stack(states), (torch.stack(costs) if cost is not None else None)


def _sqrt_psd(S: torch.Tensor) -> torch.Tensor:
    """A square root ``L`` with ``L Lᵀ = S`` of a positive semi-definite ``S``: its Cholesky
    factor, or the symmetric root when ``S`` is singular (a state entry known exactly)."""
    chol, info = torch.linalg.cholesky_ex(S)
    if int(info) == 0:
        return chol
    values, vectors = torch.linalg.eigh(S)
    return vectors * values.clamp_min(0.0).sqrt()
