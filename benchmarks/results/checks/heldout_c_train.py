"""PILCO's success at the training context on initial states it never stopped on.

PILCO's training stops once strict success at the nominal context reaches 0.9 on the
study's own evaluation states (seed 12345), so the study's R(c_train) and "solved at
c_train" are in-sample for those 100 initial states (docs/benchmarks.md). This evaluates
every PILCO cell of ``benchmarks/results/paper`` at the nominal context on 100 other initial
states (seed 2024, otherwise the study's protocol: 200 steps of 0.05 s, the same start
noise) and writes ``heldout_c_train.json`` beside this script. From the repository root::

    python benchmarks/results/checks/heldout_c_train.py
"""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.evaluation import evaluate
from benchmarks.sweep import Cell, load_cell_policy

ROOT = Path(__file__).resolve().parents[1] / "paper"
OUT = Path(__file__).with_name("heldout_c_train.json")
HELDOUT_SEED = 2024


def main() -> None:
    study = json.loads((ROOT / "study.json").read_text())
    ev = study["eval"]
    rows = []
    for folder in sorted((ROOT / "cells").glob("*-pilco-*")):
        record = json.loads((folder / "train.json").read_text())
        cell = Cell(**json.loads((folder / "eval_length.json").read_text())["cell"])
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
        row = {
            "cell": folder.name,
            "solved": record["solved"],
            "in_sample_strict": record["final_success_strict"],
            "heldout_strict": float(res.success_strict.mean()),
            "heldout_mean_return": float(res.returns.mean()),
        }
        rows.append(row)
        print(
            f"{folder.name:32s} solved {row['solved']!s:5s} strict in-sample "
            f"{row['in_sample_strict']:.2f} held-out {row['heldout_strict']:.2f}",
            flush=True,
        )
    write_json_atomic(
        OUT,
        {
            "command": command_line(),
            "machine": machine(),
            "about": __doc__.splitlines()[0],
            "study_eval_seed": ev["seed"],
            "heldout_seed": HELDOUT_SEED,
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
