"""Breakdowns of the PILCO cells' grids quoted in docs/reproducing.md (``--algo`` another
algorithm's).

Per variant: mean strict success over the 11 × 11 grid where m·l ≤ m₀·l₀ and where m·l >
m₀·l₀ (the actuator boundary of the pendulum); the grid's mean strict success per length
multiplier (over masses and seeds) and per mass multiplier (over lengths and seeds); and the
mean over seeds of the strict success along each 1-D sweep (length alone, mass alone).

    python benchmarks/experiments/pilco_breakdown.py benchmarks/results/paper_rerun
    python benchmarks/experiments/pilco_breakdown.py benchmarks/results/paper_rerun --algo sac

It prints them; ``--out DIR`` also writes them to ``DIR/pilco_breakdown.txt``.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.report import load_cells, nominal_index, success_rates

RESULTS = Path(__file__).resolve().parents[1] / "results"


def breakdown(root: Path, algo: str = "pilco", solved: bool = False) -> list[str]:
    """The breakdown lines of the ``algo`` cells of the study folder ``root``, with strict
    success recomputed from the evaluation files' final states as the report does.

    :param solved: keep only the seeds that solved the training context (strict success
        ≥ 0.9 at the grid's nominal cell, the report's "solved at c_train").
    """
    lines: list[str] = []
    grid: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    sweeps: dict[tuple[str, str, str], list[list[float]]] = defaultdict(list)
    axes: dict[tuple[str, str, str], list[float]] = {}
    marginals: dict[tuple[str, str], list[np.ndarray]] = defaultdict(list)
    for (system, cell_algo, variant), seeds in sorted(load_cells(root).items()):
        if cell_algo != algo:
            continue
        for _seed, record in sorted(seeds.items()):
            ml = record["mass_length"]
            strict = success_rates(ml)[0]
            if solved and strict[nominal_index(ml)] < 0.9:
                continue
            inside: list[float] = []
            outside: list[float] = []
            for rate, a_m, a_l in zip(
                strict, ml["mass_multipliers"], ml["length_multipliers"], strict=True
            ):
                (inside if a_m * a_l <= 1.0 + 1e-9 else outside).append(float(rate))
            grid[system, variant].append((float(np.mean(inside)), float(np.mean(outside))))
            shape = tuple(ml["shape"])  # rows: mass multipliers, columns: length multipliers
            marginals[system, variant].append(strict.reshape(shape))
            axes[system, variant, "grid_mass"] = sorted(set(ml["mass_multipliers"]))
            axes[system, variant, "grid_length"] = sorted(set(ml["length_multipliers"]))
            for sweep in ("mass", "length"):
                data = record[sweep]
                key = system, variant, sweep
                sweeps[key].append(list(success_rates(data)[0]))
                axes[key] = data[f"{sweep}_multipliers"]
    for (system, variant), values in sorted(grid.items()):
        v = np.asarray(values)
        lines.append(
            f"{system} {variant}: strict, m·l <= m0·l0: {v[:, 0].mean():.2f}; "
            f"m·l > m0·l0: {v[:, 1].mean():.2f}  ({len(v)} seeds)"
        )
    for (system, variant), maps in sorted(marginals.items()):
        mean = np.mean(maps, axis=0)
        for name, axis, values in (
            ("length", "grid_length", mean.mean(0)),
            ("mass", "grid_mass", mean.mean(1)),
        ):
            pairs = " ".join(
                f"{a:.2f}:{s:.2f}" for a, s in zip(axes[system, variant, axis], values, strict=True)
            )
            lines.append(f"{system} {variant} grid, mean strict per {name} multiplier: {pairs}")
    for (system, variant, sweep), runs in sorted(sweeps.items()):
        per_point = np.asarray(runs).mean(0)
        pairs = " ".join(
            f"{a:.2f}:{s:.2f}" for a, s in zip(axes[system, variant, sweep], per_point, strict=True)
        )
        lines.append(f"{system} {variant} {sweep} sweep, mean strict over seeds: {pairs}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "root",
        type=Path,
        nargs="?",
        default=RESULTS / "paper_rerun",
        help="study folder (holds cells/); default: the committed study",
    )
    parser.add_argument("--algo", default="pilco", help="the algorithm whose cells (default pilco)")
    parser.add_argument(
        "--solved", action="store_true", help="only the seeds that solved the training context"
    )
    parser.add_argument("--out", type=Path, help="also write pilco_breakdown.txt into this folder")
    args = parser.parse_args()
    lines = breakdown(args.root, args.algo, args.solved)
    print("\n".join(lines))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "pilco_breakdown.txt").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
