"""Shared machinery of the contextual envs: the context API and the saturating reward."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

__all__ = ["ContextualEnv", "saturating_reward"]


def saturating_reward(obs: np.ndarray, target: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Per-step reward ``exp(-(o - o*)^T W (o - o*) / 2)`` in [0, 1], batched over rows.

    PILCO's saturating cost is ``1 - reward``. The one definition of the reward: the envs'
    :meth:`ContextualEnv.reward_from_observation` and the batched simulators of the benchmarks
    (one ``W`` per row, for a row per context) both call it.

    :param obs: observations ``(..., d)``.
    :param target: the target observation ``o*`` ``(d,)``.
    :param weight: the positive semi-definite weight ``W``: ``(d, d)``, or one per row
        ``(..., d, d)`` matching the leading dimensions of ``obs``.
    """
    delta = np.asarray(obs, dtype=np.float64) - target
    weight = np.asarray(weight, dtype=np.float64)
    if weight.ndim == 2:
        quad = np.einsum("...i,ij,...j->...", delta, weight, delta)
    else:
        quad = np.einsum("...i,...ij,...j->...", delta, weight, delta)
    return np.exp(-0.5 * quad)


class ContextualEnv(gym.Env[np.ndarray, np.ndarray]):
    """A Gymnasium env whose physical context (masses, lengths, gravity) can be read and set.

    Subclasses declare ``metadata["units"]`` (plain data, see :class:`pi_mdp.UnitSpec`),
    :attr:`nominal_context` and :attr:`context_range`, and implement
    :meth:`_apply_context` to rebuild their physics.

    The context is set by the constructor's ``context``, by :meth:`set_context`, or by
    ``reset(options={"context": {...}})``; it stays fixed during an episode.
    """

    #: Default value of each context variable (natural units of ``metadata["units"]``).
    nominal_context: ClassVar[dict[str, float]] = {}
    #: Closed range of values each context variable may take.
    context_range: ClassVar[dict[str, tuple[float, float]]] = {}

    def __init__(self, context: Mapping[str, float] | None = None) -> None:
        self._context: dict[str, float] = dict(self.nominal_context)
        if context:
            self._context.update(self._checked(context))
        self._apply_context()

    # ------------------------------------------------------------------ context API

    def _checked(self, values: Mapping[str, Any]) -> dict[str, float]:
        if not isinstance(values, Mapping):
            raise TypeError(f"context must be a mapping name -> value, got {values!r}")
        unknown = sorted(set(values) - set(self.nominal_context))
        if unknown:
            raise ValueError(
                f"unknown context name(s) {unknown} for {type(self).__name__}; "
                f"valid names are {sorted(self.nominal_context)}"
            )
        out = {}
        for name, value in values.items():
            try:
                v = float(value)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"context value {name}={value!r} is not a number") from exc
            low, high = self.context_range[name]
            if not math.isfinite(v) or not low <= v <= high:
                raise ValueError(
                    f"context value {name}={value!r} is outside the valid range [{low}, {high}]"
                )
            out[name] = v
        return out

    def get_context(self) -> dict[str, float]:
        """The current context, name -> value in natural units."""
        return dict(self._context)

    def set_context(self, **values: float) -> None:
        """Change some context variables; the physics is rebuilt at once.

        :param values: new values by name (others keep theirs).
        :raises ValueError: for unknown names or values outside :attr:`context_range`.
        """
        self._context.update(self._checked(values))
        self._apply_context()

    def _apply_context(self) -> None:
        """Rebuild the physics for ``self._context``."""
        raise NotImplementedError

    def _reset_context(self, options: Mapping[str, Any] | None) -> None:
        if options and options.get("context") is not None:
            self.set_context(**options["context"])

    # ------------------------------------------------------------------ reward

    @property
    def reward_target(self) -> np.ndarray:
        """Target observation ``o*`` of the saturating reward."""
        raise NotImplementedError

    @property
    def reward_weight(self) -> np.ndarray:
        """Weight matrix ``W`` of the saturating reward at the current context."""
        raise NotImplementedError

    def reward_from_observation(self, obs: np.ndarray) -> np.ndarray:
        """The per-step reward in [0, 1] of (a batch of) natural observations."""
        return saturating_reward(obs, self.reward_target, self.reward_weight)
