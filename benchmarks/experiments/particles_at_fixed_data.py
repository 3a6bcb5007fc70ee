"""Particles against moment matching at fixed data: does MC-PILCO's estimator find better
cart-pole policies from the same data and the same start?

Loads a PILCO model file (a study cell's ``model.zip`` or a run's ``checkpoint/model.zip``),
keeps its first ``n`` transitions and refits its GP (with the model's own GP settings), then
optimises the same policy with ``propagation="moments"`` and with ``"particles"`` at each of
``--particles``: a fresh random policy of ``--policy-seed``, or with ``--warm`` the model's own.
``--cost-width`` optimises a wider (or narrower) saturating cost than the env's reward. Per
run: the optimisation's evaluations and seconds, the predicted return under moment
matching and under 1000 particles, and strict success and mean return on ``--episodes`` real
10 s episodes at the nominal context (start states of seed 999, not the evaluation's). Run
from the repository root::

    python benchmarks/experiments/particles_at_fixed_data.py cartpole-pilco-pi-seed100 \\
        MODEL.zip 360 --particles 100 --out benchmarks/results/tuning/particles_at_fixed_data
"""

from __future__ import annotations

import argparse
import copy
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


def predicted_returns(model: PiPILCO) -> tuple[float, float]:
    """The policy's predicted return over the horizon by moment matching and by 1000
    particles (fixed noise of seed 0)."""
    out = []
    own = model.settings, model.particle_seed
    for settings in (
        own[0].replace(propagation="moments"),
        own[0].replace(propagation="particles", n_particles=1000),
    ):
        model.settings, model.particle_seed = settings, 0
        with torch.no_grad():
            out.append(float(settings.horizon - model.predict_trajectory()[2].sum()))
    model.settings, model.particle_seed = own
    return out[0], out[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell", help="the model's cell key (its env and variant)")
    parser.add_argument("model", type=Path, help="a PILCO model file of that cell")
    parser.add_argument("n", type=int, help="transitions to keep (40 per 4 s cart-pole episode)")
    parser.add_argument("--particles", type=int, nargs="+", default=[100])
    parser.add_argument("--skip-moments", action="store_true", help="optimise particles only")
    parser.add_argument("--iterations", type=int, default=150, help="L-BFGS iterations")
    parser.add_argument("--episodes", type=int, default=100, help="real evaluation episodes")
    parser.add_argument("--policy-seed", type=int, default=0, help="seed of the fresh policy")
    parser.add_argument("--warm", action="store_true", help="start from the model's policy")
    parser.add_argument(
        "--cost-width",
        type=float,
        help="optimise a saturating cost of this width in pole lengths (the env's: 0.5); the "
        "real returns stay the env's",
    )
    parser.add_argument("--out", type=Path, help="also write the results as JSON into this folder")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cell = Cell.from_key(args.cell)
    env, transform = cell_env(cell)
    base = PiPILCO.load(args.model, env=env, policy_iterations=args.iterations)
    base.set_logger(configure(None, ["stdout"]))
    if args.cost_width is not None:
        width = cast(Any, env.unwrapped).cost_width
        weight = cast(Any, env.unwrapped).reward_weight * (width / args.cost_width) ** 2
        base.settings = base.settings.replace(cost_weight=weight.tolist())
        base._set_cost()
    base.inputs, base.targets = base.inputs[: args.n], base.targets[: args.n]
    fit_start = time.perf_counter()
    base.dynamics.fit(base.inputs, base.targets, iterations=base.gp_iterations)
    fit_seconds = time.perf_counter() - fit_start
    if not args.warm:
        base._torch_gen.manual_seed(args.policy_seed)  # the same fresh policy for every run
        base._initialise_policy()
    start_policy = copy.deepcopy(base.policy.state_dict())
    nominal = cast(Any, env.unwrapped).get_context()
    runs: list[tuple[str, int]] = [] if args.skip_moments else [("moments", 0)]
    runs += [("particles", n) for n in args.particles]
    rows: list[dict[str, Any]] = []
    for propagation, n_particles in runs:
        base.policy.load_state_dict(start_policy)
        changes: dict[str, Any] = {"propagation": propagation}
        if n_particles:
            changes["n_particles"] = n_particles
        base.settings = base.settings.replace(**changes)
        base.particle_seed = args.policy_seed  # the same fixed noise at each particle count
        result = base._lbfgs_policy()
        moments_return, particles_return = predicted_returns(base)
        res = pilco_success_at(base, cell.env_id, nominal, args.episodes, 999, 200, transform)
        row = {
            "propagation": propagation,
            "n_particles": n_particles or None,
            "gp_points": int(base.dynamics.moment_params().X.shape[0]),
            "fit_seconds": fit_seconds,
            "evaluations": len(result["losses"]),
            "optimisation_seconds": result["seconds"],
            "predicted_return_moments": moments_return,
            "predicted_return_1000_particles": particles_return,
            "strict_success": res["success_strict"],
            "mean_return": res["mean_return"],
        }
        rows.append(row)
        print(row, flush=True)
    if args.out:
        start = "warm" if args.warm else f"policy{args.policy_seed}"
        if args.cost_width is not None:
            start += f"_width{args.cost_width:g}"
        write_json_atomic(
            args.out / f"particles_{args.cell}_n{args.n}_{start}.json",
            {"command": command_line(), "machine": machine(), "rows": rows},
        )


if __name__ == "__main__":
    main()
