"""Speed of the evaluation with online context estimation (a benchmark, not a test).

Times the study's pendulum protocol (11 × 11 mass × length grid, 100 episodes of 200 steps
per context) of one Π cell whose policy sees its online context estimate instead of the
measured context (:class:`pi_pilco.GPContextEstimator`, batched over all 12 100 episodes), and
the same evaluation with the measured context for comparison. Goal: ≤ 5 min on the 2 cores.

Run: ``python -m benchmarks.bench_estimated_evaluation [--cell FOLDER] [--episodes 100]
[--iterations 1] [--no-skip]`` (writes ``benchmarks/results/estimated_evaluation_speed.json``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import RESULTS_DIR, command_line, machine, write_json_atomic

CELL = "benchmarks/results/paper/cells/pendulum-pilco-pi-seed0"
GOAL_S = 300.0


def scale_hits(estimates: np.ndarray, contexts: np.ndarray, names: list[str]) -> float:
    """Share of episodes whose time scale √(l/g) and torque scale m·g·l are within 5 %.

    :param estimates: ``(C, N, K)`` estimated contexts.
    :param contexts: ``(C, 1, K)`` true contexts.
    :param names: the context variables' order along ``K``.
    """
    m, length, g = (names.index(k) for k in ("m", "l", "g"))

    def scales(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.sqrt(c[..., length] / c[..., g]), c[..., m] * c[..., g] * c[..., length]

    (t_est, q_est), (t_true, q_true) = scales(estimates), scales(contexts)
    hit = (np.abs(t_est / t_true - 1) <= 0.05) & (np.abs(q_est / q_true - 1) <= 0.05)
    return float(np.mean(hit))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cell", default=CELL, help="a pendulum Π cell folder")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per context")
    parser.add_argument("--iterations", type=int, default=None, help="Fisher steps per update")
    parser.add_argument(
        "--no-skip", action="store_true", help="refit every episode at every update"
    )
    parser.add_argument("--out", default=str(RESULTS_DIR / "estimated_evaluation_speed.json"))
    args = parser.parse_args()

    import torch

    from benchmarks.cell_run import ESTIMATOR_SETTINGS, cell_context_estimator, load_cell_policy
    from benchmarks.cells import Cell
    from benchmarks.evaluation import evaluate
    from benchmarks.grids import make_grid

    torch.set_num_threads(1)
    folder = Path(args.cell)
    record = json.loads((folder / "train.json").read_text())
    if record["env_id"] != "pi_mdp/Pendulum-v0" or record["variant"] != "pi":
        raise SystemExit(f"{folder}: the benchmark takes a pendulum Π cell")
    cell = Cell("pendulum", record["algo"], "pi", int(record["seed"]))
    settings: dict[str, Any] = dict(ESTIMATOR_SETTINGS["pendulum"])
    if args.iterations is not None:
        settings["iterations"] = args.iterations
    settings["skip_uninformative"] = not args.no_skip
    policy, transform, interval = load_cell_policy(cell, folder)
    estimator = cell_context_estimator(cell, folder, interval, settings)
    grid = make_grid(cell.env_id, "mass_length")
    runs: dict[str, Any] = {}
    for context in ("measured", "estimated"):
        start, cpu = time.perf_counter(), time.process_time()
        res = evaluate(
            policy,
            cell.env_id,
            grid.contexts,
            n_episodes=args.episodes,
            seed=12345,
            control_interval=interval,
            transform=transform,
            context_estimator=estimator if context == "estimated" else None,
        )
        runs[context] = {
            "wall_s": time.perf_counter() - start,
            "cpu_s": time.process_time() - cpu,
            "strict_success": float(res.success_strict.mean()),
        }
        if context == "estimated":
            truth = np.array([[c[n] for n in res.context_names] for c in res.contexts])
            runs[context]["scales_within_5pct"] = {
                str(k): scale_hits(v, truth[:, None, :], res.context_names)
                for k, v in res.estimates.items()
            }
        print(context, json.dumps(runs[context]), flush=True)
    out = {
        "command": command_line(),
        "machine": machine(),
        "cell": str(folder),
        "episodes": len(grid.contexts) * args.episodes,
        "estimator": settings,
        "goal_s": GOAL_S,
        **runs,
    }
    write_json_atomic(Path(args.out), out)


if __name__ == "__main__":
    main()
