"""Analytic moment matching for PILCO (Deisenroth & Rasmussen, 2011).

Pure-torch, differentiable ports of pilcoV0.9's ``gp0.m`` (GP at a Gaussian input), ``gSin.m``
(sine squashing), ``lossSat.m`` (saturating cost) and ``propagate.m`` (one closed-loop step).
The GP moment matcher, the sine and the cost have hand-written backward passes (one autograd
node each): with autograd through their many small operations, the per-op overhead dominated
the cost of a rollout's gradient. The GP's forward also forms the products of its ``(n, n)``
pair matrices that its backward needs, block by block while each block is in cache, so that
the backward does no ``O(n^2)`` work and nothing of size ``P n^2`` is ever stored.

Every moment matcher maps an input ``x ~ N(m, S)`` to ``(M, V, C)``: the output mean, the output
covariance and ``C = S^{-1} Cov[x, y]``, the form in which PILCO chains input-output covariances.
All functions work on unbatched tensors and are meant to be used in ``float64``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Literal, overload

import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

from pi_pilco._gp_kernels import (
    GPMomentParams,
    _gp_forward_autograd,
    _gp_moments,
    _GPMomentMatch,
    _sym,
)

__all__ = [
    "CostFn",
    "GPMomentParams",
    "MomentFn",
    "gp_moment_match",
    "propagate_step",
    "rollout",
    "saturating_cost",
    "sin_moment_match",
    "squashed_policy_moments",
]

#: ``(m, S) -> (M, V, C)`` with ``C = S^{-1} Cov[x, y]``.
MomentFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
#: ``(m, S) -> E[cost]`` (a scalar tensor).
CostFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def gp_moment_match(
    params: GPMomentParams, m: torch.Tensor, S: torch.Tensor, analytic_grad: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact predictive moments of SE-kernel GPs at a Gaussian input (``gp0.m``; ``gp2.m`` if
    ``params.iK is None``).

    The output covariance is built from the ``E(E+1)/2`` pairs ``a <= b`` only, each ``Q_ab``
    from matrix products, in blocks of rows; no ``(n, n, D)`` tensor is formed.

    :param params: GP (or RBF network) parameters; gradients flow to every tensor in it.
    :param m: input mean, shape ``(D,)``.
    :param S: input covariance, shape ``(D, D)``.
    :param analytic_grad: use the hand-written backward (fast, first derivatives only);
        ``False`` differentiates the forward with autograd (slower, supports double backward).
    :return: ``(M, V, C)``: mean ``(E,)``, covariance ``(E, E)`` and ``S^{-1} Cov[x, f]``
        of shape ``(D, E)``.
    """
    p = params
    args = (m, S, p.X, p.beta, p.lengthscales, p.signal_variance, p.iK)
    if not analytic_grad:
        return _gp_forward_autograd(m, _sym(S), *args[2:])
    B = p._diag_weights()
    if torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in args):
        M, V, C = _GPMomentMatch.apply(*args, B)
        return M, V, C
    return _gp_moments(m, _sym(S), *args[2:], B, need=None)[0]


def _vjp_by_autograd(
    fn: Callable[..., tuple[torch.Tensor, ...]],
    inputs: tuple[torch.Tensor, ...],
    grads: tuple[torch.Tensor, ...],
    need: tuple[bool, ...],
) -> tuple[torch.Tensor | None, ...]:
    """Vector-Jacobian product of ``fn`` at ``inputs`` by autograd, differentiable again: the
    backward of the functions below when a graph of the backward is asked for."""
    wrt = [x for x, nd in zip(inputs, need, strict=False) if nd]
    with torch.enable_grad():
        outs = fn(*inputs)
    got = iter(torch.autograd.grad(outs, wrt, grads, create_graph=True, allow_unused=True))
    return tuple(next(got) if nd else None for nd in need[: len(inputs)])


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
            return _vjp_by_autograd(_sin_plain, (u_max, m, S), (gM, gV, gC), need)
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


