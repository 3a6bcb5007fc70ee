"""Moments of sines of Gaussian variables: the sine-squashed action (pilcoV0.9's ``gSin.m``)
and the trigonometric augmentation of a state holding angles (``gTrig.m``).

:func:`sin_moment_match` is one autograd node with a hand-written backward (its ~20 small ops
cost more through autograd than the backward does).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch

from pi_pilco.moments.vjp import vjp_by_autograd

if TYPE_CHECKING:
    from pi_pilco.angles import AngleLayout

__all__ = ["observation_moments", "sin_moment_match", "trig_augment"]


def _sin_moments(u_max: torch.Tensor, m: torch.Tensor, S: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """:func:`sin_moment_match` and its intermediates: ``(M, V, C, h, ue, m_i - m_j, m_i + m_j,
    their cosines, E1, E2, P1, P2)`` with ``ue = u_max h``, ``O = ue_i ue_j / 2``, ``E1 = O
    expm1(S)``, ``E2 = O expm1(-S)``, ``P1 = O exp(S)``, ``P2 = O exp(-S)`` and ``V = E1 cos(m_i
    - m_j) - E2 cos(m_i + m_j)``."""
    d = torch.diagonal(S)
    h = torch.exp(-0.5 * d)
    ue = u_max * h
    M = ue * torch.sin(m)
    # E[sin a sin b] = (E cos(a - b) - E cos(a + b)) / 2, minus the product of the means;
    # symmetric S gives an exactly symmetric V (cos is even)
    dm, sm = m[:, None] - m[None, :], m[:, None] + m[None, :]
    cd, cs = torch.cos(dm), torch.cos(sm)
    # O exp(±S) = u_i u_j exp(-(S_ii + S_jj)/2 ± S_ij) / 2 <= u_i u_j / 2 (|S_ij| <= the mean of
    # the variances): one exponent, finite for any variance (gSin.m), where O (underflow) times
    # exp(S) (overflow) is 0·inf once a variance passes ~700, as an angle's does after a few
    # uncertain turns. expm1 keeps the small-variance moments exact; where the mean variance
    # exceeds 50, O <= e^-50 u_i u_j and the difference loses nothing that matters.
    uu = 0.5 * torch.outer(u_max, u_max)
    lq = -0.5 * (d[:, None] + d[None, :])
    P1, P2 = uu * torch.exp(lq + S), uu * torch.exp(lq - S)
    O = uu * torch.exp(lq)
    small = lq > -50.0
    Sc = S.clamp(-50.0, 50.0)  # the expm1 branch stays finite where it is not used
    E1 = torch.where(small, O * torch.expm1(Sc), P1 - O)
    E2 = torch.where(small, O * torch.expm1(-Sc), P2 - O)
    V = E1 * cd - E2 * cs
    # Stein's lemma: Cov[x, sin x_j] = S[:, j] E[cos x_j]
    C = torch.diag(ue * torch.cos(m))
    return M, V, C, h, ue, dm, sm, cd, cs, E1, E2, P1, P2


class _SinMomentMatch(torch.autograd.Function):
    """:func:`sin_moment_match` in one autograd node (its ~20 ops cost more through autograd
    than its hand-written backward does)."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        u_max: torch.Tensor,
        m: torch.Tensor,
        S: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        M, V, C, _h, *inter = _sin_moments(u_max, m, S)
        ctx.save_for_backward(u_max, m, S, *inter, V)
        return M, V, C

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx,
        gM: torch.Tensor,
        gV: torch.Tensor,
        gC: torch.Tensor,
    ) -> tuple[torch.Tensor | None, ...]:
        saved = ctx.saved_tensors  # type: ignore[attr-defined]
        u_max, m, S, ue, dm, sm, cd, cs, E1, E2, P1, P2, V = saved
        need = ctx.needs_input_grad  # type: ignore[attr-defined]
        if torch.is_grad_enabled():  # create_graph: differentiate the plain ops
            return vjp_by_autograd(_sin_plain, (u_max, m, S), (gM, gV, gC), need)
        gCd = torch.diagonal(gC)
        sin_m, cos_m = torch.sin(m), torch.cos(m)
        # ue_i dV_ij/due_i = V_ij (V is bilinear in ue): g_ue * ue without dividing by ue,
        # which underflows to 0 for a large variance
        g_ue_ue = ue * (gM * sin_m + gCd * cos_m) + ((gV + gV.T) * V).sum(1)
        gm = ue * (gM * cos_m - gCd * sin_m)
        g_sm = gV * E2 * torch.sin(sm)
        gm = gm + g_sm.sum(1) + g_sm.sum(0)
        if m.shape[0] > 1:  # sin(m_i - m_i) = 0
            g_dm = gV * E1 * torch.sin(dm)
            gm = gm - g_dm.sum(1) + g_dm.sum(0)
        gS = gV * (P1 * cd + P2 * cs)  # d/dS of O expm1(±S) = ±O exp(±S)
        gS = gS - torch.diag(0.5 * g_ue_ue)  # ue = u_max exp(-diag(S) / 2)
        # u_max is a positive amplitude (an action bound, or 1 for sines of angles)
        return g_ue_ue / u_max if need[0] else None, gm, gS


