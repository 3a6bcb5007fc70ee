"""Context estimators: Π-policies on systems whose context nobody measured.

A :class:`~pi_mdp.PiMDPWrapper` needs the context (masses, lengths, gravity) to apply Φ_Π.
Where it is not measured, an estimator infers it online from the natural-unit transitions the
wrapper sees. This module holds only the protocol, so that any estimator (the Π-GP estimator
of :mod:`pi_pilco.context_estimation`, a Kalman filter, a lookup table) plugs into the wrapper
without pi_mdp knowing it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["ContextEstimator"]


@runtime_checkable
class ContextEstimator(Protocol):
    """Online estimate of an env's context from its transitions, in natural units.

    The wrapper calls :meth:`reset` at every env reset with the prior (the nominal context
    unless the user gave another), then :meth:`update` after every step with the natural
    observation before the step, the natural action applied and the natural observation
    after it, and uses the returned context for Φ_Π of the next observation and Φ_Π⁻¹ of the
    next action.

    An estimator may expose ``diagnostics`` (a mapping, e.g. counts of skipped non-finite
    transitions or a flag for a clipped estimate); the wrapper copies it into ``info``.
    """

    def reset(self, prior: Mapping[str, float]) -> None:
        """Start a new episode from ``prior`` (every context name of the units, natural units).

        :param prior: the context assumed before any transition is seen.
        """
        ...

    def update(
        self, observation: np.ndarray, action: np.ndarray, next_observation: np.ndarray
    ) -> dict[str, float]:
        """Take one natural-unit transition into account and return the current estimate.

        :param observation: natural observation before the step.
        :param action: natural action applied (after clipping to the actuator box).
        :param next_observation: natural observation after the step.
        :return: the estimate of every context name, natural units.
        """
        ...

    @property
    def context(self) -> dict[str, float]:
        """The current estimate (every context name, natural units)."""
        ...


def estimator_diagnostics(estimator: Any) -> dict[str, Any]:
    """The estimator's ``diagnostics`` mapping as a plain dict (empty when it has none)."""
    diagnostics = getattr(estimator, "diagnostics", None)
    return dict(diagnostics) if isinstance(diagnostics, Mapping) else {}
