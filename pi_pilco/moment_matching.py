"""Analytic moment matching for PILCO (Deisenroth & Rasmussen, 2011).

Pure-torch, differentiable ports of pilcoV0.9's ``gp0.m`` (GP at a Gaussian input), ``gSin.m``
(sine squashing), ``lossSat.m`` (saturating cost) and ``propagate.m`` (one closed-loop step).
The GP moment matcher has a hand-written backward pass: with autograd through its ~100 small
operations, their per-op overhead dominated the cost of a rollout's gradient.

Every moment matcher maps an input ``x ~ N(m, S)`` to ``(M, V, C)``: the output mean, the output
covariance and ``C = S^{-1} Cov[x, y]``, the form in which PILCO chains input-output covariances.
All functions work on unbatched tensors and are meant to be used in ``float64``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Literal, overload

import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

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


@dataclass(frozen=True)
class GPMomentParams:
    """Quantities of ``E`` independent SE-kernel GPs (or an RBF network) needed for moment matching.

    :param X: training inputs (or RBF centres), shape ``(n, D)``.
    :param beta: weights ``iK y`` per output, shape ``(E, n)``.
    :param iK: inverse Gram matrices ``(K + sigma^2 I)^{-1}``, shape ``(E, n, n)``; ``None`` for a
        deterministic model (RBF policy), whose predictive variance term is dropped.
    :param lengthscales: ARD lengthscales ``ell`` (not squared), shape ``(E, D)``.
    :param signal_variance: signal variances ``alpha^2``, shape ``(E,)``.
    """

    X: torch.Tensor
    beta: torch.Tensor
    iK: torch.Tensor | None  # noqa: N815 (the name used by PILCO)
    lengthscales: torch.Tensor
    signal_variance: torch.Tensor


def _sym(A: torch.Tensor) -> torch.Tensor:
    """Symmetric part of a (batch of) square matrices."""
    return 0.5 * (A + A.transpose(-1, -2))


@lru_cache(maxsize=32)
def _pair_index(E: int, device: torch.device) -> tuple[torch.Tensor, ...]:
    """Index tensors for the ``P = E(E+1)/2`` pairs ``a <= b``, diagonal pairs first.

    :param E: number of outputs.
    :param device: device of the index tensors.
    :return: ``(ia, ib, pair_of, a_of, t_of)``: the pairs (pair ``p < E`` is ``(p, p)``), the
        ``(E, E)`` map from ``(a, b)`` to its pair, and for the ``E + 2P`` quadratic forms
        ``A_a T_k A_a^T`` of :func:`gp_moment_match` which ``A`` and which ``T`` they use.
    """
    diag = torch.arange(E, device=device)
    off = torch.triu_indices(E, E, offset=1, device=device)
    ia, ib = torch.cat([diag, off[0]]), torch.cat([diag, off[1]])
    P = ia.numel()
    pair_of = torch.empty(E, E, dtype=torch.long, device=device)
    idx = torch.arange(P, device=device)
    pair_of[ia, ib] = idx
    pair_of[ib, ia] = idx
    a_of = torch.cat([diag, ia, ib])
    t_of = torch.cat([diag, E + idx, E + idx])
    return ia, ib, pair_of, a_of, t_of


#: exp() is 30-100x slower for arguments below about -708 (subnormal or zero results) and such
#: terms are negligible next to any others, so exponents are floored here.
_LOG_TINY = -700.0


def _pair_factors(
    AaT: torch.Tensor, Ab: torch.Tensor, ea: torch.Tensor, eb: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``lhs = [Aa T, ea, 1]`` and ``rhs = [Ab, 1, eb]`` so that ``lhs rhs^T = Aa T Ab^T + ea 1^T
    + 1 eb^T``: the row and column terms ride along in one matrix product.

    :return: two ``(P, n, D + 2)`` tensors.
    """
    one = torch.ones_like(ea)[:, :, None]
    return torch.cat([AaT, ea[:, :, None], one], -1), torch.cat([Ab, one, eb[:, :, None]], -1)


