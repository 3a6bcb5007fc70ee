"""gp0's backward pass: the hand-written vector-Jacobian product of
:func:`~pi_pilco.moments.gp0_forward.gp0_forward`, from the products it saved (no ``O(n^2)``
work)."""

from __future__ import annotations

import torch

from pi_pilco.moments.gp0_forward import GP0Saved
from pi_pilco.moments.gp0_plan import plan

__all__ = ["gp0_backward"]


def gp0_backward(
    saved: GP0Saved,
    need: tuple[bool, ...],
    gM: torch.Tensor,
    gV: torch.Tensor,
    gC: torch.Tensor,
) -> tuple[torch.Tensor | None, ...]:
    """Vector-Jacobian product of :func:`~pi_pilco.moments.gp0_forward.gp0_forward` (its
    ``saved``) for ``(m, S, X, beta, ell, sf2, iK)``; ``None`` where ``need`` is false."""
    nu, nuq, iLam, s2, T, Lw, Rw, Tw, Wm, q, bq, u, Gl, Gr, Qbb, Qtba, M, Qd, ell, sf2, iK = saved
    E, D = iLam.shape
    n = nu.shape[0]
    pl = plan(E, D, nu.dtype, nu.device)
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
