"""Aggregate evaluated cells into the study's tables, figures and Markdown summary."""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import (
    TMP_MARK,
    decode_array,
    remove_stale_temps,
    write_json_atomic,
    write_text_atomic,
)
from benchmarks.grids import GRIDS, grid_applies
from benchmarks.locks import exclusive_lock
from benchmarks.metrics import bootstrap_ci, controllable_area, controllable_area_curve
from benchmarks.registry import SYSTEMS as SYSTEM_NAMES
from benchmarks.registry import ConfigError

__all__ = ["TAUS", "aggregate", "load_cells", "nominal_index", "success_rates", "write_report"]

TAUS = np.linspace(0.0, 1.0, 51)
Group = tuple[str, str, str]  # system, algo, variant
_FIGURE_PATTERNS = (
    "heatmaps_*.png",
    "control_area_*.png",
    "learning_curves_*.png",
    "equivariance_*.png",
    "equivariance_*.json",
    "oracle_*.png",
    "estimation_*.png",
    "radius_*.png",
    "estimation_*.json",
)


def load_cells(
    root: Path, skipped: list[str] | None = None, check_models: bool = False
) -> dict[Group, dict[int, dict[str, Any]]]:
    """``{(system, algo, variant): {seed: {"train": ..., grid: eval record}}}`` from disk.

    :param root: the study folder.
    :param skipped: if given, receives ``"<cell>: <why>"`` for each cell left out because a
        file of it cannot be read (a truncated JSON or PILCO model); else such a cell raises.
    :param check_models: also check that each PILCO cell's ``model.zip`` loads (the
        report's figures load them).
    """
    groups: dict[Group, dict[int, dict[str, Any]]] = defaultdict(dict)
    marker = root / "study.json"
    # a cell still being evaluated (a report during a sweep) would enter some grids' rows
    # and not others: only cells with every grid of the study are read
    wanted = set(json.loads(marker.read_text())["eval"]["grids"]) if marker.exists() else set()
    for train_path in sorted((root / "cells").glob("*/train.json")):
        folder = train_path.parent
        try:
            evals = {
                p.stem.removeprefix("eval_"): json.loads(p.read_text())
                for p in folder.glob("eval_*.json")
            }
            if not evals:
                continue
            cell = next(iter(evals.values()))["cell"]
            env_id = SYSTEM_NAMES.get(cell["system"], "")
            if not {g for g in wanted if grid_applies(env_id, g)} <= set(evals):
                continue
            train = json.loads(train_path.read_text())
            if check_models and cell["algo"] == "pilco":
                _check_pilco_model(folder / "model.zip")  # the figures load it
        except (ValueError, KeyError, OSError) as err:
            if skipped is None:
                raise
            skipped.append(f"{folder.name}: {err}")
            continue
        group = (cell["system"], cell["algo"], cell["variant"])
        groups[group][cell["seed"]] = {"train": train, **evals, "folder": str(folder)}
    return dict(groups)


def _check_pilco_model(path: Path) -> None:
    """Raise ValueError naming ``path`` if it is not a readable PiPILCO model."""
    from pi_pilco import PiPILCO

    try:
        PiPILCO.load(path)
    except Exception as err:  # a truncated zip fails in many ways
        raise ValueError(f"{path.name} cannot be read ({type(err).__name__}: {err})") from err


def nominal_index(record: dict[str, Any]) -> int:
    """Index of the training context (mass and length multipliers 1) in an evaluation
    record's contexts: the nearest one where the grid lacks it exactly."""
    mass = np.asarray(record["mass_multipliers"])
    length = np.asarray(record["length_multipliers"])
    return int(np.argmin(np.abs(mass - 1.0) + np.abs(length - 1.0)))


