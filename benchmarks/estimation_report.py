"""The report's view of evaluations with an estimated context (``pi-bench evaluate --context
estimated``): strict success with the measured and with the estimated context side by side
(over the (mass, length) grid, with a map of the error of the scales Φ_Π uses after 20
steps, and along the 1-D sweeps)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import decode_array
from benchmarks.report import Group, nominal_index, success_rates

__all__ = ["estimation_data", "estimation_figure", "estimation_rows", "scale_errors"]

#: env steps after which the estimation error is mapped
ERROR_STEP = "20"


def scale_errors(record: dict[str, Any], step: str = ERROR_STEP) -> np.ndarray:
    """Per context and episode, the largest relative error of the Φ_Π scales (observation
    and action scales of the estimate against the truth's) after ``step`` env steps:
    on the pendulum the time scale √(l/g) and the torque scale m·g·l. ``(n_contexts, n_ep)``.

    :param record: an ``estimated_<grid>.json`` record.
    :param step: one of the record's checkpoints.
    """
    import gymnasium as gym

    import pi_mdp  # noqa: F401  (registers the envs)
    from pi_mdp import PiTransform

    env_id = record["meta"]["env_id"]
    transform = PiTransform(gym.make(env_id).unwrapped.metadata["units"])
    names = record["context_names"]
    estimates = decode_array(record["estimates"][step]).astype(np.float64)  # (C, N, K)
    n_ctx, n_ep, _ = estimates.shape
    truth = np.array([[row[k] for k in names] for row in record["rows"]], dtype=np.float64)
    truth = np.repeat(truth[:, None, :], n_ep, axis=1).reshape(n_ctx * n_ep, -1)
    flat = estimates.reshape(n_ctx * n_ep, -1)

    def scales(rows: np.ndarray) -> np.ndarray:
        context = {k: rows[:, i] for i, k in enumerate(names)}
        return np.concatenate(
            [transform.observation_scale(context), transform.action_scale(context)], axis=-1
        )

    error = np.abs(scales(flat) / scales(truth) - 1.0).max(axis=-1)
    return error.reshape(n_ctx, n_ep)


def estimation_data(
    groups: dict[Group, dict[int, dict[str, Any]]], system: str
) -> dict[str, Any] | None:
    """Per grid and Π group of ``system`` with seeds evaluated both ways: mean strict success
    measured and estimated per context, the median scale error after 20 steps, and the
    fraction of contexts with strict success ≥ 0.9 (means over those seeds). None when no
    cell of ``system`` was evaluated with an estimated context."""
    out: dict[str, Any] = {"system": system, "error_step": int(ERROR_STEP), "grids": {}}
    for (sys_name, algo, variant), seeds in sorted(groups.items()):
        if sys_name != system or variant != "pi":
            continue
        for seed, entry in sorted(seeds.items()):
            for path in sorted(Path(entry["folder"]).glob("estimated_*.json")):
                grid = path.stem.removeprefix("estimated_")
                if grid not in entry:  # no measured evaluation to compare with
                    continue
                record = json.loads(path.read_text())
                g = out["grids"].setdefault(
                    grid,
                    {
                        "shape": record["shape"],
                        "mass_multipliers": record["mass_multipliers"],
                        "length_multipliers": record["length_multipliers"],
                        "n_episodes": record["meta"]["n_episodes"],
                        "groups": {},
                    },
                )
                acc = g["groups"].setdefault(
                    algo, {"seeds": [], "measured": [], "estimated": [], "errors": []}
                )
                acc["seeds"].append(seed)
                acc["measured"].append(success_rates(entry[grid])[0])
                acc["estimated"].append(success_rates(record)[0])
                acc["errors"].append(np.median(scale_errors(record), axis=1))
    for grid_name, g in out["grids"].items():
        for algo, acc in g["groups"].items():
            solved = [
                i
                for i, m in enumerate(acc["measured"])
                if m[nominal_index(g)] >= 0.9  # solved its training context (measured)
            ]
            baseline = _baseline(groups, system, algo, grid_name)
            g["groups"][algo] = {
                "seeds": acc["seeds"],
                "strict_measured": np.mean(acc["measured"], axis=0).tolist(),
                "strict_estimated": np.mean(acc["estimated"], axis=0).tolist(),
                "median_scale_error": np.mean(acc["errors"], axis=0).tolist(),
                # the identifiability figure: the share of contexts whose median error of the
                # Φ_Π scales after 20 steps is below 5 % (mean over the seeds)
                "share_within_5pct": float(np.mean([np.mean(e < 0.05) for e in acc["errors"]])),
                # the strict-success area: success integrated over the box (comparable across
                # episode counts), and the share of contexts at >= 0.9
                "mean_strict_measured": float(np.mean(acc["measured"])),
                "mean_strict_estimated": float(np.mean(acc["estimated"])),
                "area_measured": float(np.mean([np.mean(m >= 0.9) for m in acc["measured"]])),
                "area_estimated": float(np.mean([np.mean(e >= 0.9) for e in acc["estimated"]])),
                # the same over the seeds that solved their training context
                "solved_seeds": [acc["seeds"][i] for i in solved],
                "mean_strict_measured_solved": _mean_of([acc["measured"][i] for i in solved]),
                "mean_strict_estimated_solved": _mean_of([acc["estimated"][i] for i in solved]),
                # the baseline that needs no context: natural PILCO, or the SB3 algorithm
                # trained with context randomisation
                **baseline,
            }
    return out if out["grids"] else None


def _mean_of(rates: list[np.ndarray]) -> float | None:
    return float(np.mean(rates)) if rates else None


def _baseline(
    groups: dict[Group, dict[int, dict[str, Any]]], system: str, algo: str, grid: str
) -> dict[str, Any]:
    """Mean strict success on ``grid`` of the group that needs no context (natural PILCO for
    PILCO, the ``dr`` variant for an SB3 algorithm), over all and over its solved seeds."""
    variant = "natural" if algo == "pilco" else "dr"
    seeds = groups.get((system, algo, variant), {})
    rates = [success_rates(e[grid])[0] for _, e in sorted(seeds.items()) if grid in e]
    if not rates:
        return {}
    nominal = nominal_index(next(e[grid] for e in seeds.values() if grid in e))
    solved = [r for r in rates if r[nominal] >= 0.9]
    return {
        "baseline": variant,
        "baseline_seeds": len(rates),
        "baseline_mean_strict": float(np.mean(rates)),
        "baseline_solved_seeds": len(solved),
        "baseline_mean_strict_solved": _mean_of(solved),
    }


def estimation_rows(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The summary's table: mean strict success over each grid with the measured and the
    estimated context and the baseline needing no context, over all and over solved seeds."""

    def fmt(value: float | None) -> str:
        return "—" if value is None else f"{value:.3f}"

    rows = []
    for grid, g in data["grids"].items():
        for algo, e in g["groups"].items():
            ratio = e["mean_strict_estimated"] / max(e["mean_strict_measured"], 1e-12)
            rows.append(
                {
                    "system": data["system"],
                    "grid": grid,
                    "algo": algo,
                    "seeds": len(e["seeds"]),
                    "measured": fmt(e["mean_strict_measured"]),
                    "estimated": f"{e['mean_strict_estimated']:.3f} ({100 * ratio:.0f} %)",
                    f"scales within 5 % after {data['error_step']} steps": (
                        f"{100 * e['share_within_5pct']:.0f} % of contexts"
                    ),
                    "no-context baseline": (
                        f"{e['baseline']} {e['baseline_mean_strict']:.3f}"
                        if "baseline" in e
                        else "—"
                    ),
                    "solved seeds: measured / estimated": (
                        f"{len(e['solved_seeds'])}: {fmt(e['mean_strict_measured_solved'])} / "
                        f"{fmt(e['mean_strict_estimated_solved'])}"
                    ),
                    "baseline, solved seeds": (
                        f"{e['baseline_solved_seeds']}: {fmt(e['baseline_mean_strict_solved'])}"
                        if "baseline" in e
                        else "—"
                    ),
                }
            )
    return rows


def estimation_figure(data: dict[str, Any]) -> Any:
    """The (mass, length) grid: one row per algorithm with strict success measured, estimated
    and the scale-error map; the 1-D sweeps: strict success measured (solid) and estimated
    (dashed) along the swept multiplier, and the scale error along each sweep. None when
    there is nothing to draw."""
    import matplotlib.pyplot as plt

    from benchmarks.plots import _label

    grids = data["grids"]
    two_d = grids.get("mass_length")
    sweeps = [g for g in ("length", "mass") if g in grids]
    rows = (len(two_d["groups"]) if two_d else 0) + (1 if sweeps else 0)
    if not rows:
        return None
    fig, axes = plt.subplots(
        rows, 3, figsize=(12.5, 3.4 * rows + 0.5), squeeze=False, constrained_layout=True
    )
    row = 0
    if two_d:
        n_mass, n_length = two_d["shape"]
        mass = np.asarray(two_d["mass_multipliers"]).reshape(n_mass, n_length)[:, 0]
        length = np.asarray(two_d["length_multipliers"]).reshape(n_mass, n_length)[0]
        extent = (length[0] - 0.05, length[-1] + 0.05, mass[0] - 0.05, mass[-1] + 0.05)
        for algo, entry in two_d["groups"].items():
            n = len(entry["seeds"])
            label = f"{_label(algo, 'pi')} ({n} seed{'s' * (n != 1)})"
            panels = (
                ("strict_measured", "measured context", "viridis", 1.0, "strict success"),
                ("strict_estimated", "estimated online", "viridis", 1.0, "strict success"),
                ("median_scale_error", f"Φ_Π scale error after {data['error_step']} steps",
                 "magma_r", 0.2, "median relative error"),
            )  # fmt: skip
            for j, (key, title, cmap, high, bar) in enumerate(panels):
                ax = axes[row][j]
                grid = np.asarray(entry[key]).reshape(n_mass, n_length)
                image = ax.imshow(
                    grid, origin="lower", vmin=0.0, vmax=high, cmap=cmap, extent=extent,
                    aspect="auto",
                )  # fmt: skip
                ax.plot(1.0, 1.0, "r+", ms=10, mew=2)
                ax.set_title(f"{label}: {title}", fontsize=9)
                ax.set_xlabel("pole length multiplier")
                ax.set_ylabel("pole mass multiplier")
                fig.colorbar(image, ax=ax, shrink=0.8, label=bar)
            row += 1
    if sweeps:
        # the last panel is the identifiability figure of the sweeps: how far the Φ_Π scales
        # are off after the error step, per swept multiplier (log scale: the errors span 0.1 %
        # to tens of %)
        errors = axes[row][2]
        styles = {"length": "-o", "mass": ":s"}
        for j, name in enumerate(sweeps):
            ax = axes[row][j]
            g = grids[name]
            x = np.asarray(g[f"{name}_multipliers"])
            for k, (algo, entry) in enumerate(g["groups"].items()):
                n = len(entry["seeds"])
                colour = f"C{k}"
                label = f"{_label(algo, 'pi')} ({n} seed{'s' * (n != 1)})"
                ax.plot(x, entry["strict_measured"], "-o", color=colour, ms=3,
                        label=f"{label}, measured")  # fmt: skip
                ax.plot(x, entry["strict_estimated"], "--s", color=colour, ms=3,
                        label=f"{label}, estimated")  # fmt: skip
                error = np.maximum(np.asarray(entry["median_scale_error"]), 1e-4)
                errors.plot(x, error, styles[name], color=colour, ms=3,
                            label=f"{_label(algo, 'pi')}, {name} sweep")  # fmt: skip
            ax.set_xlabel(f"pole {name} multiplier")
            ax.set_ylabel("strict success")
            ax.set_ylim(-0.02, 1.02)
            ax.set_title(f"{name} sweep ({g['n_episodes']} episodes per context)", fontsize=9)
            ax.legend(fontsize=7)
        errors.axhline(0.05, color="grey", lw=0.8, ls="--")
        errors.set_yscale("log")
        errors.set_xlabel("swept multiplier")
        errors.set_ylabel("median relative error")
        errors.set_title(f"Φ_Π scale error after {data['error_step']} steps (--: 5 %)", fontsize=9)
        errors.legend(fontsize=7)
    fig.suptitle(
        f"{data['system']}: the context measured vs estimated online from the nominal prior"
        + (" (+ = training context)" if two_d else ""),
        fontsize=10,
    )
    return fig