def _sin_plain(
    u_max: torch.Tensor, m: torch.Tensor, S: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    M, V, C = _sin_moments(u_max, m, S)[:3]
    return M, V, C


def sin_moment_match(
    u_max: torch.Tensor, m: torch.Tensor, S: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact moments of ``u = u_max * sin(x)`` for ``x ~ N(m, S)`` (``gSin.m``).

    :param u_max: amplitudes, shape ``(F,)``.
    :param m: input mean, shape ``(F,)``.
    :param S: input covariance (symmetric), shape ``(F, F)``.
    :return: ``(M, V, C)``: mean ``(F,)``, covariance ``(F, F)`` and ``S^{-1} Cov[x, u]``
        ``= diag(u_max exp(-S_ii/2) cos m_i)``, shape ``(F, F)``.
    """
    if torch.is_grad_enabled() and (u_max.requires_grad or m.requires_grad or S.requires_grad):
        M, V, C = _SinMomentMatch.apply(u_max, m, S)
        return M, V, C
    return _sin_plain(u_max, m, S)


def trig_augment(
    m: torch.Tensor, S: torch.Tensor, angle_idx: Sequence[int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Joint Gaussian of ``[z; sin θ; cos θ]`` for ``z ~ N(m, S)`` and ``θ = z[angle_idx]``.

    Means and covariances are exact (``gTrig.m``): ``E[sin θ] = e^{-σ²/2} sin μ``,
    ``Cov[z, sin θ] = Cov[z, θ] e^{-σ²/2} cos μ``, ``Cov[z, cos θ] = -Cov[z, θ] e^{-σ²/2}
    sin μ``, and the covariances among the sines and cosines by the product formulas
    (:func:`sin_moment_match` at ``(θ, θ + π/2)``, since
    ``cos θ = sin(θ + π/2)``).

    :param m: state mean ``(D,)``.
    :param S: state covariance (symmetric) ``(D, D)``.
    :param angle_idx: the ``k`` state indices holding angles.
    :return: ``(M, V, C)``: augmented mean ``(D + 2k,)``, covariance ``(D + 2k, D + 2k)`` and
        ``S⁻¹ Cov[z, x̃] = [I, E diag(c)]`` of shape ``(D, D + 2k)`` (exact; no inverse taken).
    """
    D = m.shape[0]
    idx = torch.as_tensor(list(angle_idx), dtype=torch.long, device=m.device)
    k = idx.numel()
    idx2 = torch.cat([idx, idx])
    shift = torch.cat([m.new_zeros(k), m.new_full((k,), 0.5 * math.pi)])
    m_in = m.index_select(0, idx2) + shift
    S_in = S.index_select(0, idx2).index_select(1, idx2)
    Mt, Vt, Ct = sin_moment_match(m.new_ones(2 * k), m_in, S_in)
    c = torch.diagonal(Ct)  # (2k,): e^{-σ²/2} cos μ for the sines, -e^{-σ²/2} sin μ for cosines
    cross = S.index_select(1, idx2) * c  # Cov[z, trig], (D, 2k)
    M = torch.cat([m, Mt])
    V = torch.cat([torch.cat([S, cross], 1), torch.cat([cross.T, Vt], 1)], 0)
    hot = torch.zeros(D, 2 * k, dtype=m.dtype, device=m.device)
    hot[idx2, torch.arange(2 * k, device=m.device)] = 1.0
    eye = torch.eye(D, dtype=m.dtype, device=m.device)
    C = torch.cat([eye, hot * c], 1)
    return M, V, C


def observation_moments(
    m: torch.Tensor, S: torch.Tensor, layout: AngleLayout
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gaussian of the observation ``o(z)`` for a state ``z ~ N(m, S)`` (via :func:`trig_augment`).

    :return: ``(M_o, V_o, C)`` with ``C = S⁻¹ Cov[z, o]`` of shape ``(D_z, D_o)``.
    """
    Ma, Va, Ca = trig_augment(m, S, layout.angle_state)
    sel = torch.as_tensor(layout.obs_from_aug, dtype=torch.long, device=m.device)
    return (
        Ma.index_select(0, sel),
        Va.index_select(0, sel).index_select(1, sel),
        Ca.index_select(1, sel),
    )
