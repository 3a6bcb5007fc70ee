"""PILCO's saturating cost at a Gaussian state (pilcoV0.9's ``lossSat.m``): its expected value
and variance, in one autograd node with a hand-written first derivative."""

from __future__ import annotations

from typing import Literal, overload

import torch

from pi_pilco.moments.vjp import vjp_by_autograd

__all__ = ["saturating_cost"]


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
            return (*vjp_by_autograd(fn, (m, S, target, W), grads, need), None)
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
