"""Online context estimation on the pendulum: accuracy of the identifiable scales and cost.

A committed Π-PILCO pendulum policy acts on the *estimated* context (Φ_Π and Φ_Π⁻¹ with the
estimate, actions held for the model's control interval) over a grid of pole mass × length
multipliers; after 10, 20, 60 and 200 env steps the time scale √(l/g) and the torque scale
m·g·l of the estimate are compared with the truth. The same start state is also run with the
measured context, and both episodes' last states are judged by the strict criterion (a
single episode per context: an indication, not the 100-episode evaluation of pi-bench).

Usage: ``python -m benchmarks.bench_context_estimation [--model cell/model.zip] [--grid 11]
[--window 20] [--iterations 1] [--out benchmarks/results/context_estimation.json]``
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import command_line, machine, write_json_atomic

MODEL = "benchmarks/results/paper/cells/pendulum-pilco-pi-seed0/model.zip"
CHECKPOINTS = (10, 20, 60, 200)


def run_episode(
    model: Any, estimator: Any, context: dict[str, float], seed: int, steps: int
) -> dict[str, Any]:
    """One episode at ``context``; the policy maps with the estimate (or the truth if
    ``estimator`` is None). Returns the scale errors at the checkpoints and the last state."""
    import gymnasium as gym

    import pi_mdp

    env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0", context=context))
    transform = env.transform
    _, info = env.reset(seed=seed)
    natural = np.asarray(info["natural_observation"], dtype=np.float64)
    nominal = dict(model.training_context)
    if estimator is not None:
        estimator.reset(nominal)
    errors: dict[str, list[float]] = {}
    seconds: list[float] = []
    action = np.zeros(1)
    for t in range(steps):
        used = estimator.context if estimator is not None else context
        if t % model.action_repeat == 0:
            obs_pi = natural * np.asarray(transform.observation_scale(used))
            action_pi = model.predict(obs_pi)[0]
            action = np.clip(action_pi / np.asarray(transform.action_scale(used)), -2.0, 2.0)
        true_pi_action = action * np.asarray(transform.action_scale(context))
        _, _, _, _, info = env.step(true_pi_action)
        nxt = np.asarray(info["natural_observation"], dtype=np.float64)
        if estimator is not None:
            start = time.perf_counter()
            estimator.update(natural, info["natural_action"], nxt)
            seconds.append(time.perf_counter() - start)
        natural = nxt
        if estimator is not None and t + 1 in CHECKPOINTS:
            c = estimator.context
            time_scale = np.sqrt(c["l"] / c["g"]) / np.sqrt(context["l"] / context["g"]) - 1
            torque_scale = (c["m"] * c["g"] * c["l"]) / (
                context["m"] * context["g"] * context["l"]
            ) - 1
            errors[str(t + 1)] = [float(time_scale), float(torque_scale)]
    theta = float(np.arctan2(natural[1], natural[0]))
    strict = abs(theta) <= 0.1 and abs(natural[2]) <= 0.05
    refits = [s for s in seconds if s > 1e-4]
    return {"errors": errors, "strict": bool(strict), "update_seconds": refits}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=MODEL)
    parser.add_argument("--grid", type=int, default=11, help="points per axis in [0.5, 1.5]")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--window", type=int, default=20)
    parser.add_argument(
        "--iterations",
        type=int,
        default=1,
        help="Fisher steps per update (the estimator's default)",
    )
    parser.add_argument("--out", default="benchmarks/results/context_estimation.json")
    args = parser.parse_args()

    import gymnasium as gym
    import torch

    import pi_mdp
    from pi_pilco import GPContextEstimator, PiPILCO

    torch.set_num_threads(1)
    env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))
    model = PiPILCO.load(args.model, env=env)
    model.training_context = model.training_context or {"m": 1.0, "l": 1.0, "g": 10.0}
    from benchmarks.cell_run import ESTIMATOR_SETTINGS

    settings = {
        **ESTIMATOR_SETTINGS["pendulum"],
        "window": args.window,
        "iterations": args.iterations,
    }
    estimator = GPContextEstimator(model, estimate=("m", "l"), fixed={"g": 10.0}, **settings)
    multipliers = np.linspace(0.5, 1.5, args.grid)
    rows = []
    for i, a_m in enumerate(multipliers):
        for j, a_l in enumerate(multipliers):
            context = {"m": float(a_m), "l": float(a_l), "g": 10.0}
            seed = 1000 + i * args.grid + j
            estimated = run_episode(model, estimator, context, seed, args.steps)
            measured = run_episode(model, None, context, seed, args.steps)
            rows.append(
                {
                    "context": context,
                    "scale_errors": estimated["errors"],
                    "strict_estimated": estimated["strict"],
                    "strict_measured": measured["strict"],
                    "update_seconds_median": float(np.median(estimated["update_seconds"])),
                }
            )
            print(f"{context} {estimated['errors']}", flush=True)
    summary: dict[str, Any] = {}
    for k in (c for c in CHECKPOINTS if c <= args.steps):
        worst = np.array([max(abs(e) for e in r["scale_errors"][str(k)]) for r in rows])
        summary[f"within_5pct_after_{k}_steps"] = float((worst <= 0.05).mean())
    summary["strict_estimated"] = float(np.mean([r["strict_estimated"] for r in rows]))
    summary["strict_measured"] = float(np.mean([r["strict_measured"] for r in rows]))
    summary["update_seconds_median"] = float(np.median([r["update_seconds_median"] for r in rows]))
    out = {
        "command": command_line(),
        "machine": machine(),
        "model": args.model,
        "settings": settings,
        "summary": summary,
        "contexts": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(Path(args.out), out)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