def _exp_pairs(lhs: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``Q = exp(max(lhs rhs^T, _LOG_TINY))`` in place of the product.

    :param lhs: ``(P, n, k)``.
    :param rhs: ``(P, n, k)``.
    :return: ``(P, n, n)``.
    """
    # in place: neither bmm nor clamp saves the tensor that the next op overwrites
    return torch.bmm(lhs, rhs.transpose(-1, -2)).clamp_min_(_LOG_TINY).exp_()


def _gp_forward(
    m: torch.Tensor,
    S: torch.Tensor,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    iK: torch.Tensor | None,
) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, ...]]:
    """Moments of :func:`gp_moment_match` (differentiable by autograd) and the intermediates that
    the analytic backward needs.

    :return: ``((M, V, C), intermediates)``.
    """
    E, D = ell.shape
    ia, ib, pair_of, a_of, t_of = _pair_index(E, S.device)
    P = ia.numel()
    nu = X - m  # (n, D)
    iLam = ell**-2  # (E, D) = diag(Lambda^{-1})
    A = nu * iLam[:, None, :]  # (E, n, D) = Lambda^{-1} nu
    logk = torch.log(sf2)[:, None] - 0.5 * (A * nu).sum(-1)  # (E, n) = log k_a(x_i, m)

    # Every determinant and inverse needed is of the form s S s + I with a diagonal scale s:
    # s^2 = Lambda_a^-1 for the mean (B_a) and s^2 = Lambda_a^-1 + Lambda_b^-1 for the pairs
    # (R_ab is similar to s S s + I). One batched Cholesky serves all E + P of them, and
    # T = (S^-1 + s^2)^-1 = S - S s (s S s + I)^-1 s S (Woodbury) is symmetric by construction
    # and fine for singular S. For the mean (S + Lambda_a)^-1 = Lambda_a^-1 - Lambda_a^-1 T_a
    # Lambda_a^-1; for the pairs T = R^-1 S.
    s2 = torch.cat([iLam, iLam[ia] + iLam[ib]])  # (E + P, D)
    sc = s2.sqrt()
    sS = sc[:, :, None] * S
    eye = torch.eye(D, dtype=S.dtype, device=S.device)
    L = torch.linalg.cholesky_ex(sS * sc[:, None, :] + eye)[0]  # I + PSD: always PD
    half_logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (E + P,)
    Wt = torch.linalg.solve_triangular(L, sS, upper=False)
    T = S - Wt.transpose(-1, -2) @ Wt  # (E + P, D, D)
    # the E + 2P quadratic forms A_i T A_i^T: (a, T_a) for the mean, (a, T_ab), (b, T_ab)
    Ag = A[a_of]
    AT = Ag @ T[t_of]  # (E + 2P, n, D)
    half_quad = 0.5 * (AT * Ag).sum(-1)  # (E + 2P, n)

    # mean and S^-1 Cov[x, f]: log q_ai = log k_a(x_i) - log|B_a| / 2 + A_ai^T T_a A_ai / 2
    q = torch.exp((logk + half_quad[:E] - half_logdet[:E, None]).clamp_min(_LOG_TINY))  # (E, n)
    bq = beta * q
    M = bq.sum(-1)
    u = bq @ nu  # (E, D)
    r = iLam * u
    Tr = (T[:E] @ r[:, :, None]).squeeze(-1)
    C = (r - iLam * Tr).T  # (S + Lambda_a)^-1 sum_i bq_ai nu_i

    # output covariance: z^T T z = Aa T Aa^T + Ab T Ab^T + 2 Aa T Ab^T. All log-terms go into one
    # exp, the row/column terms riding along in the matrix product as two extra columns, so Q
    # is the only (P, n, n) tensor made (the large temporaries dominate the cost).
    ea = logk[ia] + half_quad[E : E + P] - half_logdet[E:, None]  # (P, n)
    eb = logk[ib] + half_quad[E + P :]
    lhs, rhs = _pair_factors(AT[E : E + P], A[ib], ea, eb)
    Q = _exp_pairs(lhs, rhs)
    # E[f_a f_b] = beta_a^T Q_ab beta_b (+ alpha_a^2 - <iK_a, Q_aa> if a == b): matrix-vector
    # products and dot products only read Q, unlike forming beta_a beta_b^T - iK_a
    Eff = (beta[ia] * (Q @ beta[ib][:, :, None]).squeeze(-1)).sum(-1)  # (P,)
    if iK is not None:
        tr = torch.stack([torch.dot(iK[a].reshape(-1), Q[a].reshape(-1)) for a in range(E)])
        Eff = torch.cat([Eff[:E] + sf2 - tr, Eff[E:]])  # diagonal pairs come first
    # Eff[pair_of] and the outer product are both exactly symmetric
    V = Eff[pair_of] - torch.outer(M, M)
    # the backward recomputes the (E + 2P, n, D) tensors from these O(E n D) ones
    saved = (nu, iLam, A, s2, T, q, bq, u, r, Tr, ea, eb, M)
    return (M, V, C), saved


class _GPMomentMatch(torch.autograd.Function):
    """:func:`_gp_forward` with a hand-written backward. It keeps ``O(n (D E + E^2))`` memory and
    recomputes the ``(P, n, n)`` blocks, so a long rollout needs no checkpointing."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        m: torch.Tensor,
        S: torch.Tensor,
        X: torch.Tensor,
        beta: torch.Tensor,
        ell: torch.Tensor,
        sf2: torch.Tensor,
        iK: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out, saved = _gp_forward(m, 0.5 * (S + S.T), X, beta, ell, sf2, iK)
        # save_for_backward, not ctx attributes: checkpointing hooks only see the former, and an
        # output stored on ctx is a reference cycle that keeps the graph alive until gc runs
        ctx.save_for_backward(*saved, beta, ell, sf2, iK)  # type: ignore[arg-type]
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(
        ctx: torch.autograd.function.FunctionCtx,
        gM: torch.Tensor,
        gV: torch.Tensor,
        gC: torch.Tensor,
    ) -> tuple[torch.Tensor | None, ...]:
        saved = ctx.saved_tensors  # type: ignore[attr-defined]
        nu, iLam, A, s2, T, q, bq, u, r, Tr, ea, eb, M, beta, ell, sf2, iK = saved
        need = ctx.needs_input_grad  # type: ignore[attr-defined]
        E, D = ell.shape
        ia, ib, pair_of, a_of, t_of = _pair_index(E, nu.device)
        P = ia.numel()
        k = D + 2

        # V = Eff[pair_of] - M M^T
        gEff = gV.new_zeros(P).index_add_(0, pair_of.reshape(-1), gV.reshape(-1))
        gM = gM - (gV + gV.T) @ M
        # Eff_p = ba^T Q bb - [p < E] <iK_a, Q>, Q = exp(G), G = lhs rhs^T: dEff/dG = Q * (ba bb^T
        # - [p < E] iK_a). Q is recomputed (cheaper than reading it back from memory). The rank-one
        # part goes through products with Q, the extra column giving Q bb and Q^T ba for beta.
        # Q_aa is symmetric, so one product serves both sides of a diagonal pair.
        Ag = A[a_of]
        AT = Ag @ T[t_of]
        lhs, rhs = _pair_factors(AT[E : E + P], A[ib], ea, eb)
        Q = _exp_pairs(lhs, rhs)
        ba, bb = beta[ia][:, :, None], beta[ib][:, :, None]
        X1, X2 = torch.cat([bb * rhs, bb], -1), torch.cat([ba * lhs, ba], -1)  # (P, n, k + 1)
        Yd = torch.bmm(Q[:E], torch.cat([X1[:E], X2[:E]], -1))
        Y1 = torch.cat([Yd[:, :, : k + 1], torch.bmm(Q[E:], X1[E:])])
        Y2 = torch.cat([Yd[:, :, k + 1 :], torch.bmm(Q[E:].transpose(-1, -2), X2[E:])])
        g3 = gEff[:, None, None]
        glhs = g3 * ba * Y1[:, :, :k]  # column D: d/d ea (the ones column of rhs)
        grhs = g3 * bb * Y2[:, :, :k]  # column D + 1: d/d eb
        giK = None
        if iK is not None:
            Hlr = torch.bmm(Q[:E] * iK, torch.cat([rhs[:E], lhs[:E]], -1))  # Q_aa * iK_a symmetric
            glhs[:E] -= g3[:E] * Hlr[:, :, :k]
            grhs[:E] -= g3[:E] * Hlr[:, :, k:]
            giK = -g3[:E] * Q[:E] if need[6] else None
        gea, geb = glhs[:, :, D], grhs[:, :, D + 1]

        # C^T = r - iLam * T_a r, r = iLam * u, u = bq @ nu
        gCt = gC.T
        gTr = -iLam * gCt
        gr = gCt + (T[:E] @ gTr[:, :, None]).squeeze(-1)
        gu = gr * iLam
        gbq = gM[:, None] + gu @ nu.T
        gnu = bq.T @ gu
        gexp = gbq * bq  # through q = exp(log k + half_quad - half_logdet)
        glogk = gexp.index_add(0, ia, gea).index_add_(0, ib, geb)
        ghq = torch.cat([gexp, gea, geb])  # d/d half_quad
        ghld = -torch.cat([gexp, gea]).sum(-1)  # d/d half_logdet
        # half_quad = diag(Ag T Ag^T) / 2, AT = Ag T (T symmetric); AT[E:E+P] also sits in lhs
        gAg = ghq[:, :, None] * AT
        gAg[E : E + P] += glhs[:, :, :D] @ T[E:]
        gTg = 0.5 * (Ag * ghq[:, :, None]).transpose(-1, -2) @ Ag
        gTg[E : E + P] += Ag[E : E + P].transpose(-1, -2) @ glhs[:, :, :D]
        gT = torch.zeros_like(T).index_add_(0, t_of, gTg)
        gT[:E] += gTr[:, :, None] * r[:, None, :]
        gA = torch.zeros_like(A).index_add_(0, a_of, gAg).index_add_(0, ib, grhs[:, :, :D])
        gnu += (gA * iLam[:, None, :]).sum(0) - (glogk[:, :, None] * A).sum(0)

        # T = (S^-1 + s2)^-1: dT = Z dS Z^T - T d(s2) T with Z = T S^-1 = I - T s2;
        # half_logdet = log|I + S s2| / 2: d = tr(s2 Z dS) / 2 + tr(T d(s2)) / 2
        Z = torch.eye(D, dtype=T.dtype, device=T.device) - T * s2[:, None, :]
        s2Ts2 = torch.diag_embed(s2) - s2[:, :, None] * T * s2[:, None, :]  # = Z^T s2
        gS = (Z.transpose(-1, -2) @ gT @ Z + 0.5 * ghld[:, None, None] * s2Ts2).sum(0)
        gS = 0.5 * (gS + gS.T)  # forward used (S + S^T) / 2
        gbeta = gell = gsf2 = None
        if need[3]:
            gbeta = torch.zeros_like(beta).index_add_(0, ia, gEff[:, None] * Y1[:, :, k])
            gbeta.index_add_(0, ib, gEff[:, None] * Y2[:, :, k]).add_(gbq * q)
        if need[4]:
            gs2 = 0.5 * ghld[:, None] * torch.diagonal(T, dim1=-2, dim2=-1)
            gs2 -= torch.diagonal(T @ gT @ T, dim1=-2, dim2=-1)
            giLam = gr * u - gCt * Tr + gs2[:E] + (gA * nu).sum(1) - 0.5 * glogk @ (nu * nu)
            giLam.index_add_(0, ia, gs2[E:]).index_add_(0, ib, gs2[E:])
            gell = -2.0 * giLam * ell**-3
        if need[5]:  # logk = log sf2 - ..., Eff_aa = ... + sf2
            gsf2 = glogk.sum(-1) / sf2 + (gEff[:E] if iK is not None else 0.0)
        return -gnu.sum(0), gS, gnu if need[2] else None, gbeta, gell, gsf2, giK


def gp_moment_match(
    params: GPMomentParams, m: torch.Tensor, S: torch.Tensor, analytic_grad: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact predictive moments of SE-kernel GPs at a Gaussian input (``gp0.m``; ``gp2.m`` if
    ``params.iK is None``).

    The output covariance is built from the ``E(E+1)/2`` pairs ``a <= b`` only, each ``Q_ab`` as
    one ``(n, n)`` matrix from matrix products; no ``(n, n, D)`` tensor is formed.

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
    if analytic_grad and torch.is_grad_enabled():
        M, V, C = _GPMomentMatch.apply(*args)
        return M, V, C
    return _gp_forward(m, _sym(S), *args[2:])[0]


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
    ue = u_max * torch.exp(-0.5 * torch.diagonal(S))
    M = ue * torch.sin(m)
    # E[sin a sin b] = (E cos(a - b) - E cos(a + b)) / 2, minus the product of the means;
    # symmetric S gives an exactly symmetric V (cos is even)
    dm, sm = m[:, None] - m[None, :], m[:, None] + m[None, :]
    V = torch.expm1(S) * torch.cos(dm) - torch.expm1(-S) * torch.cos(sm)
    V = 0.5 * torch.outer(ue, ue) * V
    # Stein's lemma: Cov[x, sin x_j] = S[:, j] E[cos x_j]
    C = torch.diag(ue * torch.cos(m))
    return M, V, C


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
    D = m.shape[-1]
    eye = torch.eye(D, dtype=S.dtype, device=S.device)
    delta = m - target
    SW = S @ W

    def _expected_r(scale: float) -> torch.Tensor:
        # E[exp(-scale/2 * d^T W d)] = |I + scale SW|^{-1/2} exp(-scale/2 d^T W (I+scale SW)^{-1} d)
        A = eye + scale * SW  # not symmetric but det(A) > 0 for PSD S, W
        y = torch.linalg.solve(A, delta)
        return torch.exp(-0.5 * scale * (delta @ (W @ y)) - 0.5 * torch.linalg.slogdet(A)[1])

    r1 = _expected_r(1.0)
    if not return_variance:
        return 1.0 - r1
    # Var[c] = Var[r] = E[r^2] - E[r]^2 and r^2 is the same form with W -> 2W
    return 1.0 - r1, _expected_r(2.0) - r1 * r1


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
        ``O(n (D E + E^2))`` per step and recomputes the ``(n, n)`` blocks itself; it costs
        ~1.7x the time.
    :return: ``(means (H+1, D), covs (H+1, D, D), costs (H,) or None)``.
    """

    def step(m: torch.Tensor, S: torch.Tensor) -> tuple[torch.Tensor, ...]:
        m1, S1 = propagate_step(m, S, policy, dynamics)
        return (m1, S1) if cost is None else (m1, S1, cost(m1, S1))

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
