"""A wider PILCO cost on the cart-pole: does it find the swing-up within the 20 s goal?

PILCO's saturating cost is by default the env's reward, of width 0.5 pole lengths on the
pole tip's distance to upright (MATLAB PILCO: 0.25 m on a 0.6 m pole, 0.42 pole lengths).
A twice as narrow cost made the swing-up harder (docs/pilco.md); this trains with a wider
one, ``width`` pole lengths, everything else as in ``configs/pilco_cartpole.yaml``, for at
most 5 episodes (1 random + 4 learned = the 20 s of the goal). The strict-success check
after each episode is the study's (100 episodes of 10 s, the env's own reward for the
return). Each run is a folder ``<out>/w<width>-<variant>-seed<N>`` with ``train.json`` and
``model.zip`` (``--out``, default ``benchmarks/results/tuning/cost_width``); a finished run is
not repeated. From the repository root::

    python benchmarks/experiments/cost_width.py 1.0 natural 1 3
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym

import pi_mdp  # noqa: F401  (registers the envs)
from benchmarks.registry import algo_config
from benchmarks.train import train_pilco

ENV_ID = "pi_mdp/CartpoleSwingup-v0"
OUT = Path(__file__).resolve().parents[1] / "results" / "tuning" / "cost_width"
ENV_WIDTH = 0.5  # the env's cost_width, in pole lengths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("width", type=float, help="cost width in pole lengths")
    parser.add_argument("variant", choices=["natural", "pi"])
    parser.add_argument("seeds", type=int, nargs="+")
    parser.add_argument("--max-episodes", type=int, default=5)
    parser.add_argument("--out", type=Path, default=OUT, help="folder of the run folders")
    args = parser.parse_args()
    env: Any = gym.make(ENV_ID).unwrapped
    weight = env.reward_weight * (ENV_WIDTH / args.width) ** 2
    cfg = algo_config(
        "pilco",
        "cartpole",
        {
            "model": {"cost_weight": weight.tolist()},
            "train": {"max_episodes": args.max_episodes},
        },
    )
    for seed in args.seeds:
        folder = args.out / f"w{args.width:g}-{args.variant}-seed{seed}"
        tag = f"w={args.width:g} {args.variant} seed {seed}: "
        result = train_pilco(ENV_ID, args.variant, seed, cfg, folder, tag)
        print(
            f"{tag}solved {result['solved']} after {result['interaction_seconds']:.1f} s "
            f"({result['train_wall_seconds']:.0f} s wall)",
            flush=True,
        )


if __name__ == "__main__":
    main()