def squashed_policy_moments(
    rbf_params: GPMomentParams, u_max: torch.Tensor, m: torch.Tensor, S: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Moments of the PILCO policy ``u = u_max sin(pi(x))`` with an RBF network ``pi``.

    The cross term is chained as in ``conCat.m``: ``Cov[x, u] ~ Cov[x, u~] S_u~^{-1} Cov[u~, u]``,
    i.e. ``S_x^{-1} Cov[x, u] = C_rbf @ C_sin``.

    :param rbf_params: RBF network parameters (``iK`` is ignored: the network is deterministic).
    :param u_max: action amplitudes, shape ``(F,)``.
    :param m: state mean, shape ``(D,)``.
    :param S: state covariance, shape ``(D, D)``.
    :return: ``(M_u, S_u, C_xu)`` with shapes ``(F,)``, ``(F, F)``, ``(D, F)``.
    """
    if rbf_params.iK is not None:
        rbf_params = replace(rbf_params, iK=None)
    Mt, St, Ct = gp_moment_match(rbf_params, m, S)
    Mu, Su, Cs = sin_moment_match(u_max, Mt, St)
    return Mu, Su, Ct @ Cs


@overload
def saturating_cost(
    m: torch.Tensor,
    S: torch.Tensor,
    target: torch.Tensor,
    W: torch.Tensor,
    return_variance: Literal[False] = ...,
) -> torch.Tensor: ...


@overload
def saturating_cost(
    m: torch.Tensor,
    S: torch.Tensor,
    target: torch.Tensor,
    W: torch.Tensor,
    return_variance: Literal[True],
) -> tuple[torch.Tensor, torch.Tensor]: ...


def saturating_cost(
    m: torch.Tensor,
    S: torch.Tensor,
    target: torch.Tensor,
    W: torch.Tensor,
    return_variance: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Expected saturating cost ``c(x) = 1 - exp(-(x - z)^T W (x - z) / 2)``, ``x ~ N(m, S)``
    (``lossSat.m``).

    :param m: state mean, shape ``(D,)``.
    :param S: state covariance (symmetric), shape ``(D, D)``.
    :param target: target state ``z``, shape ``(D,)``.
    :param W: symmetric PSD weight matrix (may be singular), shape ``(D, D)``.
    :param return_variance: also return ``Var[c]``.
    :return: ``E[c]`` (scalar), or ``(E[c], Var[c])``.
    """
    args = (m, S, target, W)
    if torch.is_grad_enabled() and any(t.requires_grad for t in args):
        out = _SaturatingCost.apply(*args, return_variance)
    else:
        out = _saturating_cost(*args, return_variance)[0]
    return (out[0], out[1]) if return_variance else out[0]


def _saturating_cost(
    m: torch.Tensor, S: torch.Tensor, target: torch.Tensor, W: torch.Tensor, with_var: bool
) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]:
    """``(E[c],)`` or ``(E[c], Var[c])``, and per scale ``s`` (1, and 2 for the variance) the
    ``(r, A^-1 delta, LU, pivots)`` of ``r = E[exp(-s/2 d^T W d)] = |A|^{-1/2} exp(-s/2 delta^T
    W A^-1 delta)`` with ``A = I + s S W`` (not symmetric, but det(A) > 0 for PSD S, W)."""
    D = m.shape[-1]
    eye = torch.eye(D, dtype=S.dtype, device=S.device)
    delta = m - target
    SW = S @ W
    parts: list[torch.Tensor] = []
    for scale in (1.0, 2.0) if with_var else (1.0,):
        LU, piv = torch.linalg.lu_factor(torch.add(eye, SW, alpha=scale))
        a = torch.linalg.lu_solve(LU, piv, delta[:, None])[:, 0]
        logdet = LU.diagonal().abs().log().sum()  # |A| > 0
        parts += [torch.exp(-0.5 * scale * (delta @ (W @ a)) - 0.5 * logdet), a, LU, piv]
    r1 = parts[0]
    if not with_var:
        return (1.0 - r1,), tuple(parts)
    # Var[c] = Var[r] = E[r^2] - E[r]^2 and r^2 is the same form with W -> 2W
    return (1.0 - r1, parts[4] - r1 * r1), tuple(parts)


def _saturating_cost_plain(
    m: torch.Tensor, S: torch.Tensor, target: torch.Tensor, W: torch.Tensor, with_var: bool
) -> tuple[torch.Tensor, ...]:
    """:func:`saturating_cost` in ops autograd can differentiate (twice)."""
    D = m.shape[-1]
    eye = torch.eye(D, dtype=S.dtype, device=S.device)
    delta = m - target
    SW = S @ W

    def _expected_r(scale: float) -> torch.Tensor:
        A = eye + scale * SW
        y = torch.linalg.solve(A, delta)
        return torch.exp(-0.5 * scale * (delta @ (W @ y)) - 0.5 * torch.linalg.slogdet(A)[1])

    r1 = _expected_r(1.0)
    return (1.0 - r1, _expected_r(2.0) - r1 * r1) if with_var else (1.0 - r1,)


