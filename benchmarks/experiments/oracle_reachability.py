"""Can the pendulum reach upright within the time-scaled oracle's horizon at each context?

The time-scaled oracle (``pi-bench oracle --env pendulum --time-scaled``) plans over
``round(40 √(length multiplier))`` control steps of 0.1 s, but the torque limit stays at
2 N·m while the torque gravity exerts grows with m·l. A heavy, long pole then needs more
pumping swings than its stretched horizon holds, and no controller can bring it upright
within the horizon that PILCO's predicted cost sees.

For every context of the oracle's 5 × 5 grid this script reports:

* ``pump_seconds``: the time that bang-bang energy pumping (the full torque in the direction
  of θ̇, which injects energy at the actuator's maximum rate at every instant) takes from
  hanging at rest to the energy of the upright pole;
* ``best_cos``: the highest cos θ (1 is upright) that any sequence of torques held for 0.1 s
  reaches within the horizon, searched by the cross-entropy method (2 000 sequences per
  iteration, 100 iterations). A search, not a proof: the lower it stays below 1, the surer
  the context is out of reach.

From the repository root (about a minute; it writes
``benchmarks/results/oracle_reachability.json``)::

    python benchmarks/experiments/oracle_reachability.py
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.oracle import DEFAULT_POINTS
from pi_mdp.envs.pendulum import pendulum_step

OUT = Path(__file__).resolve().parents[1] / "results" / "oracle_reachability.json"
NOMINAL_HORIZON = 40  # control steps, configs/pilco_pendulum.yaml
ACTION_REPEAT = 2  # env steps of 0.05 s per control step
MAX_TORQUE = 2.0  # N·m
GRAVITY = 10.0  # m/s²
REACHED = 0.99  # cos θ at which the pole counts as brought upright (within 8°)


def pump_seconds(mass: float, length: float, limit_seconds: float = 30.0) -> float | None:
    """Seconds of bang-bang energy pumping from rest hanging down to the upright energy.

    :param mass: pole mass (kg).
    :param length: pole length (m).
    :param limit_seconds: give up after this long (None is returned).
    """
    theta, theta_dot = math.pi, 0.0
    inertia = mass * length**2 / 3  # a rod about its end, as in the env's dynamics
    top = mass * GRAVITY * length / 2
    dt = 0.05
    for step in range(int(limit_seconds / dt)):
        energy = 0.5 * inertia * theta_dot**2 + top * math.cos(theta)
        if energy >= top:
            return step * dt
        torque = MAX_TORQUE if theta_dot >= 0 else -MAX_TORQUE
        theta, theta_dot = pendulum_step(theta, theta_dot, torque, mass, length, GRAVITY, dt)
    return None


def _highest_cos(torques: np.ndarray, mass: float, length: float) -> np.ndarray:
    # every row a torque sequence held ACTION_REPEAT env steps per entry; from rest hanging
    theta = np.full(torques.shape[0], math.pi)
    theta_dot = np.zeros(torques.shape[0])
    best = np.full(torques.shape[0], -1.0)
    for k in range(torques.shape[1]):
        for _ in range(ACTION_REPEAT):
            theta, theta_dot = pendulum_step(theta, theta_dot, torques[:, k], mass, length, GRAVITY)
        best = np.maximum(best, np.cos(theta))
    return best


def best_cos(
    mass: float,
    length: float,
    steps: int,
    rng: np.random.Generator,
    samples: int = 2000,
    elites: int = 100,
    iterations: int = 100,
) -> float:
    """Highest cos θ that the cross-entropy method finds within ``steps`` control steps.

    :param mass: pole mass (kg).
    :param length: pole length (m).
    :param steps: control steps of 0.1 s.
    :param rng: random generator of the search.
    :param samples: torque sequences per iteration.
    :param elites: the best sequences that the next iteration's Gaussian is fitted to.
    :param iterations: iterations of the search.
    """
    mean = np.zeros(steps)
    std = np.full(steps, MAX_TORQUE)
    best = -1.0
    for _ in range(iterations):
        torques = np.clip(mean + std * rng.standard_normal((samples, steps)), -2.0, 2.0)
        score = _highest_cos(torques, mass, length)
        top = np.argsort(score)[-elites:]
        mean, std = torques[top].mean(0), torques[top].std(0) + 0.05  # keep exploring
        best = max(best, float(score.max()))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=DEFAULT_POINTS, help="grid points per axis")
    parser.add_argument("--seed", type=int, default=0, help="seed of the search")
    parser.add_argument("--out", type=Path, default=OUT, help="the JSON file to write")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    axis = np.linspace(0.5, 1.5, args.points)
    rows: list[dict[str, Any]] = []
    for mass in axis:
        for length in axis:
            steps = max(1, round(NOMINAL_HORIZON * math.sqrt(length)))
            cos = best_cos(float(mass), float(length), steps, rng)
            pump = pump_seconds(float(mass), float(length))
            rows.append(
                {
                    "mass_multiplier": round(float(mass), 4),
                    "length_multiplier": round(float(length), 4),
                    "horizon_seconds": round(steps * 0.05 * ACTION_REPEAT, 2),
                    "pump_seconds": None if pump is None else round(pump, 2),
                    "best_cos": round(cos, 4),
                    "reachable": cos >= REACHED,
                }
            )
            print(
                f"m × {mass:.2f}, l × {length:.2f}: horizon {rows[-1]['horizon_seconds']} s, "
                f"pump {rows[-1]['pump_seconds']} s, highest cos θ {cos:.3f}",
                flush=True,
            )
    write_json_atomic(
        args.out,
        {
            "command": command_line(),
            "machine": machine(),
            "reached_at_cos": REACHED,
            "reachable": sum(row["reachable"] for row in rows),
            "contexts": rows,
        },
    )
    print(f"{sum(r['reachable'] for r in rows)} of {len(rows)} contexts reachable -> {args.out}")


if __name__ == "__main__":
    main()
