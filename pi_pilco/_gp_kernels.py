"""The GP moment-matching kernel behind :func:`pi_pilco.moment_matching.gp_moment_match`.

Forward and hand-written backward of the exact predictive moments of SE-kernel GPs at a
Gaussian input (``gp0.m``), as one autograd node. The forward forms the products of its
``(n, n)`` pair matrices that the backward needs, block by block while each block is in cache,
so the backward does no ``O(n^2)`` work and nothing of size ``P n^2`` is stored.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch


@dataclass(frozen=True)
class GPMomentParams:
    """Quantities of ``E`` independent SE-kernel GPs (or an RBF network) needed for moment matching.

    :param X: training inputs (or RBF centres), shape ``(n, D)``.
    :param beta: weights ``iK y`` per output, shape ``(E, n)``.
    :param iK: inverse Gram matrices ``(K + sigma^2 I)^{-1}``, shape ``(E, n, n)``; ``None`` for a
        deterministic model (RBF policy), whose predictive variance term is dropped.
    :param lengthscales: ARD lengthscales ``ell`` (not squared), shape ``(E, D)``.
    :param signal_variance: signal variances ``alpha^2``, shape ``(E,)``.

    :func:`gp_moment_match` caches ``beta_a beta_a^T - iK_a`` on the instance (it is reused at
    every step of a rollout). In-place changes of ``beta`` or ``iK`` are detected through their
    version counters; changes behind autograd's back (through ``.data``) are not.
    """

    X: torch.Tensor
    beta: torch.Tensor
    iK: torch.Tensor | None  # noqa: N815 (the name used by PILCO)
    lengthscales: torch.Tensor
    signal_variance: torch.Tensor

    def _diag_weights(self) -> torch.Tensor | None:
        """``B_a = beta_a beta_a^T - iK_a``, ``(E, n, n)`` (detached, cached), or ``None``."""
        if self.iK is None:
            return None
        key = (self.beta._version, self.iK._version)
        cached = self.__dict__.get("_diag_weights_cache")
        if cached is not None and cached[0] == key:
            return cached[1]
        with torch.no_grad():
            B = torch.baddbmm(self.iK, self.beta[:, :, None], self.beta[:, None, :], beta=-1.0)
        object.__setattr__(self, "_diag_weights_cache", (key, B))
        return B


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


@dataclass(frozen=True)
class _Plan:
    """Constants of :func:`_gp_moments` and its backward for given ``(E, D)``.

    Gathers and scatters of small tensors are products with 0/1 matrices (one op each). The
    ``G = E + 2P`` quadratic forms ``nu^T K_g nu`` are, in this order, those of the means
    (output ``a``, ``T_a``), of the pair rows (``a``, ``T_ab``) and of the pair columns (``b``,
    ``T_ab``); the ``J = G + P`` matrices ``W_j`` are the ``K_g`` and then the pairs' cross
    terms ``C_ab``: ``W_j = [j < G] diag(R_j) + (L_j R_j^T) * T_{t(j)}``, ``L = l_hot iLam``,
    ``R = r_hot iLam``.
    """

    P: int
    pair_of: torch.Tensor  # (E, E) -> pair
    s2_of: torch.Tensor  # (E + P, E): s2 = s2_of @ iLam
    ba_of: torch.Tensor  # (P, E): beta of each pair's first output = ba_of @ beta
    bb_of: torch.Tensor  # (P, E): ... of its second output
    w_t: torch.Tensor  # (J,) which T each W_j uses
    w_t_hot: torch.Tensor  # (E + P, J): scatter back to T
    l_hot: torch.Tensor  # (J, E), signed
    r_hot: torch.Tensor  # (J, E)
    ell_of: torch.Tensor  # (2J + E + P, E) = [l_hot; r_hot; s2_of]
    cst_of: torch.Tensor  # (G, 2E + P): constant term c = cst_of @ [log sf2, half_logdet]
    v_to_pair: torch.Tensor  # (E E, P): dV -> dEff
    eye: torch.Tensor  # (D, D)


@lru_cache(maxsize=32)
def _plan(E: int, D: int, dtype: torch.dtype, device: torch.device) -> _Plan:
    ia, ib, pair_of, a_of, t_of = _pair_index(E, device)
    P = ia.numel()
    G = E + 2 * P

    def hot(index: torch.Tensor, size: int) -> torch.Tensor:
        out = torch.zeros(index.numel(), size, dtype=dtype, device=device)
        out[torch.arange(index.numel(), device=device), index] = 1.0
        return out

    a_hot = hot(a_of, E)
    s2_of = torch.cat([hot(torch.arange(E, device=device), E), hot(ia, E) + hot(ib, E)])
    w_t = torch.cat([t_of, E + torch.arange(P, device=device)])
    l_hot = torch.cat([-a_hot, hot(ia, E)])
    r_hot = torch.cat([a_hot, hot(ib, E)])
    cst_of = torch.cat([a_hot, torch.zeros(G, E + P, dtype=dtype, device=device)], 1)
    cst_of[: E + P, E:] -= torch.eye(E + P, dtype=dtype, device=device)
    return _Plan(
        P=P,
        pair_of=pair_of,
        s2_of=s2_of,
        ba_of=hot(ia, E),
        bb_of=hot(ib, E),
        w_t=w_t,
        w_t_hot=hot(w_t, E + P).T.contiguous(),
        l_hot=l_hot,
        r_hot=r_hot,
        ell_of=torch.cat([l_hot, r_hot, s2_of]),
        cst_of=cst_of,
        v_to_pair=hot(pair_of.reshape(-1), P),
        eye=torch.eye(D, dtype=dtype, device=device),
    )


#: exp() is 30-100x slower for arguments below about -708 (subnormal or zero results) and such
#: terms are negligible next to any others, so exponents are floored here.
_LOG_TINY = -700.0
#: elements of one block of rows of the (P, n, n) pair matrices: the blocks are made, used and
#: dropped while in cache (2 MiB), the whole (P, n, n) tensor never exists.
_BLOCK = 1 << 18


def _cat1(parts: list[torch.Tensor]) -> torch.Tensor:
    return torch.cat(parts, 1) if len(parts) > 1 else parts[0]


def _gp_moments(
    m: torch.Tensor,
    S: torch.Tensor,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    iK: torch.Tensor | None,
    B: torch.Tensor | None,
    need: tuple[bool, ...] | None,
) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor | None, ...]]:
    """Moments of :func:`gp_moment_match` for symmetric ``S``, not for autograd.

    With ``need`` (the ``needs_input_grad`` of ``(m, S, X, beta, ell, sf2, iK)``) it also makes
    everything the analytic backward needs. The backward only scales products of the pair
    matrices ``Q_ab`` with ``O(n D)`` tensors by scalars, so the forward forms those products
    while each block of ``Q`` is at hand and the backward does no ``O(n^2)`` work.

    :param B: ``beta_a beta_a^T - iK_a`` (:meth:`GPMomentParams._diag_weights`) if ``iK`` is
        given.
    :return: ``((M, V, C), saved)``, ``saved`` empty without ``need``.
    """
    assert (iK is None) == (B is None)
    E, D = ell.shape
    n = X.shape[0]
    pl = _plan(E, D, S.dtype, S.device)
    P, k = pl.P, D + 2
    G = E + 2 * P
    nu = X - m  # (n, D)
    iLam = ell.pow(-2)  # (E, D) = diag(Lambda^{-1})

    # Every determinant and inverse needed is of the form s S s + I with a diagonal scale s:
    # s^2 = Lambda_a^-1 for the mean (B_a) and s^2 = Lambda_a^-1 + Lambda_b^-1 for the pairs
    # (R_ab is similar to s S s + I). One batched Cholesky serves all E + P of them, and
    # T = (S^-1 + s^2)^-1 = S - S s (s S s + I)^-1 s S (Woodbury) is symmetric by construction
    # and fine for singular S.
    s2 = pl.s2_of @ iLam  # (E + P, D)
    sc = s2.sqrt()
    sS = sc[:, :, None] * S
    L = torch.linalg.cholesky_ex(torch.addcmul(pl.eye, sS, sc[:, None, :]))[0]  # I + PSD
    half_logdet = L.diagonal(dim1=-2, dim2=-1).log().sum(-1)  # (E + P,)
    Wt = torch.linalg.solve_triangular(L, sS, upper=False)
    T = torch.baddbmm(S, Wt.mT, Wt, alpha=-1.0)  # (E + P, D, D)
    # The data enter through nu only: log q_ai = log k_a(x_i, m) - log|B_a| / 2 + z^T T_a z / 2
    # with z = Lambda_a^-1 nu_i is c_a - nu_i^T K_a nu_i / 2, K_a = Lambda_a^-1 - Lambda_a^-1 T_a
    # Lambda_a^-1 = (S + Lambda_a)^-1, and log Q_ab,ij = e_a(i) + e_b(j) + nu_i^T C_ab nu_j,
    # e of the same form with T_ab, C_ab = Lambda_a^-1 T_ab Lambda_b^-1 (the W_j of _Plan).
    Lw, Rw = pl.l_hot @ iLam, pl.r_hot @ iLam  # (J, D)
    Tw = T.index_select(0, pl.w_t)  # (J, D, D)
    Wm = Lw[:, :, None] * Tw * Rw[:, None, :]
    Wm[:G].diagonal(dim1=-2, dim2=-1).add_(Rw[:G])
    cst = pl.cst_of @ torch.cat([sf2.log(), half_logdet])  # (G,)
    if D <= G:  # the quadratic forms through nu nu^T, (n, D^2)
        nuq = (nu[:, :, None] * nu[:, None, :]).view(n, D * D)
        e = torch.addmm(cst, nuq, Wm[:G].view(G, D * D).T, alpha=-0.5)  # (n, G)
    else:  # through nu K_g, (n, G, D)
        nuq = (nu @ Wm[:G].transpose(0, 1).reshape(D, G * D)).view(n, G, D)
        e = torch.sub(cst, (nuq * nu[:, None, :]).sum(-1), alpha=0.5)

    # mean and S^-1 Cov[x, f] = K_a sum_i bq_ai nu_i
    q = e[:, :E].clamp_min(_LOG_TINY).exp_().T  # (E, n)
    bq = beta * q
    M = bq.sum(-1)
    u = bq @ nu  # (E, D)
    C = torch.bmm(Wm[:E], u[:, :, None])[:, :, 0].T  # (D, E)

    # output covariance: Q_ab = exp(lhs rhs^T) with the row and column terms riding along in
    # the matrix product, lhs = [nu C_ab, e_a, 1], rhs = [nu, 1, e_b]
    eT = e.T
    nuP = nu.expand(P, n, D)
    one = nu.new_ones(()).expand(P, n, 1)
    lhs = torch.cat([torch.bmm(nuP, Wm[G:]), eT[E : E + P, :, None], one], -1)  # (P, n, k)
    rhs = torch.cat([nuP, one, eT[E + P :, :, None]], -1)
    ba, bb = (pl.ba_of @ beta)[:, :, None], (pl.bb_of @ beta)[:, :, None]  # (P, n, 1)
    # E[f_a f_b] = Eff_ab = ba^T Q bb (+ alpha_a^2 - <iK_a, Q_aa> if a == b), so dEff/d(lhs
    # rhs^T) = W = Q * (ba bb^T - [a == b] iK_a) and dEff/dlhs = W rhs, dEff/drhs = W^T lhs.
    # Off the diagonal (and without iK) these are ba * Q (bb * rhs) and bb * Q^T (ba * lhs),
    # whose columns D and D + 1 are Q bb and Q^T ba; on it W_aa = Q_aa * B_a is symmetric and
    # one product with [rhs, lhs] gives both.
    grad = need is not None
    off = P > E
    Xd = torch.cat([rhs[:E], lhs[:E]], -1) if grad else rhs  # (E, n, 2k)
    if grad and B is None:
        Xd = ba[:E] * Xd
    if off and grad:
        Xr, Xl = bb[E:] * rhs[E:], ba[E:] * lhs[E:]
        Y2 = lhs.new_zeros(P - E, n, k)
    keep_q = B is not None and need is not None and need[6]
    keep_qb = B is not None and need is not None and need[3]
    rows = max(1, min(n, _BLOCK // (P * n)))
    buf = lhs.new_empty(P * rows * n)
    rhsT = rhs.mT.contiguous()
    Yd, Y1, Qs, Qb = [], [], [], []
    for r0 in range(0, n, rows):
        r1 = min(n, r0 + rows)
        Qc = torch.bmm(lhs[:, r0:r1], rhsT, out=buf[: P * (r1 - r0) * n].view(P, r1 - r0, n))
        Qc.clamp_min_(_LOG_TINY).exp_()  # rows r0:r1 of every Q_ab
        Qa, Qo = Qc[:E], Qc[E:]
        if B is None and not grad:
            Y1.append(torch.bmm(Qc, bb))
            continue
        if off:
            if grad:
                Y1.append(torch.bmm(Qo, Xr))
                Y2.baddbmm_(Qo.mT, Xl[:, r0:r1])
            else:
                Y1.append(torch.bmm(Qo, bb[E:]))
        if B is not None:
            if keep_qb:
                Qb.append(torch.bmm(Qa, ba[:E]))
            if keep_q:
                Qs.append(Qa.clone())
            Qa.mul_(B[:, r0:r1])  # W_aa (Qc is not used again)
        if grad:
            Yd.append(torch.bmm(Qa, Xd))
        else:
            Yd.append(Qa.sum((-2, -1)))
    if not grad:
        if B is None:
            Eff = (ba[:, :, 0] * _cat1(Y1)[:, :, 0]).sum(-1)  # (P,)
        else:
            Eff = torch.stack(Yd).sum(0) + sf2
            if off:
                Eff = torch.cat([Eff, (ba[E:, :, 0] * _cat1(Y1)[:, :, 0]).sum(-1)])
        return (M, torch.addr(Eff[pl.pair_of], M, M, alpha=-1.0), C), ()
    assert need is not None
    Wd = _cat1(Yd)  # (E, n, 2k): [W rhs, W lhs] of the diagonal pairs
    Qbb = Qtba = None  # Q_aa beta_a, for the gradient of beta
    if need[3]:
        Qbb = Qtba = Wd[:, :, D] if B is None else _cat1(Qb)[:, :, 0]
    if B is None:
        Wd = ba[:E] * Wd
    Gl, Gr = Wd[:, :, :k], Wd[:, :, k:]  # dEff_p / dlhs_p, dEff_p / drhs_p
    if off:
        Y1o = _cat1(Y1)
        Gl = torch.cat([Gl, ba[E:] * Y1o])
        Gr = torch.cat([Gr, bb[E:] * Y2])
        if Qbb is not None and Qtba is not None:
            Qbb = torch.cat([Qbb, Y1o[:, :, D]])
            Qtba = torch.cat([Qtba, Y2[:, :, D + 1]])
    Eff = Gl[:, :, D].sum(-1)  # 1^T W 1 (column D of rhs is ones)
    if B is not None:
        Eff = torch.cat([Eff[:E] + sf2, Eff[E:]])  # diagonal pairs come first
    # Eff[pair_of] and the outer product are both exactly symmetric
    V = torch.addr(Eff[pl.pair_of], M, M, alpha=-1.0)
    Qd = _cat1(Qs) if keep_q else None
    saved = (nu, nuq, iLam, s2, T, Lw, Rw, Tw, Wm, q, bq, u, Gl, Gr, Qbb, Qtba, M, Qd)
    return (M, V, C), saved


def _gp_backward(
    saved: tuple[torch.Tensor, ...],
    need: tuple[bool, ...],
    gM: torch.Tensor,
    gV: torch.Tensor,
    gC: torch.Tensor,
) -> tuple[torch.Tensor | None, ...]:
    """Vector-Jacobian product of :func:`_gp_moments` (its ``saved``) for ``(m, S, X, beta,
    ell, sf2, iK)``; ``None`` where ``need`` is false."""
    nu, nuq, iLam, s2, T, Lw, Rw, Tw, Wm, q, bq, u, Gl, Gr, Qbb, Qtba, M, Qd = saved[:18]
    ell, sf2, iK = saved[18:]
    E, D = iLam.shape
    n = nu.shape[0]
    pl = _plan(E, D, nu.dtype, nu.device)
    P = pl.P
    G = E + 2 * P

    # V = Eff[pair_of] - M M^T
    gEff = gV.reshape(-1) @ pl.v_to_pair  # (P,)
    gM = torch.addmv(gM, gV + gV.T, M, alpha=-1.0)
    g3 = gEff[:, None, None]
    glhs, grhs = Gl * g3, Gr * g3  # (P, n, k)
    # C_a = K_a u_a, u = bq @ nu, M = sum bq
    gCt = gC.T  # (E, D)
    gu = torch.bmm(Wm[:E].mT, gCt[:, :, None])[:, :, 0]  # K_a^T gC_a
    gbq = torch.addmm(gM[:, None], gu, nu.T)  # (E, n)
    # e: the exponents of q (means), of the rows of Q (lhs column D), of its columns (rhs
    # column D + 1); e = c - nu^T K nu / 2 with K symmetric
    ge = torch.cat([gbq * bq, glhs[:, :, D], grhs[:, :, D + 1]])  # (G, n)
    gquad = ge.T * -0.5  # (n, G)
    if D <= G:
        gN = (gquad @ Wm[:G].view(G, D * D)).view(n, D, D)  # d/d (nu nu^T)
        gnu = 2.0 * torch.bmm(gN, nu[:, :, None])[:, :, 0]
        gK = (nuq.T @ gquad).T.view(G, D, D)
    else:
        gnu = 2.0 * (gquad[:, :, None] * nuq).sum(1)
        gK = nu.T @ (gquad[:, :, None] * nu[:, None, :]).reshape(n, G * D)
        gK = gK.view(D, G, D).transpose(0, 1)
    glp = glhs[:, :, :D]  # lhs = nu C_p
    gnu += torch.addmm(grhs[:, :, :D].sum(0), bq.T, gu) + torch.bmm(glp, Wm[G:].mT).sum(0)
    gW = torch.cat([gK, torch.bmm(nu.T.expand(P, D, n), glp)])
    gW[:E] += gCt[:, :, None] * u[:, None, :]
    gc = pl.cst_of.T @ ge.sum(-1)  # d/d [log sf2, half_logdet]
    ghld = gc[E:]
    gT = (pl.w_t_hot @ (Lw[:, :, None] * gW * Rw[:, None, :]).view(-1, D * D)).view(-1, D, D)

    gS = None
    if need[1]:
        # T = (S^-1 + s2)^-1: dT = Z dS Z^T - T d(s2) T with Z = T S^-1 = I - T s2;
        # half_logdet = log|I + S s2| / 2: d = tr(s2 Z dS) / 2 + tr(T d(s2)) / 2, and
        # s2 Z = s2 - s2 T s2 is symmetric: gS = sum_g (Z^T gT + ghld s2 / 2) Z
        Z = pl.eye - T * s2[:, None, :]
        K = torch.bmm(Z.mT, gT)
        K.diagonal(dim1=-2, dim2=-1).add_(0.5 * ghld[:, None] * s2)
        gS = torch.bmm(K, Z).sum(0)
        gS = 0.5 * (gS + gS.T)  # forward used (S + S^T) / 2
    gbeta = gell = gsf2 = giK = None
    if need[3]:
        assert Qbb is not None and Qtba is not None
        gbeta = torch.addmm(gbq * q, pl.ba_of.T, gEff[:, None] * Qbb)
        gbeta.addmm_(pl.bb_of.T, gEff[:, None] * Qtba)
    if need[4]:
        # through T (diag(T gT T), T symmetric), half_logdet and the W_j
        gs2 = 0.5 * ghld[:, None] * T.diagonal(dim1=-2, dim2=-1)
        gs2 -= (torch.bmm(T, gT) * T).sum(-1)
        gWT = gW * Tw
        gRw = (gWT * Lw[:, :, None]).sum(-2)
        gRw[:G] += gW[:G].diagonal(dim1=-2, dim2=-1)
        giLam = pl.ell_of.T @ torch.cat([(gWT * Rw[:, None, :]).sum(-1), gRw, gs2])
        gell = -2.0 * giLam * ell.pow(-3)
    if need[5]:  # c = log sf2 - ..., Eff_aa = ... + sf2
        gsf2 = gc[:E] / sf2
        if iK is not None:
            gsf2 = gsf2 + gEff[:E]
    if need[6]:
        assert Qd is not None
        giK = -gEff[:E, None, None] * Qd
    gm = -gnu.sum(0) if need[0] else None
    return gm, gS, gnu if need[2] else None, gbeta, gell, gsf2, giK


def _gp_forward_autograd(
    m: torch.Tensor,
    S: torch.Tensor,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    iK: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The moments of :func:`_gp_moments` in plain differentiable ops (``analytic_grad=False``):
    slower, the whole ``(P, n, n)`` stack at once, but twice differentiable."""
    E, D = ell.shape
    ia, ib, pair_of, a_of, t_of = _pair_index(E, S.device)
    P = ia.numel()
    nu = X - m
    iLam = ell**-2
    A = nu * iLam[:, None, :]
    logk = torch.log(sf2)[:, None] - 0.5 * (A * nu).sum(-1)
    s2 = torch.cat([iLam, iLam[ia] + iLam[ib]])
    sc = s2.sqrt()
    sS = sc[:, :, None] * S
    eye = torch.eye(D, dtype=S.dtype, device=S.device)
    L = torch.linalg.cholesky_ex(sS * sc[:, None, :] + eye)[0]
    half_logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    Wt = torch.linalg.solve_triangular(L, sS, upper=False)
    T = S - Wt.transpose(-1, -2) @ Wt
    Ag = A[a_of]
    AT = Ag @ T[t_of]
    half_quad = 0.5 * (AT * Ag).sum(-1)
    q = torch.exp((logk + half_quad[:E] - half_logdet[:E, None]).clamp_min(_LOG_TINY))
    bq = beta * q
    M = bq.sum(-1)
    r = iLam * (bq @ nu)
    C = (r - iLam * (T[:E] @ r[:, :, None]).squeeze(-1)).T
    ea = logk[ia] + half_quad[E : E + P] - half_logdet[E:, None]
    eb = logk[ib] + half_quad[E + P :]
    one = torch.ones_like(ea)[:, :, None]
    lhs = torch.cat([AT[E : E + P], ea[:, :, None], one], -1)
    rhs = torch.cat([A[ib], one, eb[:, :, None]], -1)
    # in place: neither bmm nor clamp saves the tensor that the next op overwrites
    Q = torch.bmm(lhs, rhs.transpose(-1, -2)).clamp_min_(_LOG_TINY).exp_()
    Eff = (beta[ia] * (Q @ beta[ib][:, :, None]).squeeze(-1)).sum(-1)
    if iK is not None:
        tr = torch.stack([torch.dot(iK[a].reshape(-1), Q[a].reshape(-1)) for a in range(E)])
        Eff = torch.cat([Eff[:E] + sf2 - tr, Eff[E:]])
    V = Eff[pair_of] - torch.outer(M, M)
    return M, V, C


class _GPMomentMatch(torch.autograd.Function):
    """:func:`_gp_moments` with a hand-written backward. It keeps ``O(n (D^2 + D E^2))`` memory
    per call (with the products of ``Q`` that the backward needs), so a long rollout needs no
    checkpointing, and the backward does no ``O(n^2)`` work."""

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
        B: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        need = tuple(ctx.needs_input_grad)  # type: ignore[attr-defined]
        out, saved = _gp_moments(m, 0.5 * (S + S.T), X, beta, ell, sf2, iK, B, need)
        # save_for_backward, not ctx attributes: checkpointing hooks only see the former, and an
        # output stored on ctx is a reference cycle that keeps the graph alive until gc runs
        ctx.save_for_backward(*saved, ell, sf2, iK)  # type: ignore[arg-type]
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
        grads = _gp_backward(saved, ctx.needs_input_grad, gM, gV, gC)  # type: ignore[attr-defined]
        return (*grads, None)
