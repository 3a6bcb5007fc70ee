"""The report's view of evaluations with an estimated context (``pi-bench evaluate --context
estimated``): strict success over the (mass, length) grid with the measured and with the
estimated context side by side, and the error of the scales Φ_Π uses after 20 steps."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import decode_array
from benchmarks.report import Group, success_rates

__all__ = ["estimation_data", "estimation_figure", "scale_errors"]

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
    """Per Π group of ``system`` with seeds evaluated both ways on the (mass, length) grid:
    mean strict success measured and estimated, and the median scale error after 20 steps
    (means over those seeds). None when there is none."""
    out: dict[str, Any] = {"system": system, "error_step": int(ERROR_STEP), "groups": {}}
    for (sys_name, algo, variant), seeds in sorted(groups.items()):
        if sys_name != system or variant != "pi":
            continue
        measured, estimated, errors, used = [], [], [], []
        for seed, entry in sorted(seeds.items()):
            path = Path(entry["folder"]) / "estimated_mass_length.json"
            if "mass_length" not in entry or not path.exists():
                continue
            record = json.loads(path.read_text())
            measured.append(success_rates(entry["mass_length"])[0])
            estimated.append(success_rates(record)[0])
            errors.append(np.median(scale_errors(record), axis=1))
            used.append(seed)
            out.setdefault("shape", record["shape"])
            out.setdefault("mass_multipliers", record["mass_multipliers"])
            out.setdefault("length_multipliers", record["length_multipliers"])
            out.setdefault("n_episodes", record["meta"]["n_episodes"])
        if used:
            out["groups"][algo] = {
                "seeds": used,
                "strict_measured": np.mean(measured, axis=0).tolist(),
                "strict_estimated": np.mean(estimated, axis=0).tolist(),
                "median_scale_error": np.mean(errors, axis=0).tolist(),
                "area_measured": float(np.mean([np.mean(m >= 0.9) for m in measured])),
                "area_estimated": float(np.mean([np.mean(e >= 0.9) for e in estimated])),
            }
    return out if out["groups"] else None


def estimation_figure(data: dict[str, Any]) -> Any:
    """One row per algorithm: strict success measured, estimated, and the scale error map."""
    import matplotlib.pyplot as plt

    from benchmarks.plots import _label

    algos = list(data["groups"])
    n_mass, n_length = data["shape"]
    mass = np.asarray(data["mass_multipliers"]).reshape(n_mass, n_length)[:, 0]
    length = np.asarray(data["length_multipliers"]).reshape(n_mass, n_length)[0]
    extent = (length[0] - 0.05, length[-1] + 0.05, mass[0] - 0.05, mass[-1] + 0.05)
    fig, axes = plt.subplots(
        len(algos), 3, figsize=(12.5, 3.4 * len(algos) + 0.5), squeeze=False,
        constrained_layout=True,
    )  # fmt: skip
    for i, algo in enumerate(algos):
        entry = data["groups"][algo]
        n = len(entry["seeds"])
        label = f"{_label(algo, 'pi')} ({n} seed{'s' * (n != 1)})"
        panels = (
            ("strict_measured", "measured context", "viridis", (0.0, 1.0), "strict success"),
            ("strict_estimated", "estimated online", "viridis", (0.0, 1.0), "strict success"),
            ("median_scale_error", f"Φ_Π scale error after {data['error_step']} steps", "magma_r",
             (0.0, 0.2), "median relative error"),
        )  # fmt: skip
        for j, (key, title, cmap, (low, high), bar) in enumerate(panels):
            ax = axes[i][j]
            grid = np.asarray(entry[key]).reshape(n_mass, n_length)
            image = ax.imshow(
                grid, origin="lower", vmin=low, vmax=high, cmap=cmap, extent=extent,
                aspect="auto",
            )  # fmt: skip
            ax.plot(1.0, 1.0, "r+", ms=10, mew=2)
            ax.set_title(f"{label}: {title}", fontsize=9)
            ax.set_xlabel("pole length multiplier")
            ax.set_ylabel("pole mass multiplier")
            fig.colorbar(image, ax=ax, shrink=0.8, label=bar)
    fig.suptitle(
        f"{data['system']}: the context measured vs estimated from the nominal prior "
        f"({data['n_episodes']} episodes per context; + = training context)",
        fontsize=10,
    )
    return fig
