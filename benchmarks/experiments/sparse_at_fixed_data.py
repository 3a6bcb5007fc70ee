"""Does the sparse GP make the cart-pole's policy optimisation cheaper at no loss? At fixed data.

With the first ``n`` transitions of a finished study cell, fit the dense GP and sparse GPs of
``--inducing`` points (SGPR, a seeded random subset of the data as the initial inducing
inputs), then optimise the same fresh random policy against each. Per model: seconds of one
value-and-gradient of the predicted return, the optimisation's evaluations and seconds, the
predicted return under its own model and under the dense one, and strict success and mean
return on ``--episodes`` real 10 s episodes at the nominal context (start states of seed 999,
not the evaluation's). Run from the repository root::

    python benchmarks/experiments/sparse_at_fixed_data.py cartpole-pilco-pi-seed1 360 \\
        --inducing 200 100 --out benchmarks/results/tuning/sparse_at_fixed_data
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, cast

import torch
from stable_baselines3.common.logger import configure

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.cell_run import cell_env
from benchmarks.cells import Cell
from benchmarks.evaluation import pilco_success_at
from pi_pilco import PiPILCO
from pi_pilco.gp import GPDynamicsModel

ENV_ID = "pi_mdp/CartpoleSwingup-v0"
STUDY = Path(__file__).resolve().parents[1] / "results" / "paper"


def value_and_grad_seconds(model: PiPILCO, repeats: int = 3) -> float:
    """Median seconds of one value-and-gradient of the policy objective."""
    times = []
    for _ in range(repeats + 1):  # the first warms the caches
        start = time.perf_counter()
        model.policy.zero_grad()
        model.predict_trajectory(exploration=True)[2].sum().backward()
        times.append(time.perf_counter() - start)
    return sorted(times[1:])[repeats // 2]


def predicted_return(model: PiPILCO, dynamics: GPDynamicsModel) -> float:
    """The policy's predicted return over the horizon under ``dynamics``."""
    own = model.dynamics
    model.dynamics = dynamics
    try:
        with torch.no_grad():
            return float(model.settings.horizon - model.predict_trajectory()[2].sum())
    finally:
        model.dynamics = own


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell", help="a cart-pole PILCO cell of the study folder")
    parser.add_argument("n", type=int, help="transitions to keep (40 per 4 s episode)")
    parser.add_argument("--inducing", type=int, nargs="+", default=[200, 100])
    parser.add_argument("--iterations", type=int, default=150, help="L-BFGS iterations")
    parser.add_argument("--episodes", type=int, default=100, help="real evaluation episodes")
    parser.add_argument("--policy-seed", type=int, default=0, help="seed of the fresh policy")
    parser.add_argument(
        "--skip-dense", action="store_true", help="fit the dense GP, optimise no policy on it"
    )
    parser.add_argument("--study", type=Path, default=STUDY, help="study folder")
    parser.add_argument("--out", type=Path, help="also write the results as JSON into this folder")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env, transform = cell_env(Cell.from_key(args.cell))
    path = args.study / "cells" / args.cell / "model.zip"
    nominal = cast(Any, env.unwrapped).get_context()
    rows: list[dict[str, Any]] = []
    dense: GPDynamicsModel | None = None
    for inducing in [None, *args.inducing]:
        sparse = {} if inducing is None else {"sparse_threshold": 1, "num_inducing": inducing}
        model = PiPILCO.load(path, env=env, policy_iterations=args.iterations, **sparse)
        model.set_logger(configure(None, ["stdout"]))
        model.inputs, model.targets = model.inputs[: args.n], model.targets[: args.n]
        fit_start = time.perf_counter()
        model.dynamics.fit(model.inputs, model.targets, iterations=model.gp_iterations)
        fit_seconds = time.perf_counter() - fit_start
        if dense is None:
            dense = model.dynamics
            if args.skip_dense:
                continue
        model._torch_gen.manual_seed(args.policy_seed)  # the same fresh policy for every model
        model._initialise_policy()
        step_seconds = value_and_grad_seconds(model)
        result = model._lbfgs_policy()
        res = pilco_success_at(model, ENV_ID, nominal, args.episodes, 999, 200, transform)
        row = {
            "gp": "dense" if inducing is None else f"sparse M={inducing}",
            "gp_points": int(model.dynamics.moment_params().X.shape[0]),
            "fit_seconds": fit_seconds,
            "value_and_grad_seconds": step_seconds,
            "evaluations": len(result["losses"]),
            "optimisation_seconds": result["seconds"],
            "predicted_return_own_model": model.settings.horizon - result["best_loss"],
            "predicted_return_dense_model": predicted_return(model, dense),
            "strict_success": res["success_strict"],
            "mean_return": res["mean_return"],
        }
        rows.append(row)
        print(row, flush=True)
    if args.out:
        write_json_atomic(
            args.out / f"sparse_{args.cell}_n{args.n}_policy{args.policy_seed}"
            f"{'_sparse_only' if args.skip_dense else ''}.json",
            {"command": command_line(), "machine": machine(), "rows": rows},
        )


if __name__ == "__main__":
    main()
