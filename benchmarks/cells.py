"""The cells of a study (algorithm × system × variant × seed) and each cell's config."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.registry import SYSTEMS, ConfigError, algo_config

__all__ = ["Cell", "cell_config", "cell_done", "cells_of", "estimated_grids"]


@dataclass(frozen=True, order=True)
class Cell:
    """One training run of the study and its evaluations."""

    system: str
    algo: str
    variant: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.system}-{self.algo}-{self.variant}-seed{self.seed}"

    @property
    def env_id(self) -> str:
        return SYSTEMS[self.system]

    @classmethod
    def from_key(cls, key: str) -> Cell:
        """The cell of a key such as ``cartpole-pilco-pi-seed3`` (see :attr:`key`).

        :raises ConfigError: for a key of another form or an unknown system.
        """
        parts = key.split("-")
        if len(parts) != 4 or not parts[3].startswith("seed") or not parts[3][4:].isdigit():
            raise ConfigError(
                f"cell key {key!r} is not of the form <system>-<algo>-<variant>-seed<n>"
            )
        if parts[0] not in SYSTEMS:
            raise ConfigError(
                f"cell key {key!r}: unknown system {parts[0]!r}; one of {sorted(SYSTEMS)}"
            )
        return cls(parts[0], parts[1], parts[2], int(parts[3][4:]))


def cells_of(study: dict[str, Any], only: dict[str, str] | None = None) -> list[Cell]:
    """All cells of a study config, in a deterministic order (seed-major, so that an
    interrupted study has whole seeds of every algorithm).

    :param study: the study config.
    :param only: keep the cells whose fields equal these (``{"algo": "pilco"}``).
    """
    cells = []
    for system in study["systems"]:
        for algo, spec in study["algos"].items():
            for seed in spec["seeds"]:
                for variant in spec["variants"]:
                    cells.append(Cell(system, algo, variant, int(seed)))
    for key, value in (only or {}).items():
        if key not in ("system", "algo", "variant", "seed"):
            raise ConfigError(f"--only takes system, algo, variant or seed; got {key!r}")
        cells = [c for c in cells if str(getattr(c, key)) == value]
    return sorted(cells, key=lambda c: (c.seed, c.system, c.algo, c.variant))


def cell_config(cell: Cell, study: dict[str, Any]) -> dict[str, Any]:
    """The algorithm config of a cell with the study's overrides."""
    override = (study.get("overrides") or {}).get(cell.algo, {}).get(cell.system, {})
    cfg = algo_config(cell.algo, cell.system, override)
    if cell.algo == "pilco":
        seed = (override.get("eval") or {}).get("seed", study["eval"]["seed"])
        if seed != study["eval"]["seed"]:
            # it would be replaced below without a word: the evaluation is the study's
            raise ConfigError(
                f"{cell.key}: eval.seed={seed!r} differs from the study's evaluation seed "
                f"({study['eval']['seed']}), which every cell's evaluation uses; to draw the "
                "stopping test's start states apart from the evaluation's, set train.stop_seed"
            )
        # without train.stop_seed, the stopping test uses the study's evaluation seed
        cfg["eval"] = {**cfg["eval"], "seed": study["eval"]["seed"]}
    return cfg


def cell_grids(cell: Cell, study: dict[str, Any]) -> list[str]:
    """The study's grids that exist for the cell's env (a fixed pole radius: the cart-pole
    only)."""
    from benchmarks.grids import grid_applies

    return [g for g in study["eval"]["grids"] if grid_applies(cell.env_id, g)]


def estimated_grids(cell: Cell, study: dict[str, Any]) -> list[str]:
    """The grids on which the study also evaluates this cell with the context estimated online
    (its ``eval.estimated_context``: every grid when true, or those it lists for the cell's
    system; Π cells only)."""
    which = study["eval"].get("estimated_context", False)
    if cell.variant != "pi" or not which:
        return []
    grids = cell_grids(cell, study)
    if which is True:
        return grids
    return [g for g in grids if g in which.get(cell.system, [])]


def cell_done(cell: Cell, study: dict[str, Any], root: Path) -> bool:
    """Whether a cell is trained and evaluated on every grid of the study (a Π cell also with
    the estimated context, when the study asks for it)."""
    folder = root / "cells" / cell.key
    grids = cell_grids(cell, study)
    names = ["train.json"] + [f"eval_{g}.json" for g in grids]
    names += [f"estimated_{g}.json" for g in estimated_grids(cell, study)]
    return all((folder / n).exists() for n in names)
