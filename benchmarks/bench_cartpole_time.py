"""Where a cart-pole PILCO cell's time goes: GP fit, policy optimisation and evaluation.

Two parts:

* **measured cells**: the per-episode GP-fit and policy-optimisation seconds that the committed
  study cells recorded (``train.json`` histories), and the rest of their training wall time
  (the env episodes and the stopping test);
* **unit costs** at the study's cart-pole config (horizon 60, 50 RBF basis functions, θ
  augmented with sin/cos, one torch thread): one GP fit (100 iterations) and one policy
  value-and-gradient at ``n`` GP points, dense and with the sparse GP (inducing points).
  An episode's policy optimisation is about (evaluations used) × (value and gradient);
* with ``--episode N``: one whole episode's policy optimisation at ``N`` GP points with the
  config's restarts (benchmarks/configs/pilco_cartpole.yaml), one after the other and with
  ``parallel_restarts`` (the fresh starts in a second process), from the same data and
  policy; the two must end at the same policy. For the one after the other, each L-BFGS
  run's trace: its evaluations and how many of them reached 90 % and 99 % of its gain.

With ``--profile N SPARSE_THRESHOLD INDUCING`` it only prints where one value and gradient's
time goes at ``N`` points: the torch operators by self time and the Python functions by
cumulative time.

Usage: ``python -m benchmarks.bench_cartpole_time [--sizes 160 320 640] [--sparse-threshold
100 --inducing] [--episode 320] [--cells benchmarks/results/paper_rerun/cells] [--out ...]``
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results" / "cartpole_time.json"
CELLS = Path(__file__).resolve().parent / "results" / "paper" / "cells"
#: a sparse threshold no case reaches: the dense GP
DENSE = 10**9


def _model_at(n: int, **settings: Any) -> Any:
    """A cart-pole PiPILCO at the study's horizon and policy, its GP fitted on ``n`` points of
    random-force episodes, its policy freshly initialised; returns ``(model, gp_fit_s)``."""
    import gymnasium as gym
    import torch

    import pi_mdp  # noqa: F401  (registers the envs)
    from pi_pilco import PiPILCO

    torch.set_num_threads(1)
    model = PiPILCO(
        "RBFPolicy",
        gym.make("pi_mdp/CartpoleSwingup-v0"),
        horizon=60,
        action_repeat=2,
        episode_steps=80,
        seed=0,
        policy_kwargs={"n_basis": 50},
        angle_observations=[[1, 2]],
        **settings,
    )
    model._setup_learn(n, None, True, "bench", False)
    callback = model._init_callback(None)
    assert model.env is not None
    model._estimate_initial_state(model.env)
    while len(model.inputs) < n:  # random-force episodes of the study's length
        model._run_episode(callback, model._random_actor())
    model.inputs, model.targets = model.inputs[:n], model.targets[:n]
    start = time.perf_counter()
    model.dynamics.fit(model.inputs, model.targets, iterations=100)
    gp_fit = time.perf_counter() - start
    model._initialise_policy()
    return model, gp_fit


def _value_and_grad(model: Any) -> None:
    """One value and gradient of the predicted return with respect to the policy."""
    model.policy.zero_grad()
    model.predict_trajectory()[2].sum().backward()


def _start_state(model: Any) -> Any:
    """What :func:`_restart` needs to run an optimisation again from here: the policy's
    parameters and the model's random state."""
    return [p.detach().clone() for p in model.policy.parameters()], model._torch_gen.get_state()


def _restart(model: Any, state: Any) -> None:
    """Put the policy and the random state back to :func:`_start_state`'s ``state``."""
    import torch

    params, generator = state
    with torch.no_grad():
        for p, v in zip(model.policy.parameters(), params, strict=True):
            p.copy_(v)
    model._torch_gen.set_state(generator)


