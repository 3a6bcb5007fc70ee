"""PILCO policies: deterministic state feedback ``u = mid + half * sin(ũ(x))``.

``ũ`` is an RBF network (a deterministic GP, PILCO's ``conGaussd``), a linear map, or their
sum (an RBF network with a global linear feedback); the sine
squashing keeps actions inside the action box and has exact Gaussian moments (``gSin``).
Policies work in whatever units the env's observations are in: Π units on a
:class:`~pi_mdp.PiMDPWrapper`, natural units otherwise.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from pi_pilco.moments.gp0 import GPMomentParams, gp_moment_match
from pi_pilco.moments.policy import squashed_moments

__all__ = ["LinearPolicy", "PILCOPolicy", "RBFLinearPolicy", "RBFPolicy", "make_policy"]

DTYPE = torch.float64


class PILCOPolicy(BasePolicy):
    """Base class of PILCO's deterministic, sine-squashed policies.

    :param observation_space: a 1-D Box.
    :param action_space: a bounded 1-D Box.
    """

    action_mid: torch.Tensor
    action_half: torch.Tensor

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box) -> None:
        super().__init__(observation_space, action_space, squash_output=False)
        low = torch.as_tensor(action_space.low, dtype=DTYPE)
        high = torch.as_tensor(action_space.high, dtype=DTYPE)
        self.register_buffer("action_mid", (high + low) / 2)
        self.register_buffer("action_half", (high - low) / 2)
        self.obs_dim = int(np.prod(observation_space.shape))
        self.action_dim = int(np.prod(action_space.shape))

    # -- what subclasses define
    def pre_squash(self, obs: torch.Tensor) -> torch.Tensor:
        """The unsquashed action ``ũ(x)`` of a batch of observations ``(..., D)``."""
        raise NotImplementedError

    def pre_squash_moments(
        self, m: torch.Tensor, S: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Moments ``(M, V, S⁻¹Cov[x, ũ])`` of ``ũ(x)`` for ``x ~ N(m, S)``."""
        raise NotImplementedError

    def initialise(self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator) -> None:
        """(Re)draw the parameters for data of the given per-dimension mean and std."""
        raise NotImplementedError

    # -- shared
    def forward(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """Actions for a batch of observations (the policy is deterministic)."""
        return self.action_mid + self.action_half * torch.sin(self.pre_squash(obs.to(DTYPE)))

    def _predict(self, observation: Any, deterministic: bool = True) -> torch.Tensor:
        return self.forward(torch.as_tensor(observation), deterministic)

    def moment_match(
        self, m: torch.Tensor, S: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Moments ``(M_u, S_u, S⁻¹Cov[x, u])`` of the squashed action for ``x ~ N(m, S)``.

        The cross term is chained as in PILCO's ``conCat``: ``C_xu = C_xũ @ C_ũu``
        (:func:`~pi_pilco.moments.policy.squashed_moments`).
        """
        return squashed_moments(self.pre_squash_moments, self.action_half, m, S, self.action_mid)


class RBFPolicy(PILCOPolicy):
    """Radial-basis-function network ``ũ_f(x) = Σ_i w_fi exp(-½ (x - c_i)ᵀ Λ_f⁻¹ (x - c_i))``.

    :param observation_space: a 1-D Box.
    :param action_space: a bounded 1-D Box.
    :param n_basis: number of basis functions (30 is a common choice with Gymnasium's pendulum).
    :param min_lengthscale: floor on the initial lengthscales and on the spread of the initial
        centres, in the policy's input units (MATLAB PILCO starts from lengthscales ~1). The
        default 0 keeps the data's own spread, which makes natural and Π initialisations
        equivalent.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        n_basis: int = 30,
        min_lengthscale: float = 0.0,
    ) -> None:
        super().__init__(observation_space, action_space)
        if n_basis < 1:
            raise ValueError(f"n_basis must be >= 1, got {n_basis}")
        if not min_lengthscale >= 0:
            raise ValueError(f"min_lengthscale must be >= 0, got {min_lengthscale}")
        self.n_basis = n_basis
        self.min_lengthscale = float(min_lengthscale)
        D, F = self.obs_dim, self.action_dim
        self.centers = nn.Parameter(torch.zeros(n_basis, D, dtype=DTYPE))
        self.weights = nn.Parameter(torch.zeros(F, n_basis, dtype=DTYPE))
        self.log_lengthscales = nn.Parameter(torch.zeros(F, D, dtype=DTYPE))

    def _params(self) -> GPMomentParams:
        F = self.action_dim
        return GPMomentParams(
            X=self.centers,
            beta=self.weights,
            iK=None,
            lengthscales=self.log_lengthscales.exp(),
            signal_variance=torch.ones(F, dtype=DTYPE),
        )

    def pre_squash(self, obs: torch.Tensor) -> torch.Tensor:
        diff = obs.unsqueeze(-2).unsqueeze(-2) - self.centers  # (..., 1, N, D)
        scaled = diff / self.log_lengthscales.exp().unsqueeze(-2)  # (..., F, N, D)
        phi = torch.exp(-0.5 * (scaled**2).sum(-1))  # (..., F, N)
        return (phi * self.weights).sum(-1)

    def pre_squash_moments(
        self, m: torch.Tensor, S: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return gp_moment_match(self._params(), m, S)

    def initialise(self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator) -> None:
        """Centres drawn around the data, lengthscales of the data's spread, small weights.

        The spread is floored at ``min_lengthscale``: after a random episode the data cover
        little of the state space (a hanging pole barely changes cos θ), and basis functions
        that narrow leave the policy blind where the swing-up must end.
        """
        D, F, N = self.obs_dim, self.action_dim, self.n_basis
        std = std.clamp_min(self.min_lengthscale)
        with torch.no_grad():
            noise = torch.randn(N, D, generator=generator, dtype=DTYPE)
            self.centers.copy_(mean + std * noise)
            self.log_lengthscales.copy_(torch.log(std).expand(F, D))
            self.weights.copy_(0.1 * torch.randn(F, N, generator=generator, dtype=DTYPE))


class LinearPolicy(PILCOPolicy):
    """Linear state feedback ``ũ = A x + b`` (PILCO's ``conlin``), sine-squashed.

    :param observation_space: a 1-D Box.
    :param action_space: a bounded 1-D Box.
    """

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box) -> None:
        super().__init__(observation_space, action_space)
        self.A = nn.Parameter(torch.zeros(self.action_dim, self.obs_dim, dtype=DTYPE))
        self.b = nn.Parameter(torch.zeros(self.action_dim, dtype=DTYPE))

    def pre_squash(self, obs: torch.Tensor) -> torch.Tensor:
        return obs @ self.A.T + self.b

    def pre_squash_moments(
        self, m: torch.Tensor, S: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        # exact for a linear map: Cov[x, ũ] = S Aᵀ, so S⁻¹Cov[x, ũ] = Aᵀ
        return self.A @ m + self.b, self.A @ S @ self.A.T, self.A.T

    def initialise(self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator) -> None:
        """Small random gains in units of the data's std, zero offset at the data mean."""
        with torch.no_grad():
            gains = 0.1 * torch.randn(
                self.action_dim, self.obs_dim, generator=generator, dtype=DTYPE
            )
            self.A.copy_(gains / std)
            self.b.copy_(-(self.A @ mean))


class RBFLinearPolicy(RBFPolicy):
    """An RBF network plus a linear feedback, ``ũ(x) = Σ_i w_i φ_i(x) + A x + b``.

    The RBF part shapes the swing-up; the linear part is a gain that holds everywhere, as a
    stabilising feedback about the target must, where basis functions only act near their
    centres. Its moments are exact sums: with ``C = S⁻¹Cov[x, ũ_RBF]``,
    ``V = V_RBF + A S Aᵀ + Cᵀ S Aᵀ + A S C`` and ``S⁻¹Cov[x, ũ] = C + Aᵀ``.

    :param observation_space: a 1-D Box.
    :param action_space: a bounded 1-D Box.
    :param n_basis: number of basis functions.
    :param min_lengthscale: floor on the initial lengthscales (see :class:`RBFPolicy`).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        n_basis: int = 30,
        min_lengthscale: float = 0.0,
    ) -> None:
        super().__init__(observation_space, action_space, n_basis, min_lengthscale)
        self.A = nn.Parameter(torch.zeros(self.action_dim, self.obs_dim, dtype=DTYPE))
        self.b = nn.Parameter(torch.zeros(self.action_dim, dtype=DTYPE))

    def pre_squash(self, obs: torch.Tensor) -> torch.Tensor:
        return super().pre_squash(obs) + obs @ self.A.T + self.b

    def pre_squash_moments(
        self, m: torch.Tensor, S: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        M, V, C = super().pre_squash_moments(m, S)
        cross = C.T @ S @ self.A.T  # Cov[ũ_RBF, A x]
        V = V + self.A @ S @ self.A.T + cross + cross.T
        return M + self.A @ m + self.b, V, C + self.A.T

    def initialise(self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator) -> None:
        """The RBF part as :meth:`RBFPolicy.initialise`, and no linear feedback (A = 0, b = 0):
        the optimiser grows the gain where the predicted return asks for it."""
        super().initialise(mean, std, generator)
        with torch.no_grad():
            self.A.zero_()
            self.b.zero_()


def make_policy(
    policy_class: type[PILCOPolicy],
    observation_space: spaces.Box,
    action_space: spaces.Box,
    policy_kwargs: dict[str, Any],
) -> PILCOPolicy:
    """``policy_class(observation_space, action_space, **policy_kwargs)``.

    :raises ValueError: naming the keyword arguments that are not parameters of the class,
        and the valid ones.
    """
    known = set(inspect.signature(policy_class).parameters) - {"observation_space", "action_space"}
    unknown = sorted(set(policy_kwargs) - known)
    if unknown:
        raise ValueError(
            f"policy_kwargs {unknown} are not parameters of {policy_class.__name__}; "
            f"valid: {sorted(known)}"
        )
    return policy_class(observation_space, action_space, **policy_kwargs)