class _SaturatingCost(torch.autograd.Function):
    """:func:`saturating_cost` in one autograd node, with a hand-written first derivative."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        m: torch.Tensor,
        S: torch.Tensor,
        target: torch.Tensor,
        W: torch.Tensor,
        with_var: bool,
    ) -> tuple[torch.Tensor, ...]:
        out, parts = _saturating_cost(m, S, target, W, with_var)
        ctx.save_for_backward(m, S, target, W, *parts)
        ctx.with_var = with_var  # type: ignore[attr-defined]
        return out

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, *grads: torch.Tensor
    ) -> tuple[torch.Tensor | None, ...]:
        m, S, target, W, *parts = ctx.saved_tensors  # type: ignore[attr-defined]
        need = ctx.needs_input_grad  # type: ignore[attr-defined]
        with_var = ctx.with_var  # type: ignore[attr-defined]
        if torch.is_grad_enabled():  # create_graph: differentiate the plain ops
            fn = lambda m, S, z, W: _saturating_cost_plain(m, S, z, W, with_var)  # noqa: E731
            return (*_vjp_by_autograd(fn, (m, S, target, W), grads, need), None)
        # c = 1 - r1, v = r2 - r1^2
        r1 = parts[0]
        g_r = [-grads[0] - 2.0 * r1 * grads[1], grads[1]] if with_var else [-grads[0]]
        gdelta = gS = gW = None
        for i, g in enumerate(g_r):
            scale = float(i + 1)
            r, a, LU, piv = parts[4 * i : 4 * i + 4]
            gr = g * r
            # log r = -s/2 delta^T W A^-1 delta - log|A| / 2, A = I + s S W: with B = s W A^-1
            # (symmetric) and b = B delta, d/d delta = -b, d/dS = (b b^T - B) / 2 and
            # d/dW = -s (a a^T + S A^-T) / 2, a = A^-1 delta
            b = scale * (W @ a)
            gd = -gr * b
            gdelta = gd if gdelta is None else gdelta + gd
            if need[1] or need[3]:
                Ainv = torch.linalg.lu_solve(
                    LU, piv, torch.eye(a.shape[0], dtype=a.dtype, device=a.device)
                )
                if need[1]:
                    gs = (0.5 * gr) * (torch.outer(b, b) - scale * (W @ Ainv))
                    gS = gs if gS is None else gS + gs
                if need[3]:
                    gw = (-0.5 * scale * gr) * (torch.outer(a, a) + S @ Ainv.T)
                    gW = gw if gW is None else gW + gw
        assert gdelta is not None
        gz = -gdelta if need[2] else None
        return gdelta if need[0] else None, gS, gz, gW, None


def propagate_step(
    m_x: torch.Tensor, S_x: torch.Tensor, policy: MomentFn, dynamics: MomentFn
) -> tuple[torch.Tensor, torch.Tensor]:
    """One moment-matched closed-loop step ``x' = x + Delta(x, pi(x))`` (``propagate.m``).

    :param m_x: state mean, shape ``(D,)``.
    :param S_x: state covariance (symmetric), shape ``(D, D)``.
    :param policy: ``(m, S) -> (M_u, S_u, C_xu)`` with ``C_xu = S_x^{-1} Cov[x, u]``, ``(D, F)``.
    :param dynamics: moment matcher on the joint ``[x; u]`` that predicts ``Delta`` (``D``
        outputs): ``(m, S) -> (M_d, S_d, C_d)`` with ``C_d`` of shape ``(D + F, D)``.
    :return: next-state mean ``(D,)`` and covariance ``(D, D)``.
    """
    D = m_x.shape[0]
    M_u, S_u, C_xu = policy(m_x, S_x)
    S_xu = S_x @ C_xu  # Cov[x, u], (D, F)
    m_j = torch.cat([m_x, M_u])
    S_j = torch.cat([torch.cat([S_x, S_xu], 1), torch.cat([S_xu.T, S_u], 1)], 0)
    M_d, S_d, C_d = dynamics(m_j, S_j)
    cov_x_delta = S_j[:D, :] @ C_d  # Cov[x, Delta] = Cov[x, x~] S~^{-1} Cov[x~, Delta]
    # grouped so that the sum of symmetric terms is exactly symmetric
    S_next = (S_x + S_d) + (cov_x_delta + cov_x_delta.T)
    return m_x + M_d, S_next


def rollout(
    m0: torch.Tensor,
    S0: torch.Tensor,
    policy: MomentFn,
    dynamics: MomentFn,
    horizon: int,
    cost: CostFn | None = None,
    checkpoint: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Moment-matched rollout over ``horizon`` steps, optionally with expected costs.

    :param m0: initial state mean, shape ``(D,)``.
    :param S0: initial state covariance, shape ``(D, D)``.
    :param policy: policy moment matcher, see :func:`propagate_step`.
    :param dynamics: dynamics moment matcher, see :func:`propagate_step`.
    :param horizon: number of steps ``H``.
    :param cost: ``(m, S) -> E[c]``, evaluated at the states after each step.
    :param checkpoint: recompute each step in the backward pass (``torch.utils.checkpoint``), so
        that autograd keeps one step rather than the whole horizon (ignored when grad mode is
        off). Rarely worth it with :func:`gp_moment_match`, whose backward keeps only
        ``O(n (D^2 + D E^2))`` per step (never an ``(n, n)`` block); it costs ~2.2x the time.
    :return: ``(means (H+1, D), covs (H+1, D, D), costs (H,) or None)``.
    """

    def step(m: torch.Tensor, S: torch.Tensor) -> tuple[torch.Tensor, ...]:
        m1, S1 = propagate_step(m, S, policy, dynamics)
        return (m1, S1) if cost is None else (m1, S1, cost(m1, S1))

    return _unroll(step, m0, S0, horizon, cost is not None, checkpoint)


def _unroll(
    step: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, ...]],
    m0: torch.Tensor,
    S0: torch.Tensor,
    horizon: int,
    with_cost: bool,
    checkpoint: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Apply ``step: (m, S) -> (m', S'[, cost])`` ``horizon`` times and stack the results;
    shared by :func:`rollout` and :func:`pi_pilco.angles.angle_rollout`."""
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
        if with_cost:
            costs.append(out[2])
    c = torch.stack(costs) if with_cost else None
    return torch.stack(means), torch.stack(covs), c
