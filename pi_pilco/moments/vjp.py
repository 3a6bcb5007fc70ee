"""The backward pass of a hand-written autograd node, redone by autograd when a graph of the
backward is asked for (``create_graph=True``, double backward)."""

from __future__ import annotations

from collections.abc import Callable

import torch

__all__ = ["vjp_by_autograd"]


def vjp_by_autograd(
    fn: Callable[..., tuple[torch.Tensor, ...]],
    inputs: tuple[torch.Tensor, ...],
    grads: tuple[torch.Tensor, ...],
    need: tuple[bool, ...],
) -> tuple[torch.Tensor | None, ...]:
    """Vector-Jacobian product of ``fn`` at ``inputs`` by autograd, differentiable again: the
    backward of the sine and cost moments when a graph of the backward is asked for."""
    wrt = [x for x, nd in zip(inputs, need, strict=False) if nd]
    with torch.enable_grad():
        outs = fn(*inputs)
    got = iter(torch.autograd.grad(outs, wrt, grads, create_graph=True, allow_unused=True))
    return tuple(next(got) if nd else None for nd in need[: len(inputs)])
