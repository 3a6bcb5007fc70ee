"""Generalisation metrics of the protocol (docs/benchmarks.md): gap, controllable area
S(τ), bootstrap intervals."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "bootstrap_ci",
    "controllable_area",
    "controllable_area_curve",
    "generalisation_gap",
]


def generalisation_gap(returns: np.ndarray, train_return: float) -> np.ndarray:
    """``R(c_train) - R(c)`` for every context.

    :param returns: mean return per context (any shape).
    :param train_return: mean return at the training context.
    """
    return train_return - np.asarray(returns, dtype=np.float64)


def controllable_area(returns: np.ndarray, train_return: float, tau: float) -> float:
    """Fraction of the (uniform) context grid where ``R(c) >= τ R(c_train)``.

    The grid is a uniform discretisation of the context box, so this fraction is the
    controllable area of the paper's eq. (control_surface_int) normalised by the box's area.

    :param returns: mean return per context on the grid (any shape).
    :param train_return: mean return at the training context.
    :param tau: performance fraction in [0, 1].
    """
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau must be in [0, 1], got {tau}")
    r = np.asarray(returns, dtype=np.float64)
    return float(np.mean(r >= tau * train_return))


def controllable_area_curve(
    returns: np.ndarray, train_return: float, taus: Sequence[float] | np.ndarray
) -> np.ndarray:
    """S(τ) for each τ (non-increasing in τ)."""
    return np.array([controllable_area(returns, train_return, t) for t in taus])


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    confidence: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Mean over training seeds and its percentile-bootstrap confidence interval.

    Not ``scipy.stats.bootstrap(method="percentile")``, although that draws the very same
    resamples from the same Generator (``rng.integers(0, n, (n_resamples, n))``): it takes
    the upper percentile at ``100 * (1 - alpha)``, whose rounding moves some bounds by one
    unit in the last place (0.515325561042142 becomes 0.5153255610421419), so the committed
    ``metrics.json`` would change; scipy also refuses a single value, which the report
    passes for one-seed rows. ``tests/test_metrics.py`` checks both agree to 1e-12.

    :param values: one value per training seed.
    :param confidence: coverage of the interval.
    :param n_resamples: bootstrap resamples.
    :param seed: seed of the resampling.
    :return: ``(mean, low, high)``; with one value the interval is that value.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_resamples, x.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return mean, float(low), float(high)
