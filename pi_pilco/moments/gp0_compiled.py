"""gp0 as compiled code: :func:`~pi_pilco.moments.gp0.gp_moment_match`'s forward and analytic
backward as C++ loops (``gp0_kernel.cpp`` beside this file), for ``moments_backend="cpp"``.

The maths and the saved quantities are those of :mod:`pi_pilco.moments.gp0_forward` and
:mod:`pi_pilco.moments.gp0_backward`; what changes is that a moment-matched step is a few
calls instead of hundreds of small torch operations, each with its dispatch overhead, and that
the pair matrices ``Q_ab`` are made two rows at a time and used at once, never stored (with
AVX2 and FMA where the CPU has them). The results agree with the torch path to rounding, not
bit for bit, so a PILCO run with one backend does not reproduce a run with the other.

The kernel is built on first use with :func:`torch.utils.cpp_extension.load` (a C++ compiler
and ``ninja``: ``pip install ninja``; about 40 s, then cached by torch).
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from pi_pilco.moments.gp0 import GPMomentParams

__all__ = ["BACKENDS", "current_backend", "gp0_compiled", "kernel", "moments_backend", "supports"]

#: the implementations of gp0 that :func:`moments_backend` selects
BACKENDS = ("torch", "cpp")
SOURCE = Path(__file__).with_name("gp0_kernel.cpp")
_BACKEND: contextvars.ContextVar[str] = contextvars.ContextVar("moments_backend", default="torch")


@contextlib.contextmanager
def moments_backend(name: str) -> Iterator[None]:
    """Within the block, :func:`~pi_pilco.moments.gp0.gp_moment_match` runs on ``name``:
    ``"torch"`` (the default) or ``"cpp"`` (this module's kernel, built on first use).

    :param name: one of :data:`BACKENDS`.
    :raises ValueError: for another name.
    :raises RuntimeError: for ``"cpp"`` where the kernel cannot be built (says why).
    """
    if name not in BACKENDS:
        raise ValueError(f"moments_backend must be one of {list(BACKENDS)}, got {name!r}")
    if name == "cpp":
        kernel()
    token = _BACKEND.set(name)
    try:
        yield
    finally:
        _BACKEND.reset(token)


def current_backend() -> str:
    """The backend that :func:`moments_backend` selected here (``"torch"`` outside any)."""
    return _BACKEND.get()


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


@lru_cache(maxsize=1)
def kernel() -> Any:
    """The compiled kernel (built on the first call of a process, then loaded from torch's
    extension cache).

    :raises RuntimeError: if it cannot be built: no ``ninja``, no compiler, or a build error.
    """
    from torch.utils import cpp_extension

    try:
        cpp_extension.verify_ninja_availability()
    except RuntimeError:
        raise RuntimeError(
            "moments_backend='cpp' builds a C++ kernel and needs ninja (pip install ninja) "
            "and a C++ compiler; use moments_backend='torch' where they are missing"
        ) from None
    # the pair products are hand-vectorised where the CPU has AVX2 and FMA; plain loops elsewhere
    vector = ["-mavx2", "-mfma"] if {"avx2", "fma"} <= _cpu_flags() else []
    try:
        return cpp_extension.load(
            "pi_pilco_gp0_avx2" if vector else "pi_pilco_gp0",
            [str(SOURCE)],
            # no contraction of a * b + c into FMAs at the compiler's choice: the rounding is
            # then the source's, whichever compiler builds it
            extra_cflags=["-O3", "-ffp-contract=off", *vector],
        )
    except Exception as why:  # a compiler error: say what failed, not the build log alone
        raise RuntimeError(
            f"moments_backend='cpp': building {SOURCE.name} failed ({type(why).__name__}: "
            f"{why}); use moments_backend='torch'"
        ) from why


def supports(params: GPMomentParams, m: torch.Tensor, S: torch.Tensor) -> bool:
    """Whether the kernel computes this call: float64 CPU tensors, no gradient of ``iK``, and
    no gradient of ``beta`` for a GP (one with ``iK``). Other calls stay on the torch path."""
    tensors = (m, S, params.X, params.beta, params.lengthscales, params.signal_variance)
    if any(t.dtype != torch.float64 or t.device.type != "cpu" for t in tensors):
        return False
    return params.iK is None or not (params.iK.requires_grad or params.beta.requires_grad)


def _padded_weights(params: GPMomentParams) -> torch.Tensor | None:
    """``beta_a beta_a^T - iK_a`` with its columns padded to a multiple of 4 (cached)."""
    B = params.diag_weights()
    if B is None:
        return None
    n = B.shape[-1]
    pad = (-n) % 4
    if pad == 0:
        return B
    cached = params.__dict__.get("_padded_weights_cache")
    if cached is not None and cached[0] is B:
        return cached[1]
    Bp = torch.nn.functional.pad(B, (0, pad)).contiguous()
    object.__setattr__(params, "_padded_weights_cache", (B, Bp))
    return Bp


def gp0_compiled(
    params: GPMomentParams, m: torch.Tensor, S: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`~pi_pilco.moments.gp0.gp_moment_match` (analytic gradient) by the kernel; the
    caller checks :func:`supports` first.

    :return: ``(M, V, C)`` as :func:`~pi_pilco.moments.gp0.gp_moment_match`.
    """
    Bp = _padded_weights(params)
    p = params
    M, V, C = _GP0Kernel.apply(m, S, p.X, p.beta, p.lengthscales, p.signal_variance, Bp)
    return M, V, C


class _GP0Kernel(torch.autograd.Function):
    """The kernel's forward and backward as one autograd node (first derivatives only)."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        m: torch.Tensor,
        S: torch.Tensor,
        X: torch.Tensor,
        beta: torch.Tensor,
        ell: torch.Tensor,
        sf2: torch.Tensor,
        Bp: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        need = tuple(bool(x) for x in ctx.needs_input_grad[:6])  # type: ignore[attr-defined]
        empty = m.new_zeros(0)
        has_b = Bp is not None
        out = kernel().forward(
            m, 0.5 * (S + S.T), X, beta, ell, sf2, Bp if has_b else empty, need[3]
        )
        M, V, C = out[0], out[1], out[2]
        ctx.save_for_backward(*out[3:], M, ell, sf2)
        ctx.has_b = has_b  # type: ignore[attr-defined]
        ctx.need = need  # type: ignore[attr-defined]
        return M, V, C

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(
        ctx: torch.autograd.function.FunctionCtx,
        gM: torch.Tensor,
        gV: torch.Tensor,
        gC: torch.Tensor,
    ) -> tuple[torch.Tensor | None, ...]:
        *saved, M, ell, sf2 = ctx.saved_tensors  # type: ignore[attr-defined]
        need: tuple[bool, ...] = ctx.need  # type: ignore[attr-defined]
        grads = kernel().backward(saved, M, ell, sf2, ctx.has_b, gM, gV, gC, list(need))  # type: ignore[attr-defined]
        return (*(g if wanted else None for g, wanted in zip(grads, need, strict=True)), None)