def unit_costs(n: int, sparse_threshold: int, num_inducing: int, repeats: int) -> dict[str, Any]:
    """GP fit and value-and-gradient seconds at ``n`` points (run in a fresh process)."""
    import numpy as np

    model, gp_fit = _model_at(n, sparse_threshold=sparse_threshold, num_inducing=num_inducing)

    _value_and_grad(model)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        _value_and_grad(model)
        times.append(time.perf_counter() - start)
    return {
        "n": n,
        "sparse": model.dynamics.is_sparse,
        "gp_points": int(model.dynamics.moment_params().X.shape[0]),
        "gp_fit_s": gp_fit,
        "value_and_grad_s_median": float(np.median(times)),
        "repeats": repeats,
    }


def profile_case(n: int, sparse_threshold: int, num_inducing: int, top: int = 25) -> str:
    """Where one value and gradient's time goes at ``n`` points: the torch operators by self
    time (``torch.profiler``) and the Python functions by cumulative time (``cProfile``),
    as text."""
    import cProfile
    import io
    import pstats

    from torch.profiler import ProfilerActivity, profile

    model, _ = _model_at(n, sparse_threshold=sparse_threshold, num_inducing=num_inducing)

    _value_and_grad(model)  # warm-up
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        _value_and_grad(model)
    events = prof.key_averages()
    calls = sum(e.count for e in events if e.key.startswith("aten::"))
    out = io.StringIO()
    out.write(f"n = {n}: {calls} aten operator calls in one value and gradient\n")
    out.write(events.table(sort_by="self_cpu_time_total", row_limit=top))
    profiler = cProfile.Profile()
    profiler.enable()
    _value_and_grad(model)
    profiler.disable()
    pstats.Stats(profiler, stream=out).sort_stats("cumulative").print_stats(top)
    return out.getvalue()


def optimiser_trace(losses: list[float]) -> dict[str, Any]:
    """Where one L-BFGS run's gain came: its evaluations, first and best loss, and the
    evaluations it took to reach 90 % and 99 % of its gain (``losses``: every finite
    evaluation's loss, in order)."""
    best, first = min(losses), losses[0]
    gain = first - best
    running = list(itertools.accumulate(losses, min))  # best loss so far

    def evaluations_to(fraction: float) -> int:
        return next(k + 1 for k, v in enumerate(running) if first - v >= fraction * gain)

    return {
        "evaluations": len(losses),
        "first_loss": first,
        "best_loss": best,
        "evaluations_to_90pct_gain": evaluations_to(0.9),
        "evaluations_to_99pct_gain": evaluations_to(0.99),
    }


def episode_costs(n: int) -> dict[str, Any]:
    """One episode's policy optimisation at ``n`` points with the config's restarts, one
    after the other and in two processes, from the same data and policy (fresh process)."""
    import torch

    from benchmarks.registry import algo_config

    model_cfg = algo_config("pilco", "cartpole", None)["model"]
    keys = ("policy_iterations", "policy_restarts", "restart_screen_iterations")
    settings = {k: model_cfg[k] for k in (*keys, "sparse_threshold", "num_inducing")}
    model, gp_fit = _model_at(n, **settings)
    initial = _start_state(model)
    out: dict[str, Any] = {"n": n, "gp_fit_s": gp_fit, **settings}
    ends = []
    traces: list[dict[str, Any]] = []
    lbfgs = model._lbfgs_policy

    def traced(label: str | None = "policy", iterations: int | None = None) -> dict[str, Any]:
        result: dict[str, Any] = lbfgs(label, iterations)
        if not model.parallel_restarts:
            traces.append(optimiser_trace(result["losses"]))
        return result

    model._lbfgs_policy = traced
    for parallel in (False, True):
        _restart(model, initial)
        model.parallel_restarts = parallel
        start = time.perf_counter()
        result = model._optimise_policy()
        key = "parallel" if parallel else "sequential"
        out[f"{key}_s"] = time.perf_counter() - start
        out[f"{key}_best_loss"] = result["best_loss"]
        if parallel:
            out["branch_s"] = result["branch_seconds"]
        ends.append([p.detach().clone() for p in model.policy.parameters()])
    out["sequential_runs"] = traces
    out["same_policy"] = all(torch.equal(a, b) for a, b in zip(*ends, strict=True))
    out["speedup"] = out["sequential_s"] / out["parallel_s"]
    return out


