"""Our PILCO on the original PILCO's cart-pole: is the 20 s goal a property of the system?

Trains PILCO (or Π-PILCO) with the study's cart-pole config (``configs/pilco_cartpole.yaml``)
on the contextual cart-pole set to the system of Deisenroth & Rasmussen (2011): 0.5 kg cart,
0.5 kg pole of 0.6 m (their cart friction of 0.1 N·s/m is left out: our env has none).
Training and the strict-success evaluation (100 episodes of 10 s) use that context; each
seed is a folder ``<out>/<variant>-seed<N>`` with ``train.json`` and ``model.zip`` (``--out``,
default ``benchmarks/results/tuning/original_cartpole``), and a finished seed is not run again.
Run from the repository root::

    python benchmarks/experiments/original_cartpole.py natural 0 1 2 3 4
    python benchmarks/experiments/original_cartpole.py natural 0 1 --max-episodes 5 \
        --out benchmarks/results/tuning/original_cartpole_20s   # at most the 20 s goal
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmarks.registry import algo_config
from benchmarks.train import train_pilco

ENV_ID = "pi_mdp/CartpoleSwingup-v0"
ORIGINAL = {"pole_mass": 0.5, "pole_length": 0.6, "cart_mass": 0.5, "g": 9.81}
OUT = Path(__file__).resolve().parents[1] / "results" / "tuning" / "original_cartpole"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("variant", choices=["natural", "pi"])
    parser.add_argument("seeds", type=int, nargs="+")
    parser.add_argument("--max-episodes", type=int, help="stop after this many episodes")
    parser.add_argument("--out", type=Path, default=OUT, help="folder of the seed folders")
    args = parser.parse_args()
    override = None if args.max_episodes is None else {"train": {"max_episodes": args.max_episodes}}
    cfg = algo_config("pilco", "cartpole", override)
    for seed in args.seeds:
        folder = args.out / f"{args.variant}-seed{seed}"
        result = train_pilco(
            ENV_ID,
            args.variant,
            seed,
            cfg,
            folder,
            f"{args.variant} seed {seed}: ",
            context=ORIGINAL,
        )
        print(
            f"{args.variant} seed {seed}: solved {result['solved']} after "
            f"{result['interaction_seconds']:.1f} s ({result['train_wall_seconds']:.0f} s wall)",
            flush=True,
        )


if __name__ == "__main__":
    main()
