"""Where a cart-pole PILCO cell's time goes: GP fit, policy optimisation and evaluation.

Two parts:

* **measured cells**: the per-episode GP-fit and policy-optimisation seconds that the committed
  study cells recorded (``train.json`` histories), and the rest of their training wall time
  (the env episodes and the stopping test);
* **unit costs** at the study's cart-pole config (horizon 60, 50 RBF basis functions, θ
  augmented with sin/cos, one torch thread): one GP fit (100 iterations) and one policy
  value-and-gradient at ``n`` GP points, dense and with the sparse GP (inducing points).
  An episode's policy optimisation is about (evaluations used) × (value and gradient):
  two optimisations (the policy and one restart) of at most 150 L-BFGS iterations each.

Usage: ``python -m benchmarks.bench_cartpole_time [--sizes 160 320 640] [--out ...]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results" / "cartpole_time.json"
CELLS = Path(__file__).resolve().parent / "results" / "paper" / "cells"


def unit_costs(n: int, sparse_threshold: int, num_inducing: int, repeats: int) -> dict[str, Any]:
    """GP fit and value-and-gradient seconds at ``n`` points (run in a fresh process)."""
    import gymnasium as gym
    import numpy as np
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
        sparse_threshold=sparse_threshold,
        num_inducing=num_inducing,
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

    def value_and_grad() -> None:
        model.policy.zero_grad()
        model.predict_trajectory()[2].sum().backward()

    value_and_grad()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        value_and_grad()
        times.append(time.perf_counter() - start)
    return {
        "n": n,
        "sparse": model.dynamics.is_sparse,
        "gp_points": int(model.dynamics.moment_params().X.shape[0]),
        "gp_fit_s": gp_fit,
        "value_and_grad_s_median": float(np.median(times)),
        "repeats": repeats,
    }


def measured_cells() -> list[dict[str, Any]]:
    """The committed cart-pole PILCO cells' time split."""
    rows = []
    for path in sorted(CELLS.glob("cartpole-pilco-*/train.json")):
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
            }
        )
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[160, 320, 640])
    parser.add_argument("--inducing", type=int, nargs="+", default=[300, 200])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--case", nargs=3, type=int, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.case:
        n, threshold, inducing = args.case
        print(json.dumps(unit_costs(n, threshold, inducing, repeats=args.repeats)))
        return

    from benchmarks._io import command_line, machine, write_json_atomic

    cases = [(n, 10**9, 300) for n in args.sizes]
    cases += [(max(args.sizes), 300, m) for m in args.inducing]
    units = []
    for n, threshold, inducing in cases:
        proc = subprocess.run(
            [sys.executable, "-m", "benchmarks.bench_cartpole_time", "--case", str(n),
             str(threshold), str(inducing), "--repeats", str(args.repeats)],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        if proc.returncode != 0:
            raise RuntimeError(f"case n={n} failed:\n{proc.stderr[-3000:]}")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        units.append(row)
        print(json.dumps(row), flush=True)
    out = {
        "command": command_line(),
        "machine": machine(),
        "measured_cells": measured_cells(),
        "unit_costs": units,
        "evaluation": "benchmarks/results/evaluation_speed.json (12 100 cart-pole episodes)",
    }
    write_json_atomic(args.out, out)


if __name__ == "__main__":
    main()