def success_rates(record: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Strict and paper success rate per context of an evaluation record: recomputed from the
    stored final observations with today's criteria (:func:`benchmarks.evaluation.success_of`)
    where the record has them, else as the evaluation stored them."""
    rows = record["rows"]
    if "final_observations" not in record:
        strict = np.array([r["success_strict"] for r in rows])
        return strict, np.array([r["success_paper"] for r in rows])
    from benchmarks.evaluation import success_of

    success = success_of(decode_array(record["final_observations"]), record["meta"]["env_id"])
    return success["strict"].mean(axis=-1), success["paper"].mean(axis=-1)


def _per_seed(record: dict[str, Any]) -> dict[str, Any]:
    rows = record["rows"]
    returns = np.array([r["mean_return"] for r in rows])
    strict, paper = success_rates(record)
    nominal = nominal_index(record)
    r_train = float(returns[nominal])
    return {
        "returns": returns,
        "strict": strict,
        "paper": paper,
        "r_train": r_train,
        "s09": controllable_area(returns, r_train, 0.9),
        "curve": controllable_area_curve(returns, r_train, TAUS),
        "frac_strict": float(np.mean(strict >= 0.9)),
        "strict_area": float(np.mean(strict)),
        "gap": float(np.mean(r_train - returns)),
        "solved_nominal": bool(strict[nominal] >= 0.9),
    }


def aggregate(groups: dict[Group, dict[int, dict[str, Any]]]) -> dict[Group, dict[str, Any]]:
    """Per group and grid: per-seed metrics and their mean with 95 % bootstrap intervals."""
    out: dict[Group, dict[str, Any]] = {}
    for group, seeds in sorted(groups.items()):
        entry: dict[str, Any] = {"seeds": sorted(seeds)}
        for grid in GRIDS:
            per = [_per_seed(seeds[s][grid]) for s in sorted(seeds) if grid in seeds[s]]
            if not per:
                continue
            record = next(seeds[s][grid] for s in sorted(seeds) if grid in seeds[s])
            entry[grid] = {
                "shape": record["shape"],
                "mass_multipliers": record["mass_multipliers"],
                "length_multipliers": record["length_multipliers"],
                "strict_mean": np.mean([p["strict"] for p in per], axis=0),
                "paper_mean": np.mean([p["paper"] for p in per], axis=0),
                "returns_mean": np.mean([p["returns"] for p in per], axis=0),
                "curves": np.array([p["curve"] for p in per]),
                "s09": bootstrap_ci([p["s09"] for p in per]),
                "frac_strict": bootstrap_ci([p["frac_strict"] for p in per]),
                "strict_area": bootstrap_ci([p["strict_area"] for p in per]),
                "r_train": bootstrap_ci([p["r_train"] for p in per]),
                "gap": bootstrap_ci([p["gap"] for p in per]),
                "n_seeds": len(per),
                "n_solved_nominal": int(sum(p["solved_nominal"] for p in per)),
                # the same figures over the seeds that solved their training context: a seed
                # that fails there averages a policy that fails everywhere into the row
                "solved": _solved_only([p for p in per if p["solved_nominal"]]),
            }
        out[group] = entry
    return out


def _solved_only(per: list[dict[str, Any]]) -> dict[str, Any]:
    """The headline figures' means and intervals over the given (solved) seeds."""
    out: dict[str, Any] = {"n_seeds": len(per)}
    for key in ("s09", "frac_strict", "r_train", "gap", "strict_area"):
        out[key] = bootstrap_ci([p[key] for p in per]) if per else None
    return out


#: fewest training seeds for which a bootstrap interval is shown: with 2 seeds the
#: percentile bootstrap gives [min, max] (about 50 % coverage), with 1 a point
MIN_SEEDS_FOR_CI = 3


def _fmt(ci: tuple[float, float, float], n_seeds: int, digits: int = 2) -> str:
    mean, low, high = ci
    if n_seeds >= MIN_SEEDS_FOR_CI:
        return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"
    if n_seeds == 1:
        return f"{mean:.{digits}f} (1 seed)"
    return f"{mean:.{digits}f} ({n_seeds} seeds: {low:.{digits}f}–{high:.{digits}f})"


def headline_rows(
    agg: dict[Group, dict[str, Any]], solved_only: bool = False
) -> list[dict[str, Any]]:
    """The headline table: S(0.9) and the strict-success fraction on the 2-D grid.

    :param solved_only: over the seeds that solved their training context only (groups with
        none are left out).
    """
    rows = []
    for (system, algo, variant), entry in agg.items():
        g = entry.get("mass_length")
        if g is None:
            continue
        figures = g["solved"] if solved_only else g
        n = figures["n_seeds"]
        if not n:  # no seed solved its training context
            continue
        counts = (
            {"solved seeds": f"{n} of {g['n_seeds']}"}
            if solved_only
            else {"seeds": n, "solved at c_train": f"{g['n_solved_nominal']}/{n}"}
        )
        rows.append(
            {
                "system": system,
                "algo": algo,
                "variant": variant,
                **counts,
                "S(0.9)": _fmt(figures["s09"], n),
                "strict>=0.9": _fmt(figures["frac_strict"], n),
                "R(c_train)": _fmt(figures["r_train"], n, 1),
                "mean GenGap": _fmt(figures["gap"], n, 1),
            }
        )
    return rows


def radius_rows(agg: dict[Group, dict[str, Any]]) -> list[dict[str, Any]]:
    """The robustness rows of the cart-pole's pole radius: strict success along the length
    sweep with the radius scaled with the length (the env's default) and held at 0.045 m."""
    rows = []
    for (system, algo, variant), entry in agg.items():
        scaled, fixed = entry.get("length"), entry.get("length_fixed_radius")
        if scaled is None or fixed is None:
            continue
        half = int(np.argmin(np.abs(np.asarray(scaled["length_multipliers"]) - 0.5)))
        rows.append(
            {
                "system": system,
                "algo": algo,
                "variant": variant,
                "seeds": fixed["n_seeds"],
                "strict, radius ∝ length": _fmt(scaled["strict_area"], scaled["n_seeds"]),
                "strict, radius 0.045 m": _fmt(fixed["strict_area"], fixed["n_seeds"]),
                "at length × 0.5: ∝ / fixed": f"{scaled['strict_mean'][half]:.2f} / "
                f"{fixed['strict_mean'][half]:.2f}",
                "solved seeds: ∝ / fixed": _solved_pair(scaled["solved"], fixed["solved"]),
            }
        )
    return rows


def _solved_pair(scaled: dict[str, Any], fixed: dict[str, Any]) -> str:
    """``"n: a / b"``, the mean strict success over the solved seeds of two sweeps."""
    if not scaled["n_seeds"] or not fixed["n_seeds"]:
        return "none solved"
    return f"{scaled['n_seeds']}: {scaled['strict_area'][0]:.2f} / {fixed['strict_area'][0]:.2f}"


def _markdown_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "(no evaluated cells yet)"
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def write_report(root: Path, command: str, figures: bool = True) -> Path:
    """Write ``report/summary.md``, ``headline.csv``, ``metrics.json`` and the figures.

    One report at a time per study folder: a second writer waits for the first.

    :param root: the study folder (its ``cells/`` are read).
    :param command: the command line recorded in the summary.
    :param figures: also draw the PNG figures and TensorBoard images.
    :return: the path of ``summary.md``.
    :raises ConfigError: if ``root`` holds neither ``cells/`` nor ``oracle/`` (a mistyped
        path).
    """
    from benchmarks.oracle import KINDS

    if not any((root / d).is_dir() for d in ("cells", *KINDS)):
        raise ConfigError(f"{root} is not a study folder: it holds no cells/ (nor oracle/)")
    report = root / "report"
    with exclusive_lock(root / ".locks" / "report.lock", "this report"):
        remove_stale_temps(root)
        # the report is written into a folder of its own and swapped in whole: a failure or
        # a kill midway leaves the previous report as it was, never a mix of two
        staging = root / f".report{TMP_MARK}{os.getpid()}"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
        try:
            if not figures and report.is_dir():  # tables only: the figures stay as they are
                for path in [p for pat in _FIGURE_PATTERNS for p in report.glob(pat)]:
                    shutil.copy2(path, staging / path.name)
                if (report / "tb").is_dir():
                    shutil.copytree(report / "tb", staging / "tb")
            _write_report(root, staging, command, figures)
            old = root / f".report.old{TMP_MARK}{os.getpid()}"
            if report.exists():
                os.replace(report, old)
            os.replace(staging, report)
            shutil.rmtree(old, ignore_errors=True)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    return report / "summary.md"


def unfinished_cells(root: Path) -> tuple[int, list[str]]:
    """The cells of the study in ``root`` (its ``study.json``) and the keys of those not yet
    trained and evaluated on every grid; ``(0, [])`` for a folder without a study config of
    its own (none, or one merged from several runs, whose seeds × variants were never all
    meant to run).

    :param root: the study folder.
    """
    from benchmarks.cells import cell_done, cells_of

    path = root / "study.json"
    try:
        study = json.loads(path.read_text())
    except (OSError, ValueError):
        return 0, []
    if not isinstance(study, dict) or "pairs" in study:
        return 0, []
    cells = cells_of(study)
    return len(cells), [c.key for c in cells if not cell_done(c, study, root)]


def _write_report(root: Path, report: Path, command: str, figures: bool) -> Path:
    skipped: list[str] = []
    groups = load_cells(root, skipped, check_models=figures)
    for why in skipped:
        print(f"pi-bench: warning: skipped cell {why}", file=sys.stderr)
    agg = aggregate(groups)
    rows = headline_rows(agg)
    table = io.StringIO(newline="")
    if rows:
        writer = csv.DictWriter(table, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_text_atomic(report / "headline.csv", table.getvalue())
    metrics = {
        "/".join(group): {
            grid: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in vals.items()}
            for grid, vals in entry.items()
            if isinstance(vals, dict)
        }
        for group, entry in agg.items()
    }
    write_json_atomic(report / "metrics.json", {"taus": TAUS.tolist(), "groups": metrics})
    from benchmarks.oracle import KINDS, load_oracle, oracle_markdown

    oracles = {
        (kind, s): o
        for kind in KINDS
        for s in SYSTEM_NAMES
        if (o := load_oracle(root, s, kind)) is not None
    }
    figure_paths: list[Path] = []
    if figures and (agg or oracles):
        from benchmarks.plots import all_figures

        figure_paths = all_figures(agg, groups, report, oracles)
    from benchmarks.reliability import (
        evaluation_seconds,
        reliability,
        reliability_rows,
        training_rows,
    )

    pilco_cells = [
        data
        for (_, algo, _), seeds in sorted(groups.items())
        if algo == "pilco"
        for _, data in sorted(seeds.items())
    ]
    trained = [data["train"] for data in pilco_cells]
    evaluations = [evaluation_seconds(Path(data["folder"])) for data in pilco_cells]
    pilco_rows = training_rows(trained)
    text = [
        "# Generalisation study",
        "",
        f"Made by `{command}`. Cells (training runs) are under `cells/`, each with its config, "
        "policy and evaluation JSON (and TensorBoard logs where it was trained; a repository "
        "keeps them out). Success rates are recomputed from the evaluation files' final states "
        "where they have them (strict: velocities within 0.05, the pole within 0.1 rad of "
        "upright and, on the cart-pole, the cart within 0.5 m of the centre); files without "
        "final states count success as they were evaluated.",
        "",
    ]
    n_cells, unfinished = unfinished_cells(root)
    if unfinished:
        # a partial study's tables look like a whole one's: say which cells they lack
        shown = ", ".join(f"`{key}`" for key in unfinished[:20])
        text += [
            f"**Incomplete:** {len(unfinished)} of the study's {n_cells} cells (`study.json`) "
            f"are not finished (the tables below hold what they have done so far): {shown}"
            + (f" and {len(unfinished) - 20} more." if len(unfinished) > 20 else "."),
            "",
        ]
    text += [
        "## Headline (11 × 11 grid of pole mass × length multipliers in [0.5, 1.5])",
        "",
        "S(0.9): fraction of the grid where the mean return is at least 0.9 of the return at "
        "the training context; strict>=0.9: fraction of grid cells whose strict success rate is "
        "at least 0.9. Means over training seeds with 95 % percentile-bootstrap intervals "
        f"where there are at least {MIN_SEEDS_FOR_CI} seeds (with 2, the range of the two; "
        "with 3 the interval is still wide and rough). solved at "
        "c_train: seeds whose strict success at the training context is at least 0.9. S(τ) is "
        "relative to the return at the training context, so a seed that fails there (R(c_train) "
        "near 0) scores a high S(τ) by doing equally badly everywhere: read S(τ) together with "
        "the solved column and R(c_train).",
        "",
        _markdown_table(rows),
        "",
        "### The same over the seeds that solved the training context",
        "",
        "Seeds whose strict success at the training context is below 0.9 left out (how many "
        "are kept is in the first column): what a policy that learned its task transfers.",
        "",
        _markdown_table(headline_rows(agg, solved_only=True)),
        "",
        "## PILCO training at the nominal context",
        "",
        "Seeds that solved the training context (strict success at least 0.9 on the "
        "stopping test's start states) within the episode cap, and the medians over them:",
        "",
        _markdown_table(reliability_rows(reliability(trained, evaluations))),
        "",
        _markdown_table(pilco_rows),
        "",
    ]
    from benchmarks.estimation_report import estimation_data, estimation_rows

    estimated = [
        row
        for system in sorted({g[0] for g in groups})
        if (found := estimation_data(groups, system)) is not None
        for row in estimation_rows(found)
    ]
    if estimated:
        text += [
            "## Π policies with the context estimated online",
            "",
            "Mean strict success over each grid with the measured context and with the "
            "context estimated online from the nominal prior (its share of the measured), "
            "beside the baseline that needs no context (natural PILCO; SB3 with context "
            "randomisation); the last two columns over the seeds that solved their training "
            "context (how many, then the means). Per-context maps: `estimation_<system>.png`.",
            "",
            _markdown_table(estimated),
            "",
        ]
    radius = radius_rows(agg)
    if radius:
        text += [
            "## Robustness: the cart-pole pole's radius",
            "",
            "Mean strict success over the 21-point pole-length sweep with the pole's radius "
            "scaled with its length (the env's default: geometric similarity, which keeps the "
            "Π-dynamics exact) and held at 0.045 m (realworldrl_suite's convention, under "
            "which a shorter pole is relatively thicker and Φ_Π is no longer exact).",
            "",
            _markdown_table(radius),
            "",
        ]
    if oracles:
        text += [
            "## Oracle: PILCO trained at each context",
            "",
            "Natural PILCO with the study's settings, trained anew at each context of a coarse "
            "grid and evaluated there (100 episodes): strict success at its own context "
            "(✗ = not solved within the episode budget). What PILCO reaches under the fixed "
            "actuator limit when it need not transfer: compare with the heatmaps above.",
            "",
        ]
        for (kind, system), oracle in oracles.items():
            text += [*oracle_markdown(oracle, system, kind), ""]
    if skipped:
        text += ["## Cells left out", "", "Files that cannot be read:", ""]
        text += [f"* {why}" for why in skipped] + [""]
    text += ["## Figures", ""]
    text += [f"![{p.stem}]({p.name})" for p in figure_paths]
    path = report / "summary.md"
    write_text_atomic(path, "\n".join(text) + "\n")
    return path
