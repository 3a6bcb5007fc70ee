"""What PILCO needs of its env: spaces it can handle, the Π units, the saturating cost."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from pi_mdp import PiMDPWrapper, PiTransform
from pi_pilco.moments.cost import saturating_cost

__all__ = [
    "EnvCost",
    "check_angle_scale",
    "check_attachable",
    "check_spaces",
    "env_cost",
    "pi_units_of",
    "units_mismatch",
]

DTYPE = torch.float64


def check_spaces(observation_space: Any, action_space: Any) -> None:
    """Refuse spaces PILCO cannot handle, with a message that says why.

    :raises TypeError: for non-Box spaces, image or multi-dimensional observations.
    :raises ValueError: for unbounded action boxes.
    """
    if not isinstance(action_space, spaces.Box):
        raise TypeError(
            f"PiPILCO needs a continuous Box action space, got {action_space}: PILCO propagates "
            "Gaussian distributions through the actions"
        )
    if len(action_space.shape) != 1:
        raise TypeError(f"PiPILCO needs a 1-D action Box, got shape {action_space.shape}")
    if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
        raise ValueError(
            f"PiPILCO needs a bounded action Box (the policy squashes with a sine to the "
            f"actuator limits), got low={action_space.low}, high={action_space.high}"
        )
    if not isinstance(observation_space, spaces.Box):
        raise TypeError(f"PiPILCO needs a Box observation space, got {observation_space}")
    if len(observation_space.shape) != 1:
        raise TypeError(
            f"PiPILCO needs a low-dimensional vector state, got observations of shape "
            f"{observation_space.shape} (images are not supported: GP dynamics on pixels)"
        )


def units_mismatch(own: dict[str, Any] | None, theirs: dict[str, Any] | None) -> str:
    """Why a model for an env with Π units ``own`` cannot take an env with ``theirs``."""
    if own is None:
        return (
            "it was trained on a natural env (no Π units), but this env is wrapped in "
            f"PiMDPWrapper (Π units {theirs}): attach the natural env"
        )
    if theirs is None:
        return (
            f"it was trained on a PiMDPWrapper env (Π units {own}), but this env is natural: "
            "wrap it in pi_mdp.PiMDPWrapper"
        )
    return f"it was trained on an env with Π units {own}, but this env has {theirs}"


def pi_units_of(env: Any) -> dict[str, Any] | None:
    """The Π units (plain data) of an env wrapped in :class:`~pi_mdp.PiMDPWrapper`, else None.

    :param env: a Gymnasium env (possibly wrapped) or a VecEnv holding one env.
    """
    if isinstance(env, VecEnv):
        if not env.env_is_wrapped(PiMDPWrapper)[0]:
            return None
        return env.get_attr("transform")[0].spec.to_dict()
    while isinstance(env, gym.Wrapper):
        if isinstance(env, PiMDPWrapper):
            return env.transform.spec.to_dict()
        env = env.env
    return None


@dataclass
class EnvCost:
    """The saturating cost of the env, evaluated in natural units.

    :param target: target natural observation ``o*``.
    :param weight: weight matrix ``W`` (natural units).
    :param to_natural: per-dimension factor ``1/k(c)`` mapping model-unit observations to
        natural ones (ones on a natural env).
    :param transform: the Π transform of a :class:`~pi_mdp.PiMDPWrapper` env, else None.
    :param context: the training context seen by the transform, else None.
    """

    target: torch.Tensor
    weight: torch.Tensor
    to_natural: torch.Tensor
    transform: PiTransform | None = None
    context: dict[str, float] | None = None

    def expected_cost(self, m: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        """``E[1 - reward]`` for a Gaussian state ``N(m, S)`` in model units.

        On a Π env the Gaussian is first mapped by Φ_Π⁻¹, which is exact: the map is diagonal
        linear, so the natural mean is ``m / k`` and the covariance ``S / (k kᵀ)``.
        """
        return saturating_cost(*self._natural(m, S), self.target, self.weight)

    def _natural(self, m: torch.Tensor, S: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The Gaussian ``N(m, S)`` in natural units (Φ_Π⁻¹ is diagonal linear)."""
        k_inv = self.to_natural
        return m * k_inv, S * torch.outer(k_inv, k_inv)

    def pointwise_cost(self, obs: torch.Tensor) -> torch.Tensor:
        """``1 - reward`` at each of a batch of observations ``(N, D)`` in model units: the
        saturating cost without expectation, for particles."""
        d = obs * self.to_natural - self.target
        return 1.0 - torch.exp(-0.5 * ((d @ self.weight) * d).sum(-1))

    def exploring_cost(self, m: torch.Tensor, S: torch.Tensor, b: float) -> torch.Tensor:
        """``E[c] + b·std[c]`` (PILCO's exploration term, MATLAB PILCO's ``cost.expl``):
        ``b < 0`` rewards uncertainty about the cost (a state distribution spread across the
        cost's edge, as where the model is unsure near the target), ``b > 0`` penalises it.

        :param m: state mean in model units. :param S: its covariance.
        :param b: weight of the cost's standard deviation.
        """
        mean, var = saturating_cost(*self._natural(m, S), self.target, self.weight, True)
        # sqrt has an infinite slope at 0: a floor keeps the gradient finite
        return mean + b * var.clamp_min(1e-12).sqrt()


