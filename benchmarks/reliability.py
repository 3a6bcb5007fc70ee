"""PILCO's reliability at its training context, from the cells' ``train.json``: per system and
variant, how many seeds solved it (strict success ≥ the stopping target on the stopping
test's start states), the median number of episodes and the median wall time to solve, the
median and summed wall time over all seeds (what the group cost), where the wall time went
(GP fits, policy optimisation, stopping tests, the rest), and the median wall time of a
cell's evaluation over the study's grids (where its files record it).

Works on any folder of cells, evaluated or not (a study, or a tuning folder of ``pi-bench
train`` runs): ``python -m benchmarks.reliability benchmarks/results/tuning/<folder>``
prints the table and writes ``<folder>/reliability.json``.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import command_line, write_json_atomic
from benchmarks.registry import SYSTEM_OF_ENV

__all__ = [
    "evaluation_seconds",
    "parallel_restarts_of",
    "reliability",
    "reliability_rows",
    "time_split",
    "training_rows",
]


def _records(root: Path) -> tuple[list[dict[str, Any]], list[float | None]]:
    """The PILCO cells' training records under ``root/cells``, in folder order, and each
    cell's :func:`evaluation_seconds`."""
    out, evaluations = [], []
    for path in sorted((root / "cells").glob("*/train.json")):
        record = json.loads(path.read_text())
        if record.get("algo") == "pilco":
            out.append(record)
            evaluations.append(evaluation_seconds(path.parent))
    return out, evaluations


def evaluation_seconds(folder: Path) -> float | None:
    """The wall seconds of a cell's evaluations (its ``eval_*.json`` and ``estimated_*.json``
    files together), or None where there are none or one does not record its time (files
    written before they did)."""
    files = sorted(folder.glob("eval_*.json")) + sorted(folder.glob("estimated_*.json"))
    seconds = [json.loads(p.read_text()).get("wall_seconds") for p in files]
    if not seconds or any(s is None for s in seconds):
        return None
    return float(sum(seconds))


def _wall(record: dict[str, Any]) -> float:
    """A run's wall seconds: training and stopping tests (older records: training alone)."""
    return float(record.get("wall_seconds", record["train_wall_seconds"]))


def time_split(records: list[dict[str, Any]]) -> dict[str, float | None]:
    """Where the runs' wall time went, as shares of their summed wall time: the GP fits,
    the policy optimisations, the stopping tests (None for records that did not time them)
    and the rest (real episodes, bookkeeping).

    :param records: PILCO ``train.json`` records.
    """
    total = sum(_wall(r) for r in records)
    parts = {
        part: sum(row.get(f"{part}_seconds", 0.0) for r in records for row in r["history"])
        for part in ("gp", "policy", "test")
    }
    timed_tests = all("test_wall_seconds" in r for r in records)
    if total <= 0:
        return {"gp": None, "policy": None, "test": None, "other": None}
    other = total - sum(parts.values())
    return {
        "gp": parts["gp"] / total,
        "policy": parts["policy"] / total,
        "test": parts["test"] / total if timed_tests else None,
        "other": other / total,
    }


def reliability(
    records: list[dict[str, Any]], evaluations: list[float | None] | None = None
) -> dict[str, dict[str, Any]]:
    """Per ``"<system>/<variant>"``: seeds, those solved, and the medians over the solved.

    :param records: PILCO ``train.json`` records.
    :param evaluations: each record's cell's :func:`evaluation_seconds` (None: not known).
    """
    by_group: dict[str, list[dict[str, Any]]] = defaultdict(list)
    evaluated: dict[str, list[float]] = defaultdict(list)
    for i, r in enumerate(records):
        group = f"{SYSTEM_OF_ENV[r['env_id']]}/{r['variant']}"
        by_group[group].append(r)
        seconds = None if evaluations is None else evaluations[i]
        if seconds is not None:
            evaluated[group].append(seconds)
    out = {}
    for group, rs in sorted(by_group.items()):
        solved = [r for r in rs if r["solved"]]
        timed = evaluated[group]
        out[group] = {
            "seeds": sorted(int(r["seed"]) for r in rs),
            "solved_seeds": sorted(int(r["seed"]) for r in solved),
            "episode_caps": sorted({int(r["config"]["train"]["max_episodes"]) for r in rs}),
            "median_episodes_to_solve": (
                float(np.median([r["episodes"] for r in solved])) if solved else None
            ),
            "median_wall_seconds_to_solve": (
                float(np.median([_wall(r) for r in solved])) if solved else None
            ),
            # older records timed the training alone, not the stopping tests
            "wall_includes_tests": all("wall_seconds" in r for r in rs),
            "episodes_to_solve": {int(r["seed"]): int(r["episodes"]) for r in solved},
            "median_wall_seconds": float(np.median([_wall(r) for r in rs])),
            # the whole group's cost, failures (which run to the cap) included
            "total_wall_seconds": float(sum(_wall(r) for r in rs)),
            "time_split": time_split(rs),
            # a cell's evaluation over the study's grids, after its training
            "median_evaluation_seconds": float(np.median(timed)) if timed else None,
            "evaluations_timed": len(timed),
        }
    return out


