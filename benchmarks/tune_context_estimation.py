"""Tune the online context estimator on the tuning cells (seeds 100+), never the study's.

For each Π-PILCO cell given and each estimator setting, a few episodes per context run with
the context estimated online from the nominal prior (the study's batched evaluation, fewer
episodes): the cart-pole over pole lengths × 0.5–1.5, the pendulum over a 5 × 5 grid of mass
× length multipliers. Recorded per setting and cell: the share of episodes whose Φ_Π scales
are within 5 % of the truth after 10, 20 and 200 env steps, the median scale error per
context after 20 steps, and strict success with the estimate and with the measured context.

Usage: ``python -m benchmarks.tune_context_estimation --cells DIR [DIR ...]
--settings '{"time_scaling": "linear"}' '{"dof": null}' --out FILE.json``
(each setting: keyword arguments of :class:`pi_pilco.GPContextEstimator` on top of the
study's for the system, ``benchmarks.cell_run.ESTIMATOR_SETTINGS``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import command_line, encode_array, machine, write_json_atomic

MULTIPLIERS = (0.5, 0.75, 1.0, 1.25, 1.5)
STEPS = ("10", "20", "200")


def contexts_of(system: str, nominal: dict[str, float]) -> list[dict[str, float]]:
    """The tuning grid: pole lengths on the cart-pole, mass × length on the pendulum."""
    if system == "cartpole":
        return [dict(nominal, pole_length=nominal["pole_length"] * a) for a in MULTIPLIERS]
    return [
        dict(nominal, m=nominal["m"] * a, l=nominal["l"] * b)
        for a in MULTIPLIERS
        for b in MULTIPLIERS
    ]


def tune_cell(
    folder: Path,
    settings: dict[str, Any],
    episodes: int,
    seed: int,
    measured_strict: dict[Path, list[float]],
) -> dict[str, Any]:
    """One cell under one estimator setting (see the module docstring); ``measured_strict``
    caches each cell's strict success with the measured context, which no setting changes."""
    import gymnasium as gym

    import benchmarks.evaluation as evaluation
    from benchmarks.cell_run import ESTIMATOR_SETTINGS, cell_context_estimator, load_cell_policy
    from benchmarks.cells import Cell
    from benchmarks.estimation_report import scale_errors
    from benchmarks.registry import SYSTEM_OF_ENV

    record = json.loads((folder / "train.json").read_text())
    system = SYSTEM_OF_ENV[record["env_id"]]
    cell = Cell(system, "pilco", "pi", int(record["seed"]))
    policy, transform, interval = load_cell_policy(cell, folder)
    contexts = contexts_of(system, gym.make(cell.env_id).unwrapped.get_context())  # type: ignore[attr-defined]
    kwargs = {**ESTIMATOR_SETTINGS[system], **settings}
    common = dict(n_episodes=episodes, seed=seed, control_interval=interval, transform=transform)
    if folder not in measured_strict:
        measured = evaluation.evaluate(policy, cell.env_id, contexts, **common)
        measured_strict[folder] = np.round(measured.success_strict.mean(-1), 3).tolist()
    start = time.perf_counter()
    estimator = cell_context_estimator(cell, folder, interval, kwargs)
    res = evaluation.evaluate(policy, cell.env_id, contexts, context_estimator=estimator, **common)
    seconds = time.perf_counter() - start
    est_record = {
        "meta": {"env_id": cell.env_id},
        "context_names": res.context_names,
        "rows": res.summary(),
        "estimates": {str(k): encode_array(v.astype(np.float32)) for k, v in res.estimates.items()},
    }
    errors = {step: scale_errors(est_record, step) for step in STEPS}
    return {
        "cell": folder.name,
        "settings": kwargs,
        "share_within_5pct": {step: float((e < 0.05).mean()) for step, e in errors.items()},
        "median_error_20": np.round(np.median(errors["20"], axis=1), 4).tolist(),
        "strict_estimated": np.round(res.success_strict.mean(-1), 3).tolist(),
        "strict_measured": measured_strict[folder],
        "seconds": round(seconds, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cells", nargs="+", required=True, help="Π-PILCO tuning cell folders")
    parser.add_argument("--settings", nargs="+", default=["{}"], help="JSON objects")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=777, help="initial states (not the study's)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    runs = []
    measured_strict: dict[Path, list[float]] = {}
    for text in args.settings:
        settings = json.loads(text)
        for folder in args.cells:
            run = tune_cell(Path(folder), settings, args.episodes, args.seed, measured_strict)
            runs.append(run)
            share = run["share_within_5pct"]
            print(
                f"{run['cell']} {json.dumps(settings)}: within 5 % after 10/20/200 steps "
                f"{share['10']:.2f}/{share['20']:.2f}/{share['200']:.2f}; strict estimated "
                f"{np.mean(run['strict_estimated']):.2f} (measured "
                f"{np.mean(run['strict_measured']):.2f})",
                flush=True,
            )
    write_json_atomic(
        Path(args.out),
        {"command": command_line(), "machine": machine(), "episodes": args.episodes, "runs": runs},
    )


if __name__ == "__main__":
    main()
