"""Context grids of the protocol (docs/benchmarks.md, "Protocol"): c = a ⊙ c₀ with
multipliers of the pole's mass and length, on a 2-D grid and 1-D sweeps."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from benchmarks.registry import POLE_KEYS
from benchmarks.simulators import SIMULATORS

__all__ = [
    "GRIDS",
    "GRID_BOX",
    "GRID_ENV_OPTIONS",
    "POLE_KEYS",
    "Grid",
    "grid_applies",
    "make_grid",
]

#: the multipliers' range of every grid (and of the ``dr`` baseline's context box)
GRID_BOX = (0.5, 1.5)


@dataclass(frozen=True)
class Grid:
    """A set of contexts with the multipliers that made them.

    :param name: ``mass_length`` (2-D), ``length`` or ``mass`` (1-D sweeps).
    :param mass_multipliers: multiplier of the pole mass per context.
    :param length_multipliers: multiplier of the pole length per context.
    :param contexts: full contexts in natural units.
    :param shape: ``(n_mass, n_length)`` for the 2-D grid, ``(n,)`` for sweeps.
    :param env_options: keyword arguments of the env other than the context (e.g. a fixed
        pole radius).
    """

    name: str
    mass_multipliers: np.ndarray
    length_multipliers: np.ndarray
    contexts: list[dict[str, float]]
    shape: tuple[int, ...]
    env_options: dict[str, Any] = field(default_factory=dict)


#: grid name -> (number of points per axis, axes)
GRIDS: dict[str, tuple[int, tuple[str, ...]]] = {
    "mass_length": (11, ("mass", "length")),
    "length": (21, ("length",)),
    "mass": (21, ("mass",)),
    # the length sweep with the cart-pole's pole radius held at its nominal 0.045 m instead of
    # scaled with the length: realworldrl_suite's convention, a robustness check of Π-PILCO
    "length_fixed_radius": (21, ("length",)),
}
#: grids that set env options, and the envs they apply to (a grid not listed applies to all)
GRID_ENV_OPTIONS: dict[str, dict[str, dict[str, Any]]] = {
    "length_fixed_radius": {"pi_mdp/CartpoleSwingup-v0": {"pole_radius": 0.045}},
}


def grid_applies(env_id: str, name: str) -> bool:
    """Whether the grid ``name`` exists for ``env_id`` (a fixed pole radius: the cart-pole
    only)."""
    return name not in GRID_ENV_OPTIONS or env_id in GRID_ENV_OPTIONS[name]


def make_grid(
    env_id: str,
    name: str,
    low: float = GRID_BOX[0],
    high: float = GRID_BOX[1],
    points: int | None = None,
) -> Grid:
    """Contexts of one grid for one env.

    :param env_id: a contextual env id.
    :param name: ``mass_length``, ``length`` or ``mass``.
    :param low: smallest multiplier.
    :param high: largest multiplier.
    :param points: points per axis (default: 11 for the 2-D grid, 21 for sweeps).
    :raises ValueError: for unknown names or a box outside the env's valid context range.
    """
    if env_id not in POLE_KEYS:
        raise ValueError(f"no context grid for env {env_id!r}; known: {sorted(POLE_KEYS)}")
    if name not in GRIDS:
        raise ValueError(f"unknown grid {name!r}; choose from {sorted(GRIDS)}")
    if not grid_applies(env_id, name):
        raise ValueError(
            f"grid {name!r} applies to {sorted(GRID_ENV_OPTIONS[name])} only, not {env_id}"
        )
    if not 0 < low <= high:
        raise ValueError(f"grid multipliers must satisfy 0 < low <= high, got {low}, {high}")
    n_default, axes = GRIDS[name]
    n = points or n_default
    env_class = SIMULATORS[env_id].env_class
    nominal = dict(env_class.nominal_context)
    mass_key, length_key = POLE_KEYS[env_id]
    for key in (mass_key, length_key):
        lo, hi = env_class.context_range[key]
        if not (lo <= low * nominal[key] and high * nominal[key] <= hi):
            raise ValueError(
                f"grid [{low}, {high}] x {key}={nominal[key]} leaves the env's valid range "
                f"[{lo}, {hi}]"
            )
    values = np.linspace(low, high, n)
    if axes == ("mass", "length"):
        mass_mult, length_mult = (a.ravel() for a in np.meshgrid(values, values, indexing="ij"))
        shape: tuple[int, ...] = (n, n)
    elif axes == ("length",):
        mass_mult, length_mult, shape = np.ones(n), values, (n,)
    else:
        mass_mult, length_mult, shape = values, np.ones(n), (n,)
    contexts = [
        {**nominal, mass_key: nominal[mass_key] * a, length_key: nominal[length_key] * b}
        for a, b in zip(mass_mult, length_mult, strict=True)
    ]
    options = dict(GRID_ENV_OPTIONS.get(name, {}).get(env_id, {}))
    return Grid(name, mass_mult, length_mult, contexts, shape, options)