def env_cost(
    env: VecEnv, obs_dim: int, target: Any | None = None, weight: Any | None = None
) -> EnvCost:
    """Read the cost (o*, W) and, on a Π env, the transform from a (vectorised) env.

    :param env: a VecEnv with one env.
    :param obs_dim: observation length the model sees.
    :param target: override for ``o*`` (natural units), else ``env.unwrapped.reward_target``.
    :param weight: override for ``W``, else ``env.unwrapped.reward_weight``.
    :raises ValueError: when the env exposes no cost and none is given, shapes mismatch, or
        W is not finite, symmetric and positive semi-definite.
    """
    is_pi = bool(env.env_is_wrapped(PiMDPWrapper)[0])
    transform: PiTransform | None = None
    context: dict[str, float] | None = None
    to_natural = torch.ones(obs_dim, dtype=DTYPE)
    if is_pi:
        transform = env.get_attr("transform")[0]
        context = dict(env.get_attr("context")[0])
        if env.get_attr("context_groups_in_observation")[0]:
            raise ValueError(
                "PiPILCO cannot use PiMDPWrapper(context_groups_in_observation=True): the "
                "context groups are constant at training time, a degenerate GP input"
            )
        k = np.asarray(transform.observation_scale(context), dtype=np.float64)
        to_natural = torch.as_tensor(1.0 / k, dtype=DTYPE)
    if target is None or weight is None:
        inner = env.get_attr("unwrapped")[0]
        if not (hasattr(inner, "reward_target") and hasattr(inner, "reward_weight")):
            raise ValueError(
                f"{type(inner).__name__} exposes no reward_target/reward_weight: pass "
                "PiPILCO(..., cost_target=..., cost_weight=...) in natural units"
            )
        target = inner.reward_target if target is None else target
        weight = inner.reward_weight if weight is None else weight
    target_t = torch.as_tensor(np.asarray(target, dtype=np.float64))
    weight_t = torch.as_tensor(np.asarray(weight, dtype=np.float64))
    if target_t.shape != (obs_dim,) or weight_t.shape != (obs_dim, obs_dim):
        raise ValueError(
            f"cost_target must have shape ({obs_dim},) and cost_weight ({obs_dim}, {obs_dim}); "
            f"got {tuple(target_t.shape)} and {tuple(weight_t.shape)}"
        )
    if not (torch.isfinite(target_t).all() and torch.isfinite(weight_t).all()):
        raise ValueError(
            f"cost_target and cost_weight must be finite, got {target_t.tolist()} and "
            f"{weight_t.tolist()}"
        )
    eigenvalues = torch.linalg.eigvalsh(0.5 * (weight_t + weight_t.T))
    tolerance = 1e-10 * max(1.0, float(weight_t.abs().max()))
    if not torch.allclose(weight_t, weight_t.T) or float(eigenvalues.min()) < -tolerance:
        raise ValueError(
            f"cost_weight must be symmetric positive semi-definite (the saturating cost's W), "
            f"got {weight_t.tolist()} with eigenvalues {eigenvalues.tolist()}"
        )
    return EnvCost(target_t, weight_t, to_natural, transform, context)


def check_angle_scale(cost: EnvCost, pairs: tuple[tuple[int, int], ...]) -> None:
    """Refuse ``(cos, sin)`` observation pairs that model units rescale: Π units scale them by
    1 (they are dimensionless), any other scale would break cos² + sin² = 1.

    :raises ValueError: naming the pairs and their scales.
    """
    idx = [i for pair in pairs for i in pair]
    if not torch.allclose(cost.to_natural[idx], torch.ones(len(idx), dtype=DTYPE)):
        raise ValueError(
            f"angle_observations {pairs}: these observations are scaled by "
            f"{cost.to_natural[idx].tolist()} in model units; a (cos, sin) pair must be "
            "dimensionless"
        )


def check_attachable(
    env: Any, pi_units: dict[str, Any] | None, own_spaces: tuple[Any, Any]
) -> dict[str, Any] | None:
    """Refuse an env that a model for an env with Π units ``pi_units`` and spaces
    ``own_spaces`` cannot take: other spaces (natural), or other Π units or space shapes (Π:
    the boxes of a :class:`~pi_mdp.PiMDPWrapper` depend on the context it was built at).

    :return: the env's Π units (None: a natural env).
    :raises ValueError: naming what differs.
    """
    check_spaces(env.observation_space, env.action_space)
    units = pi_units_of(env)
    if units != pi_units:
        raise ValueError(f"refusing to attach the env: {units_mismatch(pi_units, units)}")
    if units is not None:
        for kind, own in zip(("observation", "action"), own_spaces, strict=True):
            theirs = getattr(env, f"{kind}_space")
            if theirs.shape != own.shape:
                raise ValueError(
                    f"the env's {kind} space has shape {theirs.shape}, the model's {own.shape}"
                )
    return units
