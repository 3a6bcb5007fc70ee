"""PILCO's success at the training context on initial states it never stopped on.

PILCO's training stops once strict success at the nominal context reaches 0.9 on the
study's own evaluation states (seed 12345), so the study's R(c_train) and "solved at
c_train" are in-sample for those 100 initial states (docs/benchmarks.md). This evaluates
every PILCO cell of a study folder at the nominal context on 100 other initial states
(seed 2024, otherwise the study's protocol: 200 steps of 0.05 s, the same start noise),
writes ``heldout_c_train.json`` into the folder (or into ``--out``) and prints the per-seed
training table (episodes, seconds of interaction, wall time, in-sample and held-out strict
success) as Markdown. From the repository root::

    python benchmarks/experiments/heldout_c_train.py benchmarks/results/paper
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.evaluation import evaluate
from benchmarks.sweep import Cell, load_cell_policy

HELDOUT_SEED = 2024


def heldout_rows(root: Path) -> list[dict[str, object]]:
    """One row per trained PILCO cell of ``root``."""
    ev = json.loads((root / "study.json").read_text())["eval"]
    rows = []
    for folder in sorted((root / "cells").glob("*-pilco-*")):
        if not (folder / "model.zip").exists() or not (folder / "train.json").exists():
            continue  # not trained (yet)
        record = json.loads((folder / "train.json").read_text())
        cell = Cell(folder.name.split("-")[0], "pilco", record["variant"], record["seed"])
        policy, transform, interval = load_cell_policy(cell, folder)
        res = evaluate(
            policy,
            cell.env_id,
            [{}],  # the nominal context
            n_episodes=ev["n_episodes"],
            seed=HELDOUT_SEED,
            steps=ev["steps"],
            control_interval=interval,
            transform=transform,
        )
        rows.append(
            {
                "cell": folder.name,
                "solved": record["solved"],
                "episodes": record["episodes"],
                "interaction_seconds": record["interaction_seconds"],
                "train_wall_seconds": round(record["train_wall_seconds"], 1),
                "in_sample_strict": record["final_success_strict"],
                "heldout_strict": float(res.success_strict.mean()),
                "heldout_mean_return": float(res.returns.mean()),
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="study folder (holds study.json and cells/)")
    parser.add_argument(
        "--out", type=Path, help="folder of heldout_c_train.json (default: the study folder)"
    )
    args = parser.parse_args()
    root = args.root
    out = root if args.out is None else args.out
    rows = heldout_rows(root)
    print(
        "| cell | solved | episodes | interaction s | wall s | strict (stop states) "
        "| strict (held out) |\n|---|---|---|---|---|---|---|"
    )
    for r in rows:
        print(
            f"| {r['cell']} | {r['solved']} | {r['episodes']} | {r['interaction_seconds']:g} | "
            f"{r['train_wall_seconds']:.0f} | {r['in_sample_strict']:.2f} | "
            f"{r['heldout_strict']:.2f} |"
        )
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(
        out / "heldout_c_train.json",
        {
            "command": command_line(),
            "machine": machine(),
            "about": __doc__.splitlines()[0],
            "heldout_seed": HELDOUT_SEED,
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
