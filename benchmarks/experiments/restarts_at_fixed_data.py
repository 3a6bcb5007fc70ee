"""Is a slow cart-pole PILCO seed an optimiser failure? Optimise fresh policies at fixed data.

With the first ``n`` transitions of a finished study cell, fit the GP and run the policy
optimisation from ``starts`` fresh random policies; print each one's predicted return (over
the model horizon) and its strict success and mean return on 20 real 10 s episodes at the
nominal context (``--out DIR`` also writes them to
``DIR/restarts_<cell>_n<n>.json``). With ``--perturb SIGMA`` the starts are the cell's own
policy with Gaussian noise of SIGMA times each parameter tensor's spread added (0: the
policy itself, warm-started as in training). ``--set KEY=VALUE`` (repeatable) changes a
setting of the loaded model for the optimisation, e.g. ``--set horizon=80`` or
``--set cost_exploration=-0.2``: does another objective leave a stalled policy?
``--reset-blind FACTOR`` first sets each policy lengthscale longer than FACTOR times the
data's spread of its input (an input the policy has stopped seeing, where the gradient
vanishes) back to that spread, as ``lengthscale_reset=FACTOR`` does in training;
``--add-linear`` makes the policy an :class:`~pi_pilco.RBFLinearPolicy` with zero gain.
Run from the repository root::

    python benchmarks/experiments/restarts_at_fixed_data.py cartpole-pilco-natural-seed3 200 4
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, cast

import torch
import yaml
from stable_baselines3.common.logger import configure

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.cell_run import cell_env
from benchmarks.cells import Cell
from benchmarks.evaluation import pilco_success_at
from pi_pilco import PiPILCO, RBFLinearPolicy
from pi_pilco.policies import make_policy

ENV_ID = "pi_mdp/CartpoleSwingup-v0"
STUDY = Path(__file__).resolve().parents[1] / "results" / "paper"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell", help="a cart-pole PILCO cell of the study folder")
    parser.add_argument("n", type=int, help="transitions to keep (40 per 4 s episode)")
    parser.add_argument("starts", type=int, help="fresh random policies to optimise")
    parser.add_argument("--iterations", type=int, default=150, help="L-BFGS iterations")
    parser.add_argument(
        "--study", type=Path, default=STUDY, help="study folder (default: the committed study)"
    )
    parser.add_argument("--out", type=Path, help="also write the results as JSON into this folder")
    parser.add_argument(
        "--perturb",
        type=float,
        help="start from the cell's policy perturbed by this many times each parameter "
        "tensor's standard deviation (0: the policy itself) instead of fresh policies",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of the loaded model to change for the optimisation (repeatable)",
    )
    parser.add_argument(
        "--reset-blind",
        type=float,
        metavar="FACTOR",
        help="reset policy lengthscales longer than FACTOR times their input's spread to it",
    )
    parser.add_argument(
        "--add-linear", action="store_true", help="add a zero linear feedback to the policy"
    )
    args = parser.parse_args()
    overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--set takes KEY=VALUE, got {item!r}")
        overrides[key] = yaml.safe_load(value)
    torch.set_num_threads(1)
    env, transform = cell_env(Cell.from_key(args.cell))
    path = args.study / "cells" / args.cell / "model.zip"
    model = PiPILCO.load(path, env=env, policy_iterations=args.iterations, **overrides)
    model.set_logger(configure(None, ["stdout"]))
    model.inputs, model.targets = model.inputs[: args.n], model.targets[: args.n]
    model.dynamics.fit(model.inputs, model.targets, iterations=model.gp_iterations)
    nominal = cast(Any, env.unwrapped).get_context()
    if args.add_linear:
        rbf = model.policy
        spaces = cast(Any, rbf.observation_space), cast(Any, rbf.action_space)
        model.policy = make_policy(RBFLinearPolicy, *spaces, model.policy_kwargs)
        model.policy.load_state_dict(rbf.state_dict(), strict=False)  # A = 0, b = 0
    model.lengthscale_reset = args.reset_blind
    own = [p.detach().clone() for p in model.policy.parameters()]
    noise = torch.Generator().manual_seed(0)
    rows = []
    for start in range(args.starts):
        if args.perturb is None:
            model._initialise_policy()
        else:
            with torch.no_grad():
                for param, value in zip(model.policy.parameters(), own, strict=True):
                    spread = value.std() if value.numel() > 1 else value.abs()
                    draw = torch.randn(value.shape, generator=noise, dtype=value.dtype)
                    param.copy_(value + args.perturb * spread * draw)
        if args.reset_blind is not None:
            print(f"start {start}: reset {model._reset_blind_lengthscales()} lengthscale(s)")
        result = model._lbfgs_policy()
        row = pilco_success_at(model, ENV_ID, nominal, 20, 12345, 200, transform)
        predicted = model.horizon - result["best_loss"]
        print(
            f"start {start}: predicted return {predicted:.1f} "
            f"strict {row['success_strict']:.2f} return {row['mean_return']:.1f} "
            f"({result['seconds']:.0f} s)",
            flush=True,
        )
        rows.append(
            {
                "start": start,
                "predicted_return": float(predicted),
                "success_strict": float(row["success_strict"]),
                "mean_return": float(row["mean_return"]),
                "seconds": float(result["seconds"]),
            }
        )
    if args.out is not None:
        suffix = "" if args.perturb is None else f"_perturb{args.perturb:g}"
        suffix += "".join(f"_{key}{value}" for key, value in overrides.items())
        suffix += "" if args.reset_blind is None else f"_resetblind{args.reset_blind:g}"
        suffix += "_linear" if args.add_linear else ""
        args.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(
            args.out / f"restarts_{args.cell}_n{args.n}{suffix}.json",
            {
                "command": command_line(),
                "machine": machine(),
                "cell": args.cell,
                "n": args.n,
                "iterations": args.iterations,
                "perturb": args.perturb,
                "overrides": overrides,
                "reset_blind": args.reset_blind,
                "add_linear": args.add_linear,
                "rows": rows,
            },
        )


if __name__ == "__main__":
    main()
