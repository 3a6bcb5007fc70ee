"""gp0's forward pass: the predictive moments of SE-kernel GPs at a Gaussian input.

The forward forms the products of its ``(n, n)`` pair matrices that the backward
(:mod:`pi_pilco.moments.gp0_backward`) needs, block by block while each block is in cache, so
the backward does no ``O(n^2)`` work and nothing of size ``P n^2`` is stored.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from pi_pilco.moments import gp0_plan
from pi_pilco.moments.gp0_plan import LOG_TINY, cat1, plan

__all__ = ["GP0Saved", "gp0_forward", "pair_block_products"]


class GP0Saved(NamedTuple):
    """What :func:`gp0_forward` keeps for the backward pass (shapes for ``n`` points, ``D``
    inputs, ``E`` outputs, ``P = E(E+1)/2`` pairs, ``G = E + 2P`` quadratic forms, ``J = G + P``
    matrices ``W_j`` and ``k = D + 2``)."""

    nu: torch.Tensor  #: ``X - m``, ``(n, D)``
    #: ``nu nu^T`` flattened, ``(n, D^2)``, if ``D <= G``; else ``nu K_g``, ``(n, G, D)``
    nuq: torch.Tensor
    iLam: torch.Tensor  # noqa: N815 (PILCO's name)  ``ell^-2``, ``(E, D)``
    s2: torch.Tensor  #: the diagonal scales squared, ``(E + P, D)``
    T: torch.Tensor  #: ``(S^-1 + s2)^-1``, ``(E + P, D, D)``
    Lw: torch.Tensor  #: left factors of the ``W_j``, ``(J, D)``
    Rw: torch.Tensor  #: right factors of the ``W_j``, ``(J, D)``
    Tw: torch.Tensor  #: the ``T`` each ``W_j`` uses, ``(J, D, D)``
    Wm: torch.Tensor  #: the matrices ``W_j``, ``(J, D, D)``
    q: torch.Tensor  #: mean weights ``q_ai``, ``(E, n)``
    bq: torch.Tensor  #: ``beta * q``, ``(E, n)``
    u: torch.Tensor  #: ``bq @ nu``, ``(E, D)``
    Gl: torch.Tensor  #: ``dEff_p / dlhs_p``, ``(P, n, k)``
    Gr: torch.Tensor  #: ``dEff_p / drhs_p``, ``(P, n, k)``
    Qbb: torch.Tensor | None  #: ``Q_p beta_b``, ``(P, n)``, if beta needs a gradient
    Qtba: torch.Tensor | None  #: ``Q_p^T beta_a``, ``(P, n)``, if beta needs a gradient
    M: torch.Tensor  #: the output mean, ``(E,)``
    Qd: torch.Tensor | None  #: the diagonal pairs' ``Q_aa``, ``(E, n, n)``, if iK needs a gradient
    ell: torch.Tensor  #: lengthscales, ``(E, D)``
    sf2: torch.Tensor  #: signal variances, ``(E,)``
    iK: torch.Tensor | None  # noqa: N815 (PILCO's name)  inverse Gram matrices, or None


def gp0_forward(
    m: torch.Tensor,
    S: torch.Tensor,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    iK: torch.Tensor | None,
    B: torch.Tensor | None,
    need: tuple[bool, ...] | None,
) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], GP0Saved | None]:
    """Moments of :func:`~pi_pilco.moments.gp0.gp_moment_match` for symmetric ``S``, not for
    autograd.

    With ``need`` (the ``needs_input_grad`` of ``(m, S, X, beta, ell, sf2, iK)``) it also makes
    everything the analytic backward needs. The backward only scales products of the pair
    matrices ``Q_ab`` with ``O(n D)`` tensors by scalars, so the forward forms those products
    while each block of ``Q`` is at hand and the backward does no ``O(n^2)`` work.

    :param B: ``beta_a beta_a^T - iK_a``
        (:meth:`~pi_pilco.moments.gp0.GPMomentParams.diag_weights`) if ``iK`` is given.
    :return: ``((M, V, C), saved)``, ``saved`` None without ``need``.
    """
    assert (iK is None) == (B is None)
    E, D = ell.shape
    n = X.shape[0]
    pl = plan(E, D, S.dtype, S.device)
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
    q = e[:, :E].clamp_min(LOG_TINY).exp_().T  # (E, n)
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
    Xr = Xl = None
    if off and grad:
        Xr, Xl = bb[E:] * rhs[E:], ba[E:] * lhs[E:]
    keep_q = B is not None and need is not None and need[6]
    keep_qb = B is not None and need is not None and need[3]
    Yd, Y1, Y2, Qs, Qb = pair_block_products(
        lhs, rhs, B, ba, bb, Xd, Xr, Xl, E, grad, keep_q, keep_qb
    )
    if not grad:
        if B is None:
            Eff = (ba[:, :, 0] * cat1(Y1)[:, :, 0]).sum(-1)  # (P,)
        else:
            Eff = torch.stack(Yd).sum(0) + sf2
            if off:
                Eff = torch.cat([Eff, (ba[E:, :, 0] * cat1(Y1)[:, :, 0]).sum(-1)])
        return (M, torch.addr(Eff[pl.pair_of], M, M, alpha=-1.0), C), None
    assert need is not None
    Wd = cat1(Yd)  # (E, n, 2k): [W rhs, W lhs] of the diagonal pairs
    Qbb = Qtba = None  # Q_aa beta_a, for the gradient of beta
    if need[3]:
        Qbb = Qtba = Wd[:, :, D] if B is None else cat1(Qb)[:, :, 0]
    if B is None:
        Wd = ba[:E] * Wd
    Gl, Gr = Wd[:, :, :k], Wd[:, :, k:]  # dEff_p / dlhs_p, dEff_p / drhs_p
    if off:
        assert Y2 is not None
        Y1o = cat1(Y1)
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
    Qd = cat1(Qs) if keep_q else None
    saved = GP0Saved(
        nu, nuq, iLam, s2, T, Lw, Rw, Tw, Wm, q, bq, u, Gl, Gr, Qbb, Qtba, M, Qd, ell, sf2, iK
    )
    return (M, V, C), saved


#: ``(Yd, Y1, Y2, Qs, Qb)`` of :func:`pair_block_products`
PairProducts = tuple[
    list[torch.Tensor],
    list[torch.Tensor],
    torch.Tensor | None,
    list[torch.Tensor],
    list[torch.Tensor],
]


def pair_block_products(
    lhs: torch.Tensor,
    rhs: torch.Tensor,
    B: torch.Tensor | None,
    ba: torch.Tensor,
    bb: torch.Tensor,
    Xd: torch.Tensor,
    Xr: torch.Tensor | None,
    Xl: torch.Tensor | None,
    E: int,
    grad: bool,
    keep_q: bool,
    keep_qb: bool,
) -> PairProducts:
    """The products of the pair matrices ``Q_p = exp(lhs_p rhs_p^T)`` (``(P, n, n)``, diagonal
    pairs first) that :func:`gp0_forward` needs, made block by block of rows while each block
    is in cache (:data:`~pi_pilco.moments.gp0_plan.BLOCK` elements).

    With ``grad`` (``Xr`` and ``Xl`` given when there are off-diagonal pairs): ``Yd`` the
    diagonal pairs' ``(Q_aa * B_a) Xd_a`` (``Q_aa Xd_a`` without ``B``), ``Y1`` and ``Y2`` the
    off-diagonal pairs' ``Q_p Xr_p`` and ``Q_p^T Xl_p``. Without: ``Yd`` the sums of ``Q_aa *
    B_a`` and ``Y1`` the products with ``bb`` (of every pair without ``B``, of the
    off-diagonal ones with it). ``Qs`` holds the blocks of ``Q_aa`` if ``keep_q`` and ``Qb``
    those of ``Q_aa ba_a`` if ``keep_qb``.

    :param lhs: row factors ``[nu C_p, e_a, 1]``, ``(P, n, k)``.
    :param rhs: column factors ``[nu, 1, e_b]``, ``(P, n, k)``.
    :param B: ``beta_a beta_a^T - iK_a`` of the diagonal pairs, ``(E, n, n)``, or None (RBF
        network).
    :param ba: each pair's first-output weights ``beta_a``, ``(P, n, 1)``.
    :param bb: each pair's second-output weights ``beta_b``, ``(P, n, 1)``.
    :param Xd: the diagonal pairs' right factors, ``(E, n, 2k)`` with ``grad`` (``rhs`` without).
    :param Xr: ``bb * rhs`` of the off-diagonal pairs, or None.
    :param Xl: ``ba * lhs`` of the off-diagonal pairs, or None.
    :param E: number of outputs (the first ``E`` pairs are the diagonal ones).
    :param grad: make the products the analytic backward needs.
    :param keep_q: also keep the blocks of ``Q_aa`` (for the gradient of ``iK``).
    :param keep_qb: also keep the blocks of ``Q_aa ba_a`` (for the gradient of ``beta``).
    :return: ``(Yd, Y1, Y2, Qs, Qb)``: lists of blocks (joined along rows by the caller) and
        ``Y2`` (or None).
    """
    P, n, k = lhs.shape
    off = P > E
    Y2 = lhs.new_zeros(P - E, n, k) if off and grad else None
    rows = max(1, min(n, gp0_plan.BLOCK // (P * n)))
    buf = lhs.new_empty(P * rows * n)
    rhsT = rhs.mT.contiguous()
    Yd: list[torch.Tensor] = []
    Y1: list[torch.Tensor] = []
    Qs: list[torch.Tensor] = []
    Qb: list[torch.Tensor] = []
    for r0 in range(0, n, rows):
        r1 = min(n, r0 + rows)
        Qc = torch.bmm(lhs[:, r0:r1], rhsT, out=buf[: P * (r1 - r0) * n].view(P, r1 - r0, n))
        Qc.clamp_min_(LOG_TINY).exp_()  # rows r0:r1 of every Q_ab
        Qa, Qo = Qc[:E], Qc[E:]
        if B is None and not grad:
            Y1.append(torch.bmm(Qc, bb))
            continue
        if off:
            if grad:
                assert Xr is not None and Xl is not None and Y2 is not None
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
    return Yd, Y1, Y2, Qs, Qb
