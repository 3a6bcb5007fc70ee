"""The windows of transitions of a batch of independent episodes, and their refits: the state
and bookkeeping of :class:`~pi_pilco.GPContextEstimator` (its arithmetic is
:class:`~pi_pilco.pi_likelihood.PiTransitionLikelihood`).

Each episode keeps ``window + 1`` slots: the kept transitions and one for the next. An
arriving transition is written to the free slot and the episode refitted, unless the
estimate has converged and the transition is less informative than every kept one: it would
be the one dropped, so the window, and the posterior, stay as they are.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from pi_pilco.pi_likelihood import PiTransitionLikelihood

__all__ = ["CHUNK", "CONVERGED", "ContextBatch", "chunked", "enter", "refit"]

DTYPE = torch.float64
#: episodes refitted together (bounds the memory of the ``(E, rows, n)`` kernels)
CHUNK = 256
#: an estimate has converged when its last refit moved no log parameter by more than this
CONVERGED = 1e-3


@dataclass
class ContextBatch:
    """The estimation state of ``B`` independent episodes (:meth:`GPContextEstimator.start`).

    Each episode keeps ``window + 1`` transition slots: the kept transitions and one for the
    next. All tensors are float64 except the counters.
    """

    x: torch.Tensor  #: natural GP inputs ``[obs, action]`` ``(B, W + 1, D)``
    delta: torch.Tensor  #: natural state increments ``(B, W + 1, E)``
    #: GP variance (noise included) at the estimate when each slot was written ``(B, W + 1, E)``
    gp_var: torch.Tensor
    mask: torch.Tensor  #: 1.0 where a slot holds a kept transition ``(B, W + 1)``
    age: torch.Tensor  #: when each slot was written (update count) ``(B, W + 1)``
    free: torch.Tensor  #: the slot the next transition goes to ``(B,)``, int64
    params: torch.Tensor  #: log estimated context variables, then log model error ``(B, P)``
    prior: np.ndarray  #: every context variable of the prior, natural units ``(B, K)``
    log_prior: torch.Tensor  #: its log ``(B, K)``
    low: torch.Tensor  #: log lower bounds of the estimated variables ``(B, d)``
    high: torch.Tensor  #: log upper bounds ``(B, d)``
    transitions: torch.Tensor  #: transitions taken in ``(B,)``, int64
    skipped: torch.Tensor  #: non-finite transitions skipped ``(B,)``, int64
    clipped: torch.Tensor  #: whether the estimate was clipped at the last update ``(B,)``
    #: each slot's Fisher information about the context at the last refit ``(B, W + 1)``
    information: torch.Tensor
    refits: torch.Tensor  #: refits done ``(B,)``, int64
    #: the largest change of a log parameter at the last refit ``(B,)`` (inf before the first)
    last_move: torch.Tensor
    updates: int = 0

    @property
    def size(self) -> int:
        """Number of episodes."""
        return int(self.params.shape[0])


def chunked(
    fn: Callable[[torch.Tensor], torch.Tensor], rows: torch.Tensor, width: tuple[int, ...] = ()
) -> torch.Tensor:
    """``fn`` over ``rows`` in chunks (the kernels' memory), concatenated; ``width``: the
    shape of one row's result (for no rows)."""
    if not rows.numel():
        return torch.zeros((0, *width), dtype=DTYPE)
    return torch.cat([fn(rows[i : i + CHUNK]) for i in range(0, rows.numel(), CHUNK)])


def enter(
    likelihood: PiTransitionLikelihood,
    batch: ContextBatch,
    x_new: torch.Tensor,
    delta_new: torch.Tensor,
    valid_t: torch.Tensor,
    window: int,
    frozen_variance: bool,
    lazy: bool,
) -> torch.Tensor:
    """Write each episode's arriving transition to its free slot, unless (``lazy``) its
    estimate has converged and the transition is less informative than every kept one; count
    the transitions taken in and the non-finite ones skipped.

    :param likelihood: the estimator's Π-GP likelihood.
    :param batch: updated in place.
    :param x_new: natural GP inputs ``(B, D)``.
    :param delta_new: natural state increments ``(B, E)``.
    :param valid_t: rows whose transition is finite ``(B,)``.
    :param window: transitions kept per episode.
    :param frozen_variance: compute (and keep) each arriving transition's GP variance.
    :param lazy: skip the uninformative transitions of converged episodes.
    :return: the episodes whose window changed.
    """
    take = valid_t.clone()
    settled = torch.zeros_like(take)
    least = torch.zeros(batch.size, dtype=DTYPE)
    if lazy:
        kept = batch.mask > 0
        least = torch.where(kept, batch.information, math.inf).amin(1)
        settled = (kept.sum(1) >= window) & (batch.last_move <= CONVERGED) & take
        if frozen_variance:  # a bound from the GP mean decides most without variances
            rows = torch.nonzero(settled)[:, 0]
            bound = chunked(
                lambda c: likelihood.information_bound(
                    batch.params[c], x_new[c, None], delta_new[c, None], batch.log_prior[c]
                )[:, 0],
                rows,
            )
            take[rows[bound < least[rows]]] = False
    rows = torch.nonzero(take)[:, 0]
    new_var = None  # (B, E), set on the rows still taking their transition
    if frozen_variance:

        def variance(c: torch.Tensor) -> torch.Tensor:
            return likelihood.gp_variance(batch.params[c], x_new[c, None], batch.log_prior[c])[:, 0]

        new_var = torch.zeros(batch.size, likelihood.log_error0.shape[0], dtype=DTYPE)
        new_var[rows] = chunked(variance, rows, (new_var.shape[1],))
    if lazy:
        # the exact information of the rest; a transition below every kept one would be
        # the one dropped: the window, and so the posterior, stay as they are
        def information(c: torch.Tensor) -> torch.Tensor:
            frozen = None if new_var is None else new_var[c, None]
            one = torch.ones(c.numel(), 1, dtype=DTYPE)
            return likelihood.data_score(
                batch.params[c], x_new[c, None], delta_new[c, None], one, batch.log_prior[c], frozen
            )[3][:, 0]

        undecided = rows[settled[rows]]
        take[undecided[chunked(information, undecided) < least[undecided]]] = False
        rows = torch.nonzero(take)[:, 0]
    free = batch.free[rows]
    batch.x[rows, free] = x_new[rows]
    batch.delta[rows, free] = delta_new[rows]
    if new_var is not None:
        batch.gp_var[rows, free] = new_var[rows]
    batch.mask[rows, free] = 1.0
    batch.age[rows, free] = float(batch.updates)
    batch.transitions[valid_t] += 1
    batch.skipped[~valid_t] += 1
    return rows


def refit(
    likelihood: PiTransitionLikelihood,
    batch: ContextBatch,
    rows: torch.Tensor,
    iterations: int,
    frozen_variance: bool,
    keep: str,
    n_estimated: int,
) -> None:
    """Fisher steps for the episodes ``rows`` (clipped to their bounds), then each one's
    next slot: an empty one, else the one to drop (the least informative with
    ``keep="informative"``, else the oldest).

    :param likelihood: the estimator's Π-GP likelihood.
    :param batch: updated in place.
    :param rows: the episodes to refit.
    :param iterations: Fisher steps.
    :param frozen_variance: use the frozen GP variances of the slots.
    :param keep: ``"informative"`` or ``"recent"``.
    :param n_estimated: the estimated variables, the first parameters.
    """
    # episodes are independent: chunks bound the memory of the (E, rows, n) kernels
    results = []
    for i in range(0, rows.numel(), CHUNK):
        c = rows[i : i + CHUNK]
        mask = batch.mask[c]
        # the kept slots first, in slot order: while windows fill, most slots are empty
        used = max(int(mask.sum(1).max()), 1)
        order = torch.argsort(mask, dim=1, descending=True, stable=True)[:, :used]

        def kept(t: torch.Tensor, order: torch.Tensor = order) -> torch.Tensor:
            return t.gather(1, order[..., None].expand(-1, -1, t.shape[-1]))

        params, information = likelihood.fisher_steps(
            batch.params[c],
            kept(batch.x[c]),
            kept(batch.delta[c]),
            mask.gather(1, order),
            batch.log_prior[c],
            iterations,
            kept(batch.gp_var[c]) if frozen_variance else None,
        )
        slots = torch.zeros_like(mask).scatter_(1, order, information)
        results.append((params, slots))
    params = torch.cat([r[0] for r in results])
    information = torch.cat([r[1] for r in results])
    d = n_estimated
    theta = params[:, :d]
    clipped = torch.minimum(torch.maximum(theta, batch.low[rows]), batch.high[rows])
    batch.clipped[rows] = (clipped != theta).any(1)
    params = torch.cat([clipped, params[:, d:]], 1)
    batch.last_move[rows] = (params - batch.params[rows]).abs().amax(1)
    batch.params[rows] = params
    batch.information[rows] = information
    batch.refits[rows] += 1
    # the next slot: an empty one, else the one to drop
    mask = batch.mask[rows]
    empty = mask == 0
    score = information if keep == "informative" else batch.age[rows]
    score = torch.where(empty, torch.full_like(score, -math.inf), score)
    free = torch.argmin(score, 1)
    full = ~empty.any(1)
    mask[full, free[full]] = 0.0
    batch.mask[rows] = mask
    batch.free[rows] = free
