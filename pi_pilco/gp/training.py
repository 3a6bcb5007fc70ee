"""Training of the GPyTorch model's hyperparameters: L-BFGS (or Adam) on a loss, keeping the
best iterate and restarting from it after a failed loss evaluation."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Literal

import gpytorch
import torch
from torch import Tensor

from pi_pilco.gp.gpytorch_model import BatchGP, linalg_settings
from pi_pilco.gp.posterior import GPFitError

__all__ = ["train"]

logger = logging.getLogger(__name__)


def train(
    model: BatchGP,
    loss_fn: Callable[[], Tensor],
    iterations: int,
    step: float,
    optimizer: Literal["adam", "lbfgs"] | str,
    restarts: int,
    losses: list[float],
) -> None:
    """Minimise ``loss_fn()`` over the trainable parameters of ``model``; on return the model
    holds the best iterate seen.

    A loss evaluation that fails (non-finite, or GPyTorch's NotPSDError) restarts the optimiser
    from the best iterate with a quarter of the step and half the iterations, at most
    ``restarts`` times.

    :param model: the GPyTorch model in train mode.
    :param loss_fn: the loss at the current parameters.
    :param iterations: L-BFGS iterations or Adam steps.
    :param step: the optimiser's learning rate.
    :param optimizer: ``"lbfgs"`` or ``"adam"``.
    :param restarts: restarts after a failed evaluation.
    :param losses: every finite loss evaluation is appended to it.
    :raises GPFitError: if training fails before a single finite loss evaluation.
    """
    n = model.train_targets.shape[-1]
    params = [p for p in model.parameters() if p.requires_grad]
    best: tuple[float, dict[str, Tensor]] = (math.inf, {})

    def closure() -> Tensor:
        nonlocal best
        opt.zero_grad()
        loss = loss_fn()
        val = float(loss.detach())
        if not math.isfinite(val):
            raise GPFitError(f"non-finite loss at evaluation {len(losses)}")
        losses.append(val)
        if val < best[0]:  # keep the best iterate: Adam may end on an uphill step
            best = (val, {k: v.detach().clone() for k, v in model.state_dict().items()})
        loss.backward()
        return loss

    opt: torch.optim.Optimizer
    # Jitter only on failure, 1e-9 .. 1e-4 of the (unit) standardised target scale.
    jitter = gpytorch.settings.cholesky_jitter(double_value=1e-9)
    with linalg_settings(), jitter, gpytorch.settings.cholesky_max_tries(6):
        budget = iterations
        for attempt in range(restarts + 1):
            try:
                if optimizer == "adam":
                    opt = torch.optim.Adam(params, lr=step)
                    for _ in range(budget):
                        opt.step(closure)
                elif budget > 0:
                    opt = torch.optim.LBFGS(
                        params, lr=step, max_iter=budget, line_search_fn="strong_wolfe"
                    )
                    opt.step(closure)
                break
            except RuntimeError as err:
                # GPyTorch raises NotPSDError (a RuntimeError) when its own jitter is not
                # enough; a line search that overshoots to huge hyperparameters gives NaN
                # kernel entries. Go on from the best iterate with a shorter step.
                if not best[1]:
                    raise GPFitError(f"GP training failed (n={n}): {err}") from err
                model.load_state_dict(best[1])
                step, budget = step / 4, budget // 2
                if attempt == restarts or budget == 0:
                    logger.warning("GP training stopped early (n=%d): %s", n, err)
                    break
                logger.info("GP training restarted from its best iterate (n=%d): %s", n, err)
        if best[1]:
            model.load_state_dict(best[1])