def measured_cells(cells: Path = CELLS) -> list[dict[str, Any]]:
    """The cart-pole PILCO cells' time split (``cells``: a study's ``cells/`` folder)."""
    from benchmarks.reliability import parallel_restarts_of

    rows = []
    for path in sorted(cells.glob("cartpole-pilco-*/train.json")):
        record = json.loads(path.read_text())
        history = record["history"]
        gp = sum(h.get("gp_seconds", 0.0) for h in history)
        policy = sum(h.get("policy_seconds", 0.0) for h in history)
        wall = record["train_wall_seconds"]
        rows.append(
            {
                "cell": path.parent.name,
                "episodes": record["episodes"],
                "solved": record["solved"],
                "train_wall_s": wall,
                "gp_fit_s": gp,
                "policy_optimisation_s": policy,
                "rest_s": wall - gp - policy,
                "policy_s_per_episode": [round(h.get("policy_seconds", 0.0), 1) for h in history],
                "n_data": [int(h["n_data"]) for h in history],
                "parallel_restarts": parallel_restarts_of(record),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[160, 320, 640])
    parser.add_argument(
        "--sparse-threshold",
        type=int,
        default=DENSE,
        help="GP points above which the --sizes cases use the sparse GP (default: dense)",
    )
    parser.add_argument(
        "--inducing",
        type=int,
        nargs="*",
        default=[300, 200],
        help="inducing points: of the --sizes cases' sparse GP (the first), and of extra "
        "cases at the largest size with a sparse GP past 300 points (each)",
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--episode",
        type=int,
        nargs="*",
        default=[],
        metavar="N",
        help="also time one episode's policy optimisation at N points, sequential and with "
        "parallel restarts",
    )
    parser.add_argument("--cells", type=Path, default=CELLS, help="a study's cells/ folder")
    parser.add_argument(
        "--profile",
        nargs=3,
        type=int,
        metavar=("N", "SPARSE_THRESHOLD", "INDUCING"),
        help="only print where one value and gradient's time goes at N points (torch "
        "operators and Python functions) and exit",
    )
    parser.add_argument("--case", nargs=3, type=int, help=argparse.SUPPRESS)
    parser.add_argument("--episode-case", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.profile:
        import torch

        torch.set_num_threads(1)
        print(profile_case(*args.profile))
        return
    if args.case:
        n, threshold, inducing = args.case
        print(json.dumps(unit_costs(n, threshold, inducing, repeats=args.repeats)))
        return
    if args.episode_case:
        print(json.dumps(episode_costs(args.episode_case)))
        return

    from benchmarks._io import command_line, machine, write_json_atomic

    size_inducing = args.inducing[0] if args.inducing else 300
    cases = [(n, args.sparse_threshold, size_inducing) for n in args.sizes]
    if args.sparse_threshold >= DENSE:
        cases += [(max(args.sizes), 300, m) for m in args.inducing]

    def fresh_process(flags: list[str]) -> dict[str, Any]:
        proc = subprocess.run(
            [sys.executable, "-m", "benchmarks.bench_cartpole_time", *flags],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        if proc.returncode != 0:
            raise RuntimeError(f"{flags} failed:\n{proc.stderr[-3000:]}")
        row: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
        print(json.dumps(row), flush=True)
        return row

    units = [
        fresh_process(["--case", str(n), str(t), str(m), "--repeats", str(args.repeats)])
        for n, t, m in cases
    ]
    episodes = [fresh_process(["--episode-case", str(n)]) for n in args.episode]
    out = {
        "command": command_line(),
        "machine": machine(),
        "measured_cells": measured_cells(args.cells),
        "unit_costs": units,
        "episodes": episodes,
        "evaluation": "benchmarks/results/evaluation_speed.json (12 100 cart-pole episodes)",
    }
    write_json_atomic(args.out, out)


if __name__ == "__main__":
    main()
