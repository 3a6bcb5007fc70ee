"""``pi-bench``: train at the nominal context, evaluate over context grids, report, reproduce.

Commands (rl-zoo's shape)::

    pi-bench train --algo pilco --env pendulum --variant pi --seed 0
    pi-bench evaluate runs/pendulum-pilco-pi-seed0
    pi-bench report runs/
    pi-bench oracle --env pendulum --out runs/paper   # PILCO trained at each of 5 x 5 contexts
    pi-bench reproduce --quick            # 10-15 minutes: Π-PILCO vs PILCO on the pendulum
    pi-bench reproduce --workers 2        # the full study of docs/benchmarks.md (hours)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from benchmarks._io import command_line
from benchmarks.registry import (
    ALGOS,
    SYSTEMS,
    VARIANTS,
    ConfigError,
    check_choice,
    check_study,
    study_config,
)

__all__ = ["main"]


def _set_pairs(pairs: list[str]) -> dict[str, Any]:
    """``key.sub=value`` pairs (values parsed as YAML) into a nested override dict."""
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ConfigError(f"--set expects key=value, got {pair!r}")
        key, raw = pair.split("=", 1)
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        try:
            node[parts[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as err:
            problem = getattr(err, "problem", None) or type(err).__name__
            raise ConfigError(f"--set {pair!r}: the value is not valid YAML: {problem}") from None
    return out


def _check_counts(args: argparse.Namespace, **minimum: int) -> None:
    """Refuse an option below its minimum (``--episodes 0``, ``--seed -1``), naming it."""
    for name, low in minimum.items():
        value = getattr(args, name)
        if value < low:
            what = "a positive integer" if low == 1 else f"an integer >= {low}"
            raise ConfigError(f"--{name} must be {what}, got {value}")


def _progress(total: int, desc: str, initial: int = 0, unit: str = "cell") -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, initial=initial)


def _single_cell_study(args: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from benchmarks.sweep import Cell

    check_choice("algorithm", args.algo, ALGOS)
    check_choice("system", args.env, SYSTEMS)
    check_choice(f"{args.algo} variant", args.variant, VARIANTS[args.algo])
    _check_counts(args, seed=0, episodes=1)
    study = {
        "systems": [args.env],
        "algos": {args.algo: {"variants": [args.variant], "seeds": [args.seed]}},
        "eval": {"n_episodes": args.episodes, "seed": 12345, "steps": 200, "grids": args.grids},
        "overrides": {args.algo: {args.env: _set_pairs(args.set)}} if args.set else {},
    }
    study = check_study(study, "the command line")
    return study, Cell(args.env, args.algo, args.variant, args.seed)


def cmd_train(args: argparse.Namespace) -> None:
    from benchmarks.sweep import cell_config, check_finished_cells, prepare_root, run_cell

    study, cell = _single_cell_study(args)
    cell_config(cell, study)  # unknown keys fail here, before any work
    root = Path(args.out)
    check_finished_cells([cell], study, root)
    prepare_root(root, study)
    study_no_eval = {**study, "eval": {**study["eval"], "grids": []}}
    run_cell(cell, study_no_eval, str(root), args.parallel_restarts)
    print(f"trained {cell.key} -> {root / 'cells' / cell.key}")


def cmd_evaluate(args: argparse.Namespace) -> None:
    import torch

    from benchmarks.sweep import Cell, evaluate_cell

    # one thread: several evaluations side by side on a small machine oversubscribe it
    torch.set_num_threads(1)

    _check_counts(args, episodes=1, seed=0)
    folder = Path(args.run)
    train = folder / "train.json"
    if not train.exists():
        raise ConfigError(f"{folder} holds no trained run (no train.json)")
    record = json.loads(train.read_text())
    system = next(k for k, v in SYSTEMS.items() if v == record["env_id"])
    from benchmarks.grids import GRID_ENV_OPTIONS, grid_applies

    foreign = [g for g in args.grids if not grid_applies(record["env_id"], g)]
    if foreign:
        raise ConfigError(
            f"--grids {' '.join(foreign)}: "
            + "; ".join(f"{g} applies to {sorted(GRID_ENV_OPTIONS[g])} only" for g in foreign)
            + f", not to {folder} ({record['env_id']})"
        )
    cell = Cell(system, record["algo"], record["variant"], int(record["seed"]))
    ev = {"n_episodes": args.episodes, "seed": args.seed, "steps": 200}
    marker = folder.parent.parent / "study.json"
    if folder.parent.name == "cells" and marker.exists():
        # a cell of a study: its evaluations must follow the study's protocol, or the report
        # would mix evaluations on different initial states
        protocol = json.loads(marker.read_text())["eval"]
        # estimated-context files are separate, and far dearer per episode: any count
        differ = [
            k
            for k in ev
            if protocol[k] != ev[k] and not (k == "n_episodes" and args.context == "estimated")
        ]
        if differ:
            asked = ", ".join(f"--{'episodes' if k == 'n_episodes' else k} {ev[k]}" for k in differ)
            held = ", ".join(f"{k}={protocol[k]!r}" for k in differ)
            flags = " ".join(
                f"--{'episodes' if k == 'n_episodes' else k} {protocol[k]}"
                for k in differ
                if k != "steps"
            )
            raise ConfigError(
                f"{folder} is a cell of the study {marker.parent}, whose protocol is {held} "
                f"({marker.name}); {asked} would mix protocols in its report"
                + (f": pass {flags}" if flags else "")
            )
    study = {"eval": {**ev, "grids": args.grids}}
    done = evaluate_cell(cell, folder, study, context=args.context)
    for grid, rec in done.items():
        strict = [r["success_strict"] for r in rec["rows"]]
        print(
            f"{cell.key} {grid} ({args.context} context): mean strict success "
            f"{sum(strict) / len(strict):.2f}"
        )


def cmd_report(args: argparse.Namespace) -> None:
    from benchmarks.report import write_report

    path = write_report(Path(args.root), command_line(), figures=not args.no_figures)
    print(path.read_text())


def cmd_reproduce(args: argparse.Namespace) -> None:
    from benchmarks.report import write_report
    from benchmarks.sweep import (
        cell_config,
        cell_done,
        cells_of,
        check_finished_cells,
        prepare_root,
        run_sweep,
    )

    name = "quick" if args.quick else "paper"
    study = study_config(args.config or name)
    if args.estimated_context:
        study["eval"]["estimated_context"] = True
    label = Path(args.config).stem if args.config else name
    bad = [pair for pair in args.only if "=" not in pair]
    if bad:
        raise ConfigError(f"--only expects FIELD=VALUE pairs, got {bad}")
    only = dict(pair.split("=", 1) for pair in args.only)
    cells = cells_of(study, only)
    if not cells:
        everything = cells_of(study)
        values = {
            f: sorted({str(getattr(c, f)) for c in everything})
            for f in ("system", "algo", "variant", "seed")
        }
        raise ConfigError(
            f"--only {' '.join(args.only)} matches no cell of the study {label}; its cells have "
            + ", ".join(f"{f} in {v}" for f, v in values.items())
        )
    for cell in cells:
        cell_config(cell, study)  # every config resolves before any work starts
    root = Path(args.out or Path("runs") / name)
    check_finished_cells(cells, study, root)
    prepare_root(root, study)
    print(f"study {label}: {len(cells)} cells -> {root}", flush=True)
    bar = _progress(len(cells), "cells", initial=sum(cell_done(c, study, root) for c in cells))
    try:
        run_sweep(
            cells,
            study,
            root,
            workers=args.workers,
            executor=args.executor,
            address=args.address,
            on_done=lambda key: bar.update(1),
            parallel_restarts=args.parallel_restarts,
        )
    except KeyboardInterrupt:
        print(
            "\ninterrupted: finished cells are kept; run the same command to resume",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
    finally:
        bar.close()
    path = write_report(root, command_line())
    print(f"summary: {path}")
    print(path.read_text())
    # a cell is left unfinished only when another process holds it (any other failure
    # raised): the report above then lacks it, which a zero exit status would hide
    held = [c.key for c in cells if not cell_done(c, study, root)]
    if held:
        raise ConfigError(
            f"the study in {root} is incomplete: {len(held)} cell(s) are being run by another "
            f"process ({', '.join(held[:5])}{' ...' if len(held) > 5 else ''}); the report "
            "covers the finished cells; run the same command again once that process ends"
        )


def cmd_oracle(args: argparse.Namespace) -> None:
    from benchmarks.oracle import (
        load_oracle,
        oracle_kind,
        oracle_markdown,
        oracle_runs,
        run_oracle,
    )
    from benchmarks.registry import algo_config, check_pilco_values
    from benchmarks.report import write_report

    check_choice("system", args.env, SYSTEMS)
    override = _set_pairs(args.set) if args.set else None
    check_pilco_values(algo_config("pilco", args.env, override), "--set")  # before any work
    root = Path(args.out)
    kind = oracle_kind(args.time_scaled)
    runs = oracle_runs(args.env, args.points, args.seed)
    done = sum((root / kind / name / "train.json").exists() for name, *_ in runs)
    print(f"{kind} {args.env}: {len(runs)} runs -> {root / kind}", flush=True)
    bar = _progress(len(runs), kind, initial=done, unit="run")
    try:
        run_oracle(
            args.env,
            root,
            args.points,
            args.seed,
            override,
            lambda _: bar.update(1),
            time_scaled=args.time_scaled,
            parallel_restarts=args.parallel_restarts,
        )
    except KeyboardInterrupt:
        print("\ninterrupted: finished runs are kept; run the same command to resume")
        raise SystemExit(130) from None
    finally:
        bar.close()
    oracle = load_oracle(root, args.env, kind)
    assert oracle is not None
    print("\n".join(oracle_markdown(oracle, args.env, kind)))
    print(f"report: {write_report(root, command_line())}")


def _add_parallel_restarts(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--parallel-restarts",
        action="store_true",
        help="PILCO: optimise the fresh policy starts in a second process beside the warm "
        "start (the same results, 1.5-2x faster, for one run on an otherwise idle 2-core "
        "machine: use it with --workers 1)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pi-bench",
        description="Train at the nominal context, evaluate over context grids, report, "
        "reproduce the paper's study.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    fmt = argparse.ArgumentDefaultsHelpFormatter
    grids = ["mass_length", "length", "mass"]  # the study's
    all_grids = [*grids, "length_fixed_radius"]  # benchmarks.grids.GRIDS (without importing it)

    p = sub.add_parser(
        "train", help="train one algorithm on one env with one seed", formatter_class=fmt
    )
    p.add_argument("--algo", required=True, help=f"one of {list(ALGOS)}")
    p.add_argument("--env", required=True, help=f"one of {list(SYSTEMS)}")
    p.add_argument(
        "--variant",
        default="pi",
        help="natural, pi (Π-wrapped env) or dr (SB3 only: context "
        "randomised over the evaluation box)",
    )
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key of configs/<algo>_<env>.yaml (repeatable): PILCO configs have "
        "sections (model.horizon=30, train.max_episodes=8), SB3 configs are flat "
        "(n_timesteps=20000, learning_rate=3e-4)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=100,
        help="evaluation episodes per context of the folder's protocol (train does not "
        "evaluate; a later evaluate uses this)",
    )
    p.add_argument(
        "--grids", nargs="*", default=grids, choices=all_grids, help="grids of the study"
    )
    p.add_argument("--out", default="runs", help="study folder")
    _add_parallel_restarts(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "evaluate", help="evaluate a trained run over context grids", formatter_class=fmt
    )
    p.add_argument("run", help="a run folder (holding train.json and model.zip)")
    p.add_argument(
        "--grids",
        nargs="+",
        default=grids,
        choices=all_grids,
        help="grids to evaluate (length_fixed_radius: the cart-pole's length sweep with the "
        "pole radius held at 0.045 m)",
    )
    p.add_argument("--episodes", type=int, default=100, help="episodes per context")
    p.add_argument("--seed", type=int, default=12345, help="seed of the initial states")
    p.add_argument(
        "--context",
        choices=("measured", "estimated"),
        default="measured",
        help="estimated: a Π policy sees an online estimate of the context, from the nominal "
        "prior (files estimated_<grid>.json)",
    )
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("report", help="figures and tables from evaluated runs", formatter_class=fmt)
    p.add_argument("root", help="a study folder (holding cells/)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "oracle",
        help="PILCO trained at each context of a coarse grid (the upper bound)",
        formatter_class=fmt,
    )
    p.add_argument("--env", required=True, help=f"one of {list(SYSTEMS)}")
    p.add_argument("--points", type=int, default=5, help="grid points per axis, in [0.5, 1.5]")
    p.add_argument("--seed", type=int, default=0, help="training seed of every run")
    p.add_argument(
        "--time-scaled",
        action="store_true",
        help="stretch horizon and episodes with the pole's time scale sqrt(l/g) "
        "(runs go to <out>/oracle_time_scaled/)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key of configs/pilco_<env>.yaml (repeatable)",
    )
    p.add_argument("--out", default="runs/paper", help="study folder (runs go to <out>/oracle/)")
    _add_parallel_restarts(p)
    p.set_defaults(func=cmd_oracle)

    p = sub.add_parser(
        "reproduce", help="the whole paper study (--quick: 10-15 minutes)", formatter_class=fmt
    )
    p.add_argument(
        "--quick", action="store_true", help="the quick study (configs/study_quick.yaml)"
    )
    p.add_argument("--config", help="a study YAML instead of study_paper/study_quick")
    p.add_argument("--out", help="study folder (default runs/<paper|quick>)")
    p.add_argument(
        "--estimated-context",
        action="store_true",
        help="also evaluate every Π cell with the context estimated online from the nominal "
        "prior (files estimated_<grid>.json; the study's eval.estimated_context)",
    )
    p.add_argument("--workers", type=int, default=2, help="local worker processes")
    p.add_argument("--executor", default="local", choices=["local", "ray"])
    p.add_argument("--address", help="Ray cluster address (default: start a local instance)")
    p.add_argument(
        "--only",
        nargs="+",
        default=[],
        metavar="FIELD=VALUE",
        help="run a subset of the cells, e.g. --only algo=pilco system=pendulum",
    )
    _add_parallel_restarts(p)
    p.set_defaults(func=cmd_reproduce)
    return parser


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``pi-bench`` and ``python -m benchmarks``."""
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except ConfigError as err:
        raise SystemExit(f"pi-bench: error: {err}") from None
    except OSError as err:
        # a read-only folder, a full disk, a missing permission: one line naming the path
        # (atomic writes leave the previous files in place, so the rerun resumes)
        raise SystemExit(f"pi-bench: error: {_os_error(err)}") from None


def _os_error(err: OSError) -> str:
    """``cannot write <path>: <reason>`` for an OSError, naming its file(s)."""
    reason = err.strerror or str(err) or type(err).__name__
    paths = [p for p in (err.filename, err.filename2) if p is not None]
    if not paths:
        return f"{reason} ({type(err).__name__})"
    return f"{' -> '.join(str(p) for p in paths)}: {reason}"


if __name__ == "__main__":
    main()
