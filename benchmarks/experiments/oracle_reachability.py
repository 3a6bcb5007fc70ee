"""Can the pendulum reach upright within the time-scaled oracle's horizon at each context?

The time-scaled oracle (``pi-bench oracle --env pendulum --time-scaled``) plans over
``round(40 √(length multiplier))`` control steps of 0.1 s, but the torque limit stays at
2 N·m while the torque gravity exerts grows with m·l. A heavy, long pole then needs more
pumping swings than its stretched horizon holds, and PILCO's predicted cost sees no upright
state to aim for. The grid and the horizons are the oracle's own (``oracle_runs``,
``time_scaled_config`` of ``configs/pilco_pendulum.yaml``).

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
from benchmarks.oracle import DEFAULT_POINTS, oracle_runs, time_scaled_config
from benchmarks.registry import algo_config
from pi_mdp.envs.pendulum import DT, MAX_TORQUE, pendulum_step

OUT = Path(__file__).resolve().parents[1] / "results" / "oracle_reachability.json"
REACHED = 0.99  # cos θ at which the pole counts as brought upright (within 8°)


def pump_seconds(
    mass: float, length: float, gravity: float, limit_seconds: float = 30.0
) -> float | None:
    """Seconds of bang-bang energy pumping from rest hanging down to the upright energy.

    :param mass: pole mass (kg).
    :param length: pole length (m).
    :param gravity: gravity (m/s²).
    :param limit_seconds: give up after this long (None is returned).
    """
    theta, theta_dot = math.pi, 0.0
    inertia = mass * length**2 / 3  # a rod about its end, as in the env's dynamics
    top = mass * gravity * length / 2
    for step in range(int(limit_seconds / DT)):
        energy = 0.5 * inertia * theta_dot**2 + top * math.cos(theta)
        if energy >= top:
            return step * DT
        torque = MAX_TORQUE if theta_dot >= 0 else -MAX_TORQUE
        theta, theta_dot = pendulum_step(theta, theta_dot, torque, mass, length, gravity, DT)
    return None


def _highest_cos(torques: np.ndarray, context: dict[str, float], repeat: int) -> np.ndarray:
    # every row a torque sequence held `repeat` env steps per entry; from rest hanging
    theta = np.full(torques.shape[0], math.pi)
    theta_dot = np.zeros(torques.shape[0])
    best = np.full(torques.shape[0], -1.0)
    m, length, g = context["m"], context["l"], context["g"]
    for k in range(torques.shape[1]):
        for _ in range(repeat):
            theta, theta_dot = pendulum_step(theta, theta_dot, torques[:, k], m, length, g, DT)
        best = np.maximum(best, np.cos(theta))
    return best


def best_cos(
    context: dict[str, float],
    steps: int,
    repeat: int,
    rng: np.random.Generator,
    samples: int = 2000,
    elites: int = 100,
    iterations: int = 100,
) -> float:
    """Highest cos θ that the cross-entropy method finds within ``steps`` control steps.

    :param context: the pendulum's ``m``, ``l`` and ``g``.
    :param steps: control steps.
    :param repeat: env steps per control step (the config's ``action_repeat``).
    :param rng: random generator of the search.
    :param samples: torque sequences per iteration.
    :param elites: the best sequences that the next iteration's Gaussian is fitted to.
    :param iterations: iterations of the search.
    """
    mean = np.zeros(steps)
    std = np.full(steps, MAX_TORQUE)
    best = -1.0
    for _ in range(iterations):
        draw = mean + std * rng.standard_normal((samples, steps))
        torques = np.clip(draw, -MAX_TORQUE, MAX_TORQUE)
        score = _highest_cos(torques, context, repeat)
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
    base = algo_config("pilco", "pendulum")
    repeat = int(base["model"].get("action_repeat", 1))
    rows: list[dict[str, Any]] = []
    # the oracle's own grid and horizons, so that the check follows its settings
    for _, mass, length, context in oracle_runs("pendulum", args.points):
        steps = time_scaled_config(base, length**0.5)["model"]["horizon"]
        cos = best_cos(context, steps, repeat, rng)
        pump = pump_seconds(context["m"], context["l"], context["g"])
        rows.append(
            {
                "mass_multiplier": round(mass, 4),
                "length_multiplier": round(length, 4),
                "horizon_seconds": round(steps * DT * repeat, 2),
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
