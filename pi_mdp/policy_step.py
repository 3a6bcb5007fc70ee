"""The Π-policy step, in one place: Φ_Π of the observation, the policy, Φ_Π⁻¹ of its action,
the clip to the natural actuator box.

:class:`~pi_mdp.PiMDPWrapper` (one env, one context), the batched evaluator of the benchmarks
(one context per row) and the figures (a batch of states at one context) all run this code,
so that the policy a study evaluates is the policy the wrapper trains. The scale vectors are
computed once per context (the context is fixed within an episode); applying them is one
multiplication or division per entry, with the same floating-point operations as
:meth:`PiTransform.observation_to_pi` and :meth:`PiTransform.action_from_pi`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import DTypeLike

from pi_mdp.transform import ContextLike, PiTransform

__all__ = ["PiPolicyStep", "PolicyFn"]

#: A batched policy in Π units: ``actions_pi = policy(observations_pi)``, rows ``(..., d)``.
PolicyFn = Callable[[np.ndarray], Any]


def _check_last_dim(x: np.ndarray, scale: np.ndarray, what: str) -> None:
    # a (B,) action against a (B, 1) scale would broadcast to (B, B) without a word
    if x.shape[-1:] != scale.shape[-1:]:
        raise ValueError(
            f"{what} must have last dimension {scale.shape[-1]}, got shape {tuple(x.shape)}"
        )


class PiPolicyStep:
    """Φ_Π and Φ_Π⁻¹ at a fixed context (one context, or one per row of a batch).

    :param transform: the Π transform of the env's units.
    :param context: one context (a mapping of scalars) or a batch (a mapping of ``(B,)``
        arrays, or an array ``(B, k)``), as :class:`~pi_mdp.PiTransform` takes it.
    :param context_groups: append the context's own dimensionless groups to each Π
        observation (:class:`~pi_mdp.PiMDPWrapper`'s ``context_groups_in_observation``).
    :param action_low: lower natural actuator limits ``(d_act,)``, or None for no clip.
    :param action_high: upper natural actuator limits ``(d_act,)``, or None for no clip.
    """

    def __init__(
        self,
        transform: PiTransform,
        context: ContextLike,
        context_groups: bool = False,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
    ) -> None:
        if (action_low is None) != (action_high is None):
            raise ValueError(
                "give both action_low and action_high (the actuator box) or neither, got "
                f"action_low={action_low!r}, action_high={action_high!r}"
            )
        self.transform = transform
        #: ``k_obs(c)``: ``obs_pi = obs * k_obs``, shape ``(d_obs,)`` or ``(B, d_obs)``
        self.observation_scale = np.asarray(transform.observation_scale(context), dtype=np.float64)
        #: ``k_act(c)``: ``action = action_pi / k_act``, shape ``(d_act,)`` or ``(B, d_act)``
        self.action_scale = np.asarray(transform.action_scale(context), dtype=np.float64)
        #: the context's own groups, appended to observations when ``context_groups``
        self.groups = np.asarray(transform.context_groups(context), dtype=np.float64)
        self.context_groups = bool(context_groups)
        self.action_low = action_low
        self.action_high = action_high

    def observation_to_pi(self, obs: Any, dtype: DTypeLike | None = None) -> np.ndarray:
        """Φ_Π of natural observations ``(..., d_obs)`` (plus the context groups if asked).

        :param obs: natural observations.
        :param dtype: dtype of the result (default float64).
        """
        obs = np.asarray(obs, dtype=np.float64)
        _check_last_dim(obs, self.observation_scale, "observation")
        obs_pi = obs * self.observation_scale
        if self.context_groups:
            groups = np.broadcast_to(self.groups, (*obs_pi.shape[:-1], self.groups.shape[-1]))
            obs_pi = np.concatenate([obs_pi, groups], axis=-1)
        return obs_pi if dtype is None else obs_pi.astype(dtype)

    def action_from_pi(self, action_pi: Any, dtype: DTypeLike | None = None) -> np.ndarray:
        """Φ_Π⁻¹ of Π actions ``(..., d_act)``, clipped to the actuator box if one was given.

        :param action_pi: actions in Π units.
        :param dtype: dtype of the result (default float64).
        """
        action_pi = np.asarray(action_pi, dtype=np.float64)
        _check_last_dim(action_pi, self.action_scale, "action")
        natural = action_pi / self.action_scale
        if self.action_low is not None and self.action_high is not None:
            natural = np.minimum(np.maximum(natural, self.action_low), self.action_high)
        return natural if dtype is None else natural.astype(dtype)

    def __call__(self, policy: PolicyFn, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        """One Π-policy step on a batch: ``a = clip(Φ_Π⁻¹(π(Φ_Π(obs))))``.

        :param policy: the batched policy in Π units.
        :param obs: natural observations ``(..., d_obs)``.
        :return: the Π observations the policy saw and the natural actions (float64).
        """
        obs_pi = self.observation_to_pi(obs)
        return obs_pi, self.action_from_pi(policy(obs_pi))
