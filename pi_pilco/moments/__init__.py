"""Analytic moment matching for PILCO (Deisenroth & Rasmussen, 2011): differentiable ports of
pilcoV0.9's ``gp0.m`` (:mod:`~pi_pilco.moments.gp0`), ``gSin.m`` and ``gTrig.m``
(:mod:`~pi_pilco.moments.sines`), ``lossSat.m`` (:mod:`~pi_pilco.moments.cost`), the squashed
policy (:mod:`~pi_pilco.moments.policy`) and ``propagate.m``
(:mod:`~pi_pilco.moments.propagation`).

The GP moment matcher, the sine and the cost have hand-written backward passes (one autograd
node each): with autograd through their many small operations, the per-op overhead dominated
the cost of a rollout's gradient. Every moment matcher maps an input ``x ~ N(m, S)`` to
``(M, V, C)``: the output mean, the output covariance and ``C = S^{-1} Cov[x, y]``. All
functions work on unbatched tensors and are meant to be used in ``float64``.
"""

from pi_pilco.moments.cost import saturating_cost
from pi_pilco.moments.gp0 import GPMomentParams, gp_moment_match
from pi_pilco.moments.policy import squashed_moments
from pi_pilco.moments.propagation import CostFn, MomentFn, propagate_step, rollout
from pi_pilco.moments.sines import observation_moments, sin_moment_match, trig_augment

__all__ = [
    "CostFn",
    "GPMomentParams",
    "MomentFn",
    "gp_moment_match",
    "observation_moments",
    "propagate_step",
    "rollout",
    "saturating_cost",
    "sin_moment_match",
    "squashed_moments",
    "trig_augment",
]
