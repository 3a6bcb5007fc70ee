"""Progress of PiPILCO's long steps (GP fit, policy optimisation) in SB3's progress bar and, at
``verbose >= 1``, as log lines.

A policy optimisation takes minutes while the env-step progress bar stands still: the bar's
description shows the evaluation count and the current predicted return instead, and with
``verbose >= 1`` a line is logged every :data:`LOG_EVERY_S` seconds.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ProgressBarCallback
from stable_baselines3.common.logger import Logger

__all__ = ["LOG_EVERY_S", "Progress", "progress_bars"]

#: seconds between two progress lines of one policy optimisation at ``verbose >= 1``
LOG_EVERY_S = 10.0


def progress_bars(callback: BaseCallback | None) -> list[Any]:
    """The tqdm bars of the :class:`ProgressBarCallback` s in ``callback`` (nested lists
    included), once training started (SB3 makes the bar in ``on_training_start``)."""

    def walk(cb: BaseCallback) -> Iterator[BaseCallback]:
        yield cb
        if isinstance(cb, CallbackList):
            for inner in cb.callbacks:
                yield from walk(inner)

    if callback is None:
        return []
    bars = (
        getattr(cb, "pbar", None) for cb in walk(callback) if isinstance(cb, ProgressBarCallback)
    )
    return [bar for bar in bars if bar is not None]


class Progress:
    """Reports one PILCO iteration's long steps to the progress bars and the logger.

    :param bars: tqdm bars (:func:`progress_bars`); their description is set.
    :param logger: SB3 logger for the lines at ``verbose >= 1``.
    :param verbose: the model's verbosity.
    :param horizon: model steps of the predicted return (the return is ``horizon - loss``).
    """

    def __init__(self, bars: list[Any], logger: Logger, verbose: int, horizon: int) -> None:
        self.bars = bars
        self.logger = logger
        self.verbose = verbose
        self.horizon = horizon
        self.label = ""
        self.max_evaluations = 0
        self._last_log = 0.0

    def show(self, text: str) -> None:
        """Set the bars' description (shown left of the bar by tqdm and rich)."""
        for bar in self.bars:
            bar.set_description(text, refresh=True)

    def start_optimisation(self, label: str, max_evaluations: int) -> None:
        """A policy optimisation (``label``, e.g. ``"policy 1/2"``) begins."""
        self.label, self.max_evaluations = label, max_evaluations
        self._last_log = time.monotonic()
        self.show(f"optimising {label}: evaluation 0/{max_evaluations}")

    def evaluation(self, evaluations: int, loss: float, best_loss: float) -> None:
        """One objective evaluation; the signature of ``minimise_lbfgs``'s ``on_evaluation``."""
        text = (
            f"optimising {self.label}: evaluation {evaluations}/{self.max_evaluations}, "
            f"predicted return {self.horizon - loss:.2f} (best {self.horizon - best_loss:.2f})"
        )
        self.show(text)
        now = time.monotonic()
        if self.verbose >= 1 and now - self._last_log >= LOG_EVERY_S:
            self._last_log = now
            self.logger.log(f"PiPILCO: {text}")
