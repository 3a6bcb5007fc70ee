"""One moment-matched closed-loop step of PILCO (pilcoV0.9's ``propagate.m``) and the rollout
over a horizon, for a state that is the observation or one that holds angles (``gTrig.m``,
see :mod:`pi_pilco.angles`).

Moment matchers map an input ``x ~ N(m, S)`` to ``(M, V, C)``: the output mean, the output
covariance and ``C = S^{-1} Cov[x, y]``, the form in which PILCO chains input-output covariances.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

from pi_pilco.moments.sines import observation_moments, trig_augment

if TYPE_CHECKING:
    from pi_pilco.angles import AngleLayout

__all__ = ["CostFn", "MomentFn", "propagate_step", "rollout"]

#: ``(m, S) -> (M, V, C)`` with ``C = S^{-1} Cov[x, y]``.
MomentFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
#: ``(m, S) -> E[cost]`` (a scalar tensor).
CostFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def propagate_step(
    m: torch.Tensor,
    S: torch.Tensor,
    policy: MomentFn,
    dynamics: MomentFn,
    layout: AngleLayout | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One moment-matched closed-loop step ``z' = z + Δ(o(z), π(o(z)))`` (``propagate.m``).

    Without ``layout`` the state ``z`` is the observation ``o``. With it, ``z`` holds each angle
    θ in place of its ``(cos θ, sin θ)`` pair; the state is augmented with the sines and cosines
    of its angles (:func:`~pi_pilco.moments.sines.trig_augment`) and the policy acts on the
    observation-shaped part. The GP sees ``[o; u]`` and predicts ``Δz``. Cross-covariances are
    chained as in ``conCat.m``: ``Cov[x̃, u] = Cov[x̃, o] C_ou`` and ``Cov[z, Δ] = Cov[z, [o; u]]
    C_Δ``.

    :param m: state mean, shape ``(D,)``.
    :param S: state covariance (symmetric), shape ``(D, D)``.
    :param policy: ``(m_o, S_o) -> (M_u, S_u, S_o^{-1} Cov[o, u])``, the last of shape
        ``(D_o, F)``.
    :param dynamics: moment matcher on the joint ``[o; u]`` that predicts ``Δz`` (``D``
        outputs): ``(m, S) -> (M_Δ, S_Δ, C_Δ)`` with ``C_Δ`` of shape ``(D_o + F, D)``.
    :param layout: where the angles are in the observation, or None (the state is the
        observation).
    :return: next-state mean ``(D,)`` and covariance ``(D, D)``.
    """
    D = m.shape[0]
    sel: torch.Tensor | None = None
    if layout is None:
        m_o, S_o, V_ao = m, S, S
    else:
        Ma, Va, _ = trig_augment(m, S, layout.angle_state)
        sel = torch.as_tensor(layout.obs_from_aug, dtype=torch.long, device=m.device)
        V_ao = Va.index_select(1, sel)  # Cov[x̃, o], (D_a, D_o)
        m_o = Ma.index_select(0, sel)
        S_o = V_ao.index_select(0, sel)
    M_u, S_u, C_ou = policy(m_o, S_o)
    V_au = V_ao @ C_ou  # Cov[x̃, u] (Cov[z, u] without angles)
    S_ou = V_au if sel is None else V_au.index_select(0, sel)
    m_j = torch.cat([m_o, M_u])
    S_j = torch.cat([torch.cat([S_o, S_ou], 1), torch.cat([S_ou.T, S_u], 1)], 0)
    M_d, S_d, C_d = dynamics(m_j, S_j)
    # Cov[z, [o; u]]: without angles the first rows of S_j (one node, so that the gradients
    # add up in the same order as ever)
    cov_zj = S_j[:D, :] if sel is None else torch.cat([V_ao[:D], V_au[:D]], 1)
    cov_z_delta = cov_zj @ C_d  # Cov[z, Δ] = Cov[z, x~] S~^{-1} Cov[x~, Δ]
    # grouped so that the sum of symmetric terms is exactly symmetric
    S_next = (S + S_d) + (cov_z_delta + cov_z_delta.T)
    return m + M_d, S_next


def rollout(
    m0: torch.Tensor,
    S0: torch.Tensor,
    policy: MomentFn,
    dynamics: MomentFn,
    horizon: int,
    cost: CostFn | None = None,
    checkpoint: bool = False,
    layout: AngleLayout | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Moment-matched rollout over ``horizon`` steps, optionally with expected costs.

    :param m0: initial state mean, shape ``(D,)``.
    :param S0: initial state covariance, shape ``(D, D)``.
    :param policy: policy moment matcher, see :func:`propagate_step`.
    :param dynamics: dynamics moment matcher, see :func:`propagate_step`.
    :param horizon: number of steps ``H``.
    :param cost: ``(m_o, S_o) -> E[c]`` on the observation Gaussian after each step (with
        ``layout``: the exact moments of ``o(z)``, as MATLAB's loss functions augment with
        ``gTrig``).
    :param checkpoint: recompute each step in the backward pass (``torch.utils.checkpoint``), so
        that autograd keeps one step rather than the whole horizon (ignored when grad mode is
        off). Rarely worth it with :func:`~pi_pilco.moments.gp0.gp_moment_match`, whose
        backward keeps only ``O(n (D^2 + D E^2))`` per step (never an ``(n, n)`` block); it
        costs ~2.2x the time.
    :param layout: where the angles are, see :func:`propagate_step`.
    :return: ``(means (H+1, D), covs (H+1, D, D), costs (H,) or None)``.
    """

    def step(m: torch.Tensor, S: torch.Tensor) -> tuple[torch.Tensor, ...]:
        m1, S1 = propagate_step(m, S, policy, dynamics, layout)
        if cost is None:
            return m1, S1
        if layout is None:
            return m1, S1, cost(m1, S1)
        m_o, S_o, _ = observation_moments(m1, S1, layout)
        return m1, S1, cost(m_o, S_o)

    use_ckpt = checkpoint and torch.is_grad_enabled()
    means, covs, costs = [m0], [S0], []
    m, S = m0, S0
    for _ in range(horizon):
        if use_ckpt:
            out = _checkpoint(step, m, S, use_reentrant=False, preserve_rng_state=False)
        else:
            out = step(m, S)
        m, S = out[0], out[1]
        means.append(m)
        covs.append(S)
        if cost is not None:
            costs.append(out[2])
    c = torch.stack(costs) if cost is not None else None
    return torch.stack(means), torch.stack(covs), c
