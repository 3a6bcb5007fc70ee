"""PILCO's policy search: L-BFGS that survives non-finite objectives, and restarts from fresh
random initialisations.

A line search can overshoot to parameters where the predicted moments overflow (a
lengthscale of e^-100, say). Instead of ending the optimisation there, the best parameters
seen are restored and L-BFGS starts again from them, with a fresh curvature estimate (its
first step is a short gradient step) and the budget that was left.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch

from pi_pilco.forked import ForkedCall

__all__ = ["MAX_NONFINITE_RESTARTS", "max_evaluations", "minimise_lbfgs", "minimise_with_restarts"]

#: non-finite objectives tolerated in one optimisation before it stops (each one restarts
#: L-BFGS from the best parameters with the evaluations left)
MAX_NONFINITE_RESTARTS = 10


def max_evaluations(iterations: int) -> int:
    """Objective evaluations :func:`minimise_lbfgs` allows ``iterations`` L-BFGS iterations
    (5/4 of them, torch's default ratio)."""
    return iterations * 5 // 4


class _NonFiniteObjectiveError(Exception):
    """Raised inside the closure to leave L-BFGS on a NaN/inf objective or gradient."""


def minimise_lbfgs(
    objective: Callable[[], torch.Tensor],
    params: Sequence[torch.Tensor],
    iterations: int,
    on_nonfinite: Callable[[str], None] | None = None,
    on_evaluation: Callable[[int, float, float], None] | None = None,
) -> dict[str, Any]:
    """Minimise ``objective()`` over ``params`` in place with strong-Wolfe L-BFGS; on return
    the parameters are the best seen.

    :param objective: the scalar loss of the current parameters (differentiable).
    :param params: leaf tensors with ``requires_grad``.
    :param iterations: L-BFGS iterations in all; evaluations are capped at 5/4 of them
        (torch's default ratio).
    :param on_nonfinite: called with the reason each time the objective or its gradient is
        not finite.
    :param on_evaluation: called after each finite evaluation with the number of evaluations
        so far (non-finite ones included), the loss and the best loss so far; for progress
        reports, it only reads them (the optimisation is the same with or without it).
    :return: ``losses`` (every finite evaluation), ``seconds``, ``nonfinite`` (how many
        evaluations were not finite) and ``best_loss``.
    """
    params = list(params)
    losses: list[float] = []
    best = (math.inf, [p.detach().clone() for p in params])
    nonfinite = 0
    start = time.perf_counter()

    def closure() -> torch.Tensor:
        nonlocal best
        optimizer.zero_grad()
        loss = objective()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise _NonFiniteObjectiveError(str(value))
        loss.backward()
        if not all(torch.isfinite(p.grad).all() for p in params if p.grad is not None):
            raise _NonFiniteObjectiveError("gradient")
        losses.append(value)
        if value < best[0]:
            best = (value, [p.detach().clone() for p in params])
        if on_evaluation is not None:
            on_evaluation(len(losses) + nonfinite, value, best[0])
        return loss

    evaluations = max_evaluations(iterations)
    while iterations > 0 and evaluations > 0:
        optimizer = torch.optim.LBFGS(
            params, lr=1.0, max_iter=iterations, max_eval=evaluations, line_search_fn="strong_wolfe"
        )
        done_before = len(losses) + nonfinite
        try:
            optimizer.step(closure)
            iterations = 0
        except _NonFiniteObjectiveError as why:
            nonfinite += 1
            if on_nonfinite is not None:
                on_nonfinite(str(why))
            state = optimizer.state[params[0]]
            iterations -= max(1, int(state.get("n_iter", 0)))
            evaluations -= len(losses) + nonfinite - done_before
            if nonfinite >= MAX_NONFINITE_RESTARTS:
                iterations = 0
        with torch.no_grad():
            for p, b in zip(params, best[1], strict=True):
                p.copy_(b)
    return {
        "losses": losses,
        "seconds": time.perf_counter() - start,
        "nonfinite": nonfinite,
        "best_loss": best[0],
    }


def minimise_with_restarts(
    minimise: Callable[[int], dict[str, Any]],
    params: Sequence[torch.Tensor],
    reinitialise: Callable[[], None],
    restarts: int,
    iterations: int,
    screen_iterations: int | None = None,
    forked_minimise: Callable[[int], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Minimise from the current parameters, then from ``restarts`` fresh initialisations;
    keep the parameters of the lowest loss.

    With ``screen_iterations`` the fresh starts are screened: each is optimised for that
    many iterations only, and the best of them alone goes on for the rest of the budget
    before it is compared with the warm start. Screening costs
    ``restarts * screen_iterations`` iterations instead of ``(restarts - 1) * iterations``.

    The fresh initialisations are drawn before any optimisation runs (``minimise`` must not
    draw random numbers: the objective is deterministic), so that with ``forked_minimise``
    the fresh starts can run in a forked child process (:class:`~pi_pilco.forked.ForkedCall`)
    while the warm start runs here, with the same result as one after the other.

    :param minimise: ``minimise(iterations)`` optimises ``params`` in place and returns
        :func:`minimise_lbfgs`'s dict.
    :param params: the parameters (restored in place when a restart does worse).
    :param reinitialise: draws fresh parameters in place.
    :param restarts: fresh initialisations to try.
    :param iterations: the iterations of a full optimisation.
    :param screen_iterations: iterations of each fresh start's screening (fewer than
        ``iterations``), or None: each fresh start is optimised in full.
    :param forked_minimise: the ``minimise`` of the fresh starts in a forked child (one that
        reports no progress), or None: they run here after the warm start.
    :return: the best result, with ``nonfinite`` summed over all runs, ``seconds`` the
        wall time of the whole (the sum of the runs' when they run one after the other) and
        (with restarts) ``restart_losses``: the best loss of each run, the first one's first
        (with screening, the screened loss of each fresh start but the continued one's, which
        is its final loss), with screening ``screened_losses``: each fresh start's loss
        after its screening, and with ``forked_minimise`` ``branch_seconds``: the seconds of
        the warm start and of the fresh starts.
    """
    if restarts < 1:
        return minimise(iterations)
    start = time.perf_counter()
    warm = [p.detach().clone() for p in params]
    starts = []
    for _ in range(restarts):
        reinitialise()
        starts.append([p.detach().clone() for p in params])
    _assign(params, warm)

    def fresh_branch(run: Callable[[int], dict[str, Any]]) -> dict[str, Any]:
        return _fresh_starts(run, params, starts, iterations, screen_iterations)

    forked = None if forked_minimise is None else ForkedCall(lambda: fresh_branch(forked_minimise))
    try:
        result = minimise(iterations)
        warm = [p.detach().clone() for p in params]
        fresh = fresh_branch(minimise) if forked is None else forked.result()
    finally:
        if forked is not None:
            forked.cancel()
    other, other_params = fresh["result"], fresh["params"]
    if other["best_loss"] < result["best_loss"]:
        best = other
        _assign(params, other_params)
    else:
        best = result
        _assign(params, warm)
    best = {
        **best,
        "nonfinite": result["nonfinite"] + fresh["nonfinite"],
        "restart_losses": [result["best_loss"], *fresh["losses"]],
    }
    if forked is None:
        best["seconds"] = result["seconds"] + fresh["seconds"]
    else:
        best["seconds"] = time.perf_counter() - start
        best["branch_seconds"] = [result["seconds"], fresh["seconds"]]
    if fresh["screened"] is not None:
        best["screened_losses"] = fresh["screened"]
    return best


def _fresh_starts(
    minimise: Callable[[int], dict[str, Any]],
    params: Sequence[torch.Tensor],
    starts: Sequence[Sequence[torch.Tensor]],
    iterations: int,
    screen_iterations: int | None,
) -> dict[str, Any]:
    """The fresh starts' part of :func:`minimise_with_restarts`: the best of them (screened
    and continued, or each in full), as ``result`` and ``params``, with every start's loss,
    the screened losses, the seconds and the non-finite count of all their runs."""
    seconds, nonfinite = 0.0, 0
    fresh: list[tuple[dict[str, Any], list[torch.Tensor]]] = []
    for values in starts:
        _assign(params, values)
        other = minimise(iterations if screen_iterations is None else screen_iterations)
        seconds, nonfinite = seconds + other["seconds"], nonfinite + other["nonfinite"]
        fresh.append((other, [p.detach().clone() for p in params]))
    losses = [run["best_loss"] for run, _ in fresh]
    best = min(range(len(fresh)), key=lambda i: losses[i])
    other, other_params = fresh[best]
    screened = None
    if screen_iterations is not None:
        screened = list(losses)
        _assign(params, other_params)
        more = minimise(iterations - screen_iterations)
        seconds, nonfinite = seconds + more["seconds"], nonfinite + more["nonfinite"]
        other = {**more, "losses": other["losses"] + more["losses"]}
        losses[best] = other["best_loss"]
        other_params = [p.detach().clone() for p in params]
    return {
        "result": other,
        "params": other_params,
        "losses": losses,
        "screened": screened,
        "seconds": seconds,
        "nonfinite": nonfinite,
    }


def _assign(params: Sequence[torch.Tensor], values: Sequence[torch.Tensor]) -> None:
    with torch.no_grad():
        for p, v in zip(params, values, strict=True):
            p.copy_(v)