def reliability_rows(summary: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One table row per group of :func:`reliability`."""
    rows = []
    for group, s in summary.items():
        system, variant = group.split("/")
        episodes, wall = s["median_episodes_to_solve"], s["median_wall_seconds_to_solve"]
        rows.append(
            {
                "system": system,
                "variant": variant,
                "solved": f"{len(s['solved_seeds'])} of {len(s['seeds'])}",
                "episode cap": "/".join(str(c) for c in s["episode_caps"]),
                "median episodes to solve": "—" if episodes is None else f"{episodes:g}",
                "median wall to solve (s)": "—" if wall is None else f"{wall:.0f}",
                "wall, all seeds: median (s) / total (h)": (
                    f"{s['median_wall_seconds']:.0f} / {s['total_wall_seconds'] / 3600:.1f}"
                ),
                "time: GP / policy / test / other (%)": " / ".join(
                    "—" if v is None else f"{100 * v:.0f}" for v in s["time_split"].values()
                ),
                "evaluation, median (s)": (
                    "—"
                    if s["median_evaluation_seconds"] is None
                    else f"{s['median_evaluation_seconds']:.0f} ({s['evaluations_timed']} cells)"
                ),
                "unsolved seeds": ", ".join(
                    str(x) for x in s["seeds"] if x not in s["solved_seeds"]
                )
                or "—",
            }
        )
    return rows


def parallel_restarts_of(record: dict[str, Any]) -> str:
    """Whether a run's learned episodes optimised their fresh starts in a second process
    (``--parallel-restarts``, which changes the wall time only): ``"yes"``, ``"no"`` or
    ``"k of n"`` episodes for a run resumed with the other choice."""
    learned = [row for row in record["history"] if "predicted_return" in row]
    k = sum(bool(row.get("parallel_restarts")) for row in learned)
    if k == 0:
        return "no"
    return "yes" if k == len(learned) else f"{k} of {len(learned)}"


def training_rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One table row per PILCO cell: solved, episodes, interaction and wall time, and
    whether the restarts ran in a second process."""
    return [
        {
            "system": SYSTEM_OF_ENV[t["env_id"]],
            "variant": t["variant"],
            "seed": t["seed"],
            "solved": "yes" if t["solved"] else "no",
            "episodes": t["episodes"],
            "interaction (s)": f"{t['interaction_seconds']:.1f}",
            "wall (s)": f"{_wall(t):.0f}",
            "parallel restarts": parallel_restarts_of(t),
            "strict at nominal": t["final_success_strict"],
        }
        for t in sorted(
            records, key=lambda t: (SYSTEM_OF_ENV[t["env_id"]], t["variant"], t["seed"])
        )
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", help="a folder with cells/<cell>/train.json")
    args = parser.parse_args(argv)
    from benchmarks.report import _markdown_table

    root = Path(args.folder)
    records, evaluations = _records(root)
    if not records:
        raise SystemExit(f"{root}: no PILCO cell with a train.json under {root / 'cells'}")
    summary = reliability(records, evaluations)
    print(_markdown_table(reliability_rows(summary)))
    write_json_atomic(root / "reliability.json", {"command": command_line(), "groups": summary})


if __name__ == "__main__":
    main()
