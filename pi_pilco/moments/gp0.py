"""gp0: the exact predictive moments of SE-kernel GPs at a Gaussian input (pilcoV0.9's
``gp0.m``; ``gp2.m`` for a deterministic model such as the RBF policy).

:func:`gp_moment_match` is one autograd node whose forward
(:mod:`pi_pilco.moments.gp0_forward`) also forms what its hand-written backward
(:mod:`pi_pilco.moments.gp0_backward`) needs; :func:`gp0_plain` is the same maths in plain
differentiable ops, for double backward and for the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pi_pilco.moments.gp0_backward import gp0_backward
from pi_pilco.moments.gp0_compiled import current_backend, gp0_compiled, supports
from pi_pilco.moments.gp0_forward import GP0Saved, gp0_forward
from pi_pilco.moments.gp0_plan import LOG_TINY, pair_index

__all__ = ["GPMomentParams", "gp0_plain", "gp_moment_match"]


@dataclass(frozen=True)
class GPMomentParams:
    """A GP posterior (or an RBF network) in the form moment matching needs: ``E`` independent
    SE-kernel GPs with mean ``k(x, X) beta`` and latent variance ``alpha^2 - k(x, X) iK k(X, x)``.

    :meth:`pi_pilco.gp.GPDynamicsModel.moment_params` exports one;
    :class:`~pi_pilco.policies.RBFPolicy` builds one without ``iK``.

    :param X: training inputs, inducing inputs (sparse GP) or RBF centres, shape ``(n, D)``.
    :param beta: weights ``iK y`` per output, shape ``(E, n)``.
    :param iK: inverse Gram matrices ``(K + sigma^2 I)^{-1}`` (sparse GP: ``K_ZZ^{-1} - (K_ZZ +
        K_ZX Lambda^{-1} K_XZ)^{-1}``), shape ``(E, n, n)``; ``None`` for a deterministic model
        (RBF policy), whose predictive variance term is dropped.
    :param lengthscales: ARD lengthscales ``ell`` (not squared), shape ``(E, D)``.
    :param signal_variance: signal variances ``alpha^2``, shape ``(E,)``.
    :param noise_variance: noise variances ``sigma^2``, shape ``(E,)``, or None (RBF network).
    :param jitter: absolute jitter on the diagonal of ``K`` (exact GP) or ``K_ZZ`` (sparse GP),
        shape ``(E,)``, or None (RBF network).
    :param sparse: whether ``X`` holds inducing inputs.

    :func:`gp_moment_match` caches ``beta_a beta_a^T - iK_a`` on the instance (it is reused at
    every step of a rollout). In-place changes of ``beta`` or ``iK`` are detected through their
    version counters; changes behind autograd's back (through ``.data``) are not.
    """

    X: torch.Tensor
    beta: torch.Tensor
    iK: torch.Tensor | None  # noqa: N815 (the name used by PILCO)
    lengthscales: torch.Tensor
    signal_variance: torch.Tensor
    noise_variance: torch.Tensor | None = None
    jitter: torch.Tensor | None = None
    sparse: bool = False

    def diag_weights(self) -> torch.Tensor | None:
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
        With it, inside :func:`~pi_pilco.moments.gp0_compiled.moments_backend` ``("cpp")``,
        the compiled kernel computes the call where it can
        (:func:`~pi_pilco.moments.gp0_compiled.supports`).
    :return: ``(M, V, C)``: mean ``(E,)``, covariance ``(E, E)`` and ``S^{-1} Cov[x, f]``
        of shape ``(D, E)``.
    """
    p = params
    args = (m, S, p.X, p.beta, p.lengthscales, p.signal_variance, p.iK)
    if not analytic_grad:
        return gp0_plain(m, _sym(S), *args[2:])
    if current_backend() == "cpp" and supports(p, m, S):
        return gp0_compiled(p, m, S)
    B = p.diag_weights()
    if torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in args):
        M, V, C = _GPMomentMatch.apply(*args, B)
        return M, V, C
    return gp0_forward(m, _sym(S), *args[2:], B, need=None)[0]


class _GPMomentMatch(torch.autograd.Function):
    """:func:`~pi_pilco.moments.gp0_forward.gp0_forward` with a hand-written backward. It keeps
    ``O(n (D^2 + D E^2))`` memory per call (with the products of ``Q`` that the backward needs),
    so a long rollout needs no checkpointing, and the backward does no ``O(n^2)`` work."""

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
        out, saved = gp0_forward(m, 0.5 * (S + S.T), X, beta, ell, sf2, iK, B, need)
        # save_for_backward, not ctx attributes: checkpointing hooks only see the former, and an
        # output stored on ctx is a reference cycle that keeps the graph alive until gc runs
        assert saved is not None
        ctx.save_for_backward(*saved)  # type: ignore[arg-type]
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(
        ctx: torch.autograd.function.FunctionCtx,
        gM: torch.Tensor,
        gV: torch.Tensor,
        gC: torch.Tensor,
    ) -> tuple[torch.Tensor | None, ...]:
        saved = GP0Saved(*ctx.saved_tensors)  # type: ignore[attr-defined]
        grads = gp0_backward(saved, ctx.needs_input_grad, gM, gV, gC)  # type: ignore[attr-defined]
        return (*grads, None)


def gp0_plain(
    m: torch.Tensor,
    S: torch.Tensor,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    iK: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The moments of :func:`~pi_pilco.moments.gp0_forward.gp0_forward` in plain
    differentiable ops (``analytic_grad=False``): slower, the whole ``(P, n, n)`` stack at once,
    but twice differentiable."""
    E, D = ell.shape
    ia, ib, pair_of, a_of, t_of = pair_index(E, S.device)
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
    q = torch.exp((logk + half_quad[:E] - half_logdet[:E, None]).clamp_min(LOG_TINY))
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
    Q = torch.bmm(lhs, rhs.transpose(-1, -2)).clamp_min_(LOG_TINY).exp_()
    Eff = (beta[ia] * (Q @ beta[ib][:, :, None]).squeeze(-1)).sum(-1)
    if iK is not None:
        tr = torch.stack([torch.dot(iK[a].reshape(-1), Q[a].reshape(-1)) for a in range(E)])
        Eff = torch.cat([Eff[:E] + sf2 - tr, Eff[E:]])
    V = Eff[pair_of] - torch.outer(M, M)
    return M, V, C
