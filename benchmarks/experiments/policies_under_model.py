"""Does a cart-pole PILCO model rate a solving policy above its own stalled one?

With the first ``n`` transitions of a finished cell (its GP refitted, with ``--inducing M``
points or, with 0, dense), print the predicted return (over the model horizon) of the cell's
own policy and of other cells' policies (same variant and policy class), with the expected
cost every six model steps. ``--out DIR`` also writes them to
``DIR/policies_under_<cell>_n<n>_m<M>.json``. Run from the repository root::

    python benchmarks/experiments/policies_under_model.py cartpole-pilco-pi-seed104 640 100 \\
        cartpole-pilco-pi-seed105 cartpole-pilco-pi-seed106 \\
        --study benchmarks/results/tuning/reliability_cartpole_fixed_config
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.logger import configure

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.cell_run import cell_env
from benchmarks.cells import Cell
from pi_pilco import PiPILCO


def predicted(model: PiPILCO) -> tuple[float, list[float]]:
    """The model's predicted return of its current policy and the expected cost per step."""
    with torch.no_grad():
        cost = model.predict_trajectory(exploration=True)[2]
    return float(model.horizon - cost.sum()), [float(c) for c in cost]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell", help="the cell whose model and data rate the policies")
    parser.add_argument("n", type=int, help="transitions to keep (40 per 4 s episode)")
    parser.add_argument("inducing", type=int, help="inducing points of the refitted GP (0: dense)")
    parser.add_argument("others", nargs="*", help="cells whose policies are rated")
    parser.add_argument("--study", type=Path, required=True, help="the cells' study folder")
    parser.add_argument("--out", type=Path, help="also write the results as JSON into this folder")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env, _ = cell_env(Cell.from_key(args.cell))
    # dense: no more than n points are ever above a threshold of n
    size = {"sparse_threshold": args.n} if args.inducing == 0 else {"num_inducing": args.inducing}
    model = PiPILCO.load(args.study / "cells" / args.cell / "model.zip", env=env, **size)
    model.set_logger(configure(None, ["stdout"]))
    model.inputs, model.targets = model.inputs[: args.n], model.targets[: args.n]
    model.dynamics.fit(model.inputs, model.targets, iterations=model.gp_iterations)
    rows: list[dict[str, Any]] = []
    for policy_of in [args.cell, *args.others]:
        source = PiPILCO.load(args.study / "cells" / policy_of / "model.zip", env=env)
        with torch.no_grad():
            for param, weights in zip(
                model.policy.parameters(), source.policy.parameters(), strict=True
            ):
                param.copy_(weights)
        value, cost = predicted(model)
        print(f"{policy_of}: predicted return {value:.2f}, cost every 6 steps "
              f"{[round(c, 2) for c in cost[::6]]}", flush=True)  # fmt: skip
        rows.append({"policy_of": policy_of, "predicted_return": value, "cost": cost})
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(
            args.out / f"policies_under_{args.cell}_n{args.n}_m{args.inducing}.json",
            {
                "command": command_line(),
                "machine": machine(),
                "cell": args.cell,
                "n": args.n,
                "inducing": args.inducing,
                "rows": rows,
            },
        )


if __name__ == "__main__":
    main()
