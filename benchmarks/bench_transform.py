"""Speed of Φ_Π and of PiMDPWrapper (a benchmark, not a test).

Measures Φ_Π on 10⁶ pendulum observations (numpy; one context, and one context per row) and
the wrapper's added cost per env step. Goals: 10⁶ observations in < 50 ms, < 20 µs per step.

Run: ``python -m benchmarks.bench_transform`` (writes ``benchmarks/results/transform.json``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

import pi_mdp
from benchmarks._io import RESULTS_DIR, command_line, machine, write_json_atomic


def best_of(
    fn: Callable[[], object], repeats: int, clock: Callable[[], float] = time.perf_counter
) -> float:
    """Best time of ``repeats`` calls (the least disturbed by the rest of the machine)."""
    times = []
    for _ in range(repeats):
        start = clock()
        fn()
        times.append(clock() - start)
    return min(times)


def per_step_cost(env: gym.Env, steps: int) -> float:
    env.reset(seed=0)
    assert env.action_space.shape is not None
    action = np.zeros(env.action_space.shape, dtype=np.float32)

    def run() -> None:
        for _ in range(steps):
            env.step(action)

    return best_of(run, 5) / steps


def main(argv: list[str] | None = None) -> dict[str, object]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="observations per call")
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per timing")
    parser.add_argument("--out", type=Path, default=RESULTS_DIR / "transform.json")
    args = parser.parse_args(argv)

    spec = pi_mdp.UnitSpec.from_dict(
        gym.spec("pi_mdp/Pendulum-v0").make().unwrapped.metadata["units"]
    )
    transform = pi_mdp.PiTransform(spec)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(args.n, 3))
    one_context = {"m": 1.3, "l": 0.8, "g": 10.0}
    per_row = rng.uniform(0.5, 1.5, size=(args.n, 3)) * np.array([1.0, 1.0, 10.0])

    t_one = best_of(lambda: transform.observation_to_pi(obs, one_context), 7)
    t_rows = best_of(lambda: transform.observation_to_pi(obs, per_row), 7)
    # CPU time of this process: what the transform costs when it has a core to itself
    cpu_one = best_of(lambda: transform.observation_to_pi(obs, one_context), 7, time.process_time)
    cpu_rows = best_of(lambda: transform.observation_to_pi(obs, per_row), 7, time.process_time)
    natural = per_step_cost(gym.make("pi_mdp/Pendulum-v0"), args.steps)
    wrapped = per_step_cost(pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0")), args.steps)

    result = {
        "command": command_line(),
        "machine": machine(),
        "n_observations": args.n,
        "phi_pi_one_context_ms": 1e3 * t_one,
        "phi_pi_context_per_row_ms": 1e3 * t_rows,
        "phi_pi_one_context_cpu_ms": 1e3 * cpu_one,
        "phi_pi_context_per_row_cpu_ms": 1e3 * cpu_rows,
        "natural_step_us": 1e6 * natural,
        "wrapped_step_us": 1e6 * wrapped,
        "wrapper_added_us_per_step": 1e6 * (wrapped - natural),
        "goals": {"phi_pi_ms": 50.0, "wrapper_added_us_per_step": 20.0},
    }
    write_json_atomic(args.out, result)
    for key in (
        "phi_pi_one_context_ms",
        "phi_pi_context_per_row_ms",
        "phi_pi_one_context_cpu_ms",
        "phi_pi_context_per_row_cpu_ms",
        "wrapper_added_us_per_step",
    ):
        print(f"{key:32s} {result[key]:8.2f}")
    return result


if __name__ == "__main__":
    main()
