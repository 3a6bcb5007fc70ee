"""Sample efficiency of PILCO and Π-PILCO at the nominal context (results, not a test).

For each env, variant (``pi``: Π-PILCO on a PiMDPWrapper env; ``natural``: PILCO) and seed,
trains episode by episode and, after each learned episode, measures the strict success rate
(DESIGN §5) over the evaluation episodes at the nominal context; training stops once it
reaches the target. Each run writes ``<out>/<env>/<variant>/seed<k>/train.json`` and
``model.zip`` atomically, so an interrupted sweep resumes where it stopped.

Run: ``python -m benchmarks.pilco_results --config pendulum --seeds 0 1 2 3 4``
then ``python -m benchmarks.pilco_results --summary`` for the Markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import yaml

from benchmarks._io import RESULTS_DIR, command_line

OUT = RESULTS_DIR / "pilco"
CONFIGS = Path(__file__).resolve().parent / "configs"


def load_config(name: str) -> dict[str, Any]:
    path = CONFIGS / f"pilco_{name}.yaml"
    if not path.exists():
        choices = sorted(p.stem.removeprefix("pilco_") for p in CONFIGS.glob("pilco_*.yaml"))
        raise SystemExit(f"unknown config {name!r}; choose from {choices}")
    return yaml.safe_load(path.read_text())


def run(config_name: str, variant: str, seed: int, out: Path) -> dict[str, Any]:
    """Train one run (or return its record if it exists)."""
    from benchmarks.train import train_pilco

    cfg = load_config(config_name)
    folder = out / config_name / variant / f"seed{seed}"
    prefix = f"[{config_name}/{variant}/seed{seed}] "
    return train_pilco(cfg["env"], variant, seed, cfg, folder, log_prefix=prefix)


def summary(out: Path) -> str:
    lines = [
        "| system | variant | seed | solved | episodes | interaction (s) | wall (s) "
        "| strict | paper |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for path in sorted(out.glob("*/*/seed*/train.json")):
        r = json.loads(path.read_text())
        system = path.parts[-4]
        lines.append(
            f"| {system} | {r['variant']} | {r['seed']} | {'yes' if r['solved'] else 'no'} | "
            f"{r['episodes']} | {r['interaction_seconds']:.1f} | {r['train_wall_seconds']:.0f} | "
            f"{r['final_success_strict']:.2f} | {r['final_success_paper']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="pendulum", help="pendulum or cartpole")
    parser.add_argument("--variants", nargs="+", default=["pi", "natural"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--summary", action="store_true", help="print and write SUMMARY.md")
    args = parser.parse_args(argv)
    if args.summary:
        text = summary(args.out)
        (args.out / "SUMMARY.md").write_text(
            "# PILCO and Π-PILCO at the nominal context\n\n"
            f"Made by `{command_line()}` from the runs' `result.json` files; each run's "
            "own command is in its file.\n\n" + text + "\n"
        )
        print(text)
        return
    for seed in args.seeds:
        for variant in args.variants:
            run(args.config, variant, seed, args.out)


if __name__ == "__main__":
    main()
