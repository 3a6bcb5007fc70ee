"""Speed and memory of PiPILCO's policy objective (a benchmark, not a test).

For each case one value-and-gradient of the predicted return (analytic moment matching over
the horizon, backpropagated to the policy) is timed in a fresh subprocess, with one torch
thread, and the process's peak resident memory is recorded:

* pendulum: 3 observations, 1 action, 30 basis functions, horizon 40, n = 160, 300, 400;
* cart-pole: 5 observations, 1 action, 30 basis functions, horizon 60, n = 600;
* pendulum with the sparse GP at n = 2000 (goal: ≤ 1.5× the exact n = 400 time).

Run: ``python -m benchmarks.bench_pilco`` (writes ``benchmarks/results/pilco_speed.json``).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results" / "pilco_speed.json"

CASES: dict[str, dict[str, Any]] = {
    "pendulum_n160": {"env": "pi_mdp/Pendulum-v0", "n": 160, "horizon": 40},
    "pendulum_n300": {"env": "pi_mdp/Pendulum-v0", "n": 300, "horizon": 40},
    "pendulum_n400": {"env": "pi_mdp/Pendulum-v0", "n": 400, "horizon": 40},
    "cartpole_n600": {"env": "pi_mdp/CartpoleSwingup-v0", "n": 600, "horizon": 60},
    "pendulum_sparse_n2000": {
        "env": "pi_mdp/Pendulum-v0",
        "n": 2000,
        "horizon": 40,
        "sparse_threshold": 1000,
        "num_inducing": 300,
    },
}
GOALS_S = {
    "pendulum_n160": 0.15,
    "pendulum_n300": 0.3,
    "pendulum_n400": 0.4,
    "cartpole_n600": 3.0,
}
GOAL_PEAK_GIB = 2.0


def run_case(name: str, repeats: int) -> dict[str, Any]:
    """Time one case in this process (call through a subprocess for a clean peak RSS)."""
    import gymnasium as gym
    import numpy as np
    import torch

    import pi_mdp
    from pi_pilco import PiPILCO

    torch.set_num_threads(1)
    case = CASES[name]
    env = pi_mdp.PiMDPWrapper(gym.make(case["env"]))
    model = PiPILCO(
        "RBFPolicy",
        env,
        horizon=case["horizon"],
        seed=0,
        policy_kwargs={"n_basis": 30},
        sparse_threshold=case.get("sparse_threshold", 10**9),
        num_inducing=case.get("num_inducing", 300),
        initial_state_samples=100,
    )
    # realistic data: random-action episodes of the Π env, then a short GP fit
    model.episode_steps = 100
    model._setup_learn(case["n"], None, True, "bench", False)
    callback = model._init_callback(None)
    assert model.env is not None
    model._estimate_initial_state(model.env)
    while len(model.inputs) < case["n"]:
        model._run_episode(callback, model._random_actor())
    model.inputs, model.targets = model.inputs[: case["n"]], model.targets[: case["n"]]
    model.dynamics.fit(model.inputs, model.targets, iterations=20)
    model._initialise_policy()
    model.cost = model.cost  # set by _setup_model

    def value_and_grad() -> float:
        model.policy.zero_grad()
        loss = model.predict_trajectory()[2].sum()
        loss.backward()
        return float(loss.detach())

    value_and_grad()  # warm-up: allocator, caches
    times, cpu_times = [], []
    for _ in range(repeats):
        start, cpu_start = time.perf_counter(), time.process_time()
        value_and_grad()
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu_start)
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "case": name,
        **case,
        "obs_dim": model.policy.obs_dim,
        "sparse": model.dynamics.is_sparse,
        "gp_points": int(model.dynamics.moment_params().X.shape[0]),
        "value_and_grad_s_median": float(np.median(times)),
        "value_and_grad_s_min": float(np.min(times)),
        # CPU time of this single-threaded process: less disturbed by other work on the machine
        "value_and_grad_cpu_s_median": float(np.median(cpu_times)),
        "repeats": repeats,
        "peak_rss_gib": peak_kib / 2**20,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=sorted(CASES), help="run one case here and print JSON")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case, args.repeats)))
        return {}

    from benchmarks._io import command_line, machine, write_json_atomic

    results = []
    for name in CASES:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "benchmarks.bench_pilco",
                "--case",
                name,
                "--repeats",
                str(args.repeats),
            ],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            raise RuntimeError(f"case {name} failed:\n{proc.stderr[-3000:]}")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        row["goal_s"] = GOALS_S.get(name)
        results.append(row)
        print(
            f"{name:24s} {row['value_and_grad_s_median']:7.3f} s wall "
            f"{row['value_and_grad_cpu_s_median']:7.3f} s cpu  "
            f"peak {row['peak_rss_gib']:.2f} GiB  (goal {row['goal_s']})",
            flush=True,
        )
    by_name = {r["case"]: r for r in results}
    ratio = (
        by_name["pendulum_sparse_n2000"]["value_and_grad_s_median"]
        / by_name["pendulum_n400"]["value_and_grad_s_median"]
    )
    summary = {
        "command": command_line(),
        "machine": machine(),
        "cases": results,
        "sparse_n2000_over_exact_n400": ratio,
        "goal_sparse_ratio": 1.5,
        "goal_peak_rss_gib": GOAL_PEAK_GIB,
        "reference_gpflow_port_s": {"n160": 0.8, "n300": 1.6, "n600": 14.0},
    }
    write_json_atomic(args.out, summary)
    print(f"sparse n=2000 / exact n=400: {ratio:.2f} (goal ≤ 1.5)")
    return summary


if __name__ == "__main__":
    main()
