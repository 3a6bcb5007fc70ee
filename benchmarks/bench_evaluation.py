"""Speed of the evaluation engine (a benchmark, not a test).

Times all 11 × 11 × 100 evaluation episodes (200 steps each) of one RBF policy of PiPILCO's
kind (30 basis functions, Π units, control every 2 env steps) on each system.
Goals on 2 cores: ≤ 30 s on the pendulum, ≤ 10 min on the cart-pole.

Run: ``python -m benchmarks.bench_evaluation``
(writes ``benchmarks/results/evaluation_speed.json``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import pi_mdp
from benchmarks._io import RESULTS_DIR, command_line, machine, write_json_atomic
from benchmarks.evaluation import evaluate
from benchmarks.grids import make_grid
from pi_pilco.policies import RBFPolicy

GOALS_S = {"pi_mdp/Pendulum-v0": 30.0, "pi_mdp/CartpoleSwingup-v0": 600.0}


def time_system(env_id: str, n_episodes: int) -> dict[str, float]:
    env = pi_mdp.PiMDPWrapper(gym.make(env_id))
    policy = RBFPolicy(env.observation_space, env.action_space, n_basis=30)  # type: ignore[arg-type]
    d = policy.obs_dim
    policy.initialise(
        torch.zeros(d, dtype=torch.float64),
        torch.ones(d, dtype=torch.float64),
        torch.Generator().manual_seed(0),
    )

    def act(obs: np.ndarray) -> np.ndarray:  # the batched policy function of PILCO cells
        with torch.no_grad():
            return policy(torch.as_tensor(obs, dtype=torch.float64)).numpy()

    grid = make_grid(env_id, "mass_length")
    start, cpu = time.perf_counter(), time.process_time()
    evaluate(
        act,
        env_id,
        grid.contexts,
        n_episodes=n_episodes,
        control_interval=2,
        transform=env.transform,
    )
    return {
        "episodes": len(grid.contexts) * n_episodes,
        "wall_s": time.perf_counter() - start,
        "cpu_s": time.process_time() - cpu,
        "goal_s": GOALS_S[env_id],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, default=RESULTS_DIR / "evaluation_speed.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    results = {env_id: time_system(env_id, args.episodes) for env_id in GOALS_S}
    for env_id, r in results.items():
        print(
            f"{env_id:28s} {r['episodes']} episodes: {r['wall_s']:.1f} s wall, "
            f"{r['cpu_s']:.1f} s cpu (goal {r['goal_s']:.0f} s)"
        )
    write_json_atomic(
        args.out, {"command": command_line(), "machine": machine(), "results": results}
    )


if __name__ == "__main__":
    main()
