"""The study's figures: success heatmaps, controllable-area curves, action equivariance,
learning curves and, where cells were evaluated with an estimated context, measured vs
estimated (PNG files, also written to TensorBoard as images)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from benchmarks._io import write_json_atomic
from benchmarks.report import TAUS, Group
from benchmarks.train import ENV_DT

__all__ = ["all_figures", "equivariance_data"]

VARIANT_LABEL = {"natural": "natural", "pi": "Π", "dr": "context-randomised"}
LENGTHS = (0.5, 0.75, 1.25, 1.5)


def _label(algo: str, variant: str) -> str:
    name = {"pilco": "PILCO", "sac": "SAC", "td3": "TD3", "ppo": "PPO"}[algo]
    return f"Π-{name}" if variant == "pi" else f"{name} ({VARIANT_LABEL[variant]})"


def heatmaps(agg: dict[Group, dict[str, Any]], system: str) -> Any:
    """Strict success over the (mass, length) grid, one row per algorithm, natural vs Π;
    None when no cell of ``system`` was evaluated on that grid."""
    groups = [g for g in agg if g[0] == system and "mass_length" in agg[g]]
    if not groups:
        return None
    algos = sorted({g[1] for g in groups}, key=["pilco", "sac", "td3", "ppo"].index)
    variants = [v for v in ("natural", "pi", "dr") if any(g[2] == v for g in groups)]
    fig, axes = plt.subplots(
        len(algos),
        len(variants),
        figsize=(3.8 * len(variants) + 1.0, 3.3 * len(algos) + 0.5),
        squeeze=False,
        constrained_layout=True,
    )
    image = None
    for i, algo in enumerate(algos):
        for j, variant in enumerate(variants):
            ax = axes[i][j]
            entry = agg.get((system, algo, variant), {}).get("mass_length")
            if entry is None:
                ax.axis("off")
                continue
            n_mass, n_length = entry["shape"]
            grid = np.asarray(entry["strict_mean"]).reshape(n_mass, n_length)
            mass = np.asarray(entry["mass_multipliers"]).reshape(n_mass, n_length)[:, 0]
            length = np.asarray(entry["length_multipliers"]).reshape(n_mass, n_length)[0]
            image = ax.imshow(
                grid,
                origin="lower",
                vmin=0,
                vmax=1,
                cmap="viridis",
                extent=(length[0] - 0.05, length[-1] + 0.05, mass[0] - 0.05, mass[-1] + 0.05),
                aspect="auto",
            )
            ax.plot(1.0, 1.0, "r+", ms=10, mew=2)
            n = entry["n_seeds"]
            ax.set_title(f"{_label(algo, variant)} ({n} seed{'s' * (n != 1)})", fontsize=9)
            ax.set_xlabel("pole length multiplier")
            ax.set_ylabel("pole mass multiplier")
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.8, label="strict success rate")
    fig.suptitle(f"{system}: strict success (+ = training context)", fontsize=10)
    return fig


def control_area(agg: dict[Group, dict[str, Any]], system: str) -> Any:
    """S(τ) for the pole-length and pole-mass sweeps, mean and range over seeds."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), squeeze=False)
    for ax, grid, title in (
        (axes[0][0], "length", "pole length"),
        (axes[0][1], "mass", "pole mass"),
    ):
        for (sys, algo, variant), entry in sorted(agg.items()):
            if sys != system or grid not in entry:
                continue
            curves = np.asarray(entry[grid]["curves"])
            line = ax.plot(TAUS, curves.mean(0), label=_label(algo, variant), lw=1.6)[0]
            if len(curves) > 1:
                ax.fill_between(
                    TAUS, curves.min(0), curves.max(0), color=line.get_color(), alpha=0.15
                )
        ax.set_xlabel("τ (fraction of the training return)")
        ax.set_ylabel("controllable area S(τ)")
        ax.set_title(f"{system}: {title} in [0.5, 1.5] × nominal", fontsize=9)
        ax.set_ylim(-0.02, 1.02)
    for ax in axes[0]:  # on the first panel with curves (a study may lack a sweep)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
            break
    fig.tight_layout()
    return fig


def radius_sweep(agg: dict[Group, dict[str, Any]], system: str) -> Any:
    """Strict success along the pole-length sweep with the pole's radius scaled with its
    length (solid) and held at 0.045 m (dashed), mean over seeds; None without such data."""
    pairs = [
        (group, entry)
        for group, entry in sorted(agg.items())
        if group[0] == system and "length" in entry and "length_fixed_radius" in entry
    ]
    if not pairs:
        return None
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for (_, algo, variant), entry in pairs:
        scaled, fixed = entry["length"], entry["length_fixed_radius"]
        line = ax.plot(
            scaled["length_multipliers"],
            scaled["strict_mean"],
            lw=1.6,
            label=f"{_label(algo, variant)} ({scaled['n_seeds']} seeds)",
        )[0]
        ax.plot(
            fixed["length_multipliers"],
            fixed["strict_mean"],
            ls="--",
            lw=1.4,
            color=line.get_color(),
        )
    ax.plot([], [], "k-", label="radius ∝ length")
    ax.plot([], [], "k--", label="radius 0.045 m")
    ax.set_xlabel("pole length multiplier")
    ax.set_ylabel("strict success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{system}: the pole's radius scaled or fixed", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def equivariance_data(
    groups: dict[Group, dict[int, dict[str, Any]]], system: str
) -> dict[str, Any] | None:
    """Actions of the natural and Π PILCO policies (seed 0 of each) on 100 training states,
    at the nominal pole length and at several others (natural units)."""
    import gymnasium as gym
    import torch

    from benchmarks.grids import POLE_KEYS
    from benchmarks.registry import SYSTEMS
    from pi_mdp import PiPolicyStep, PiTransform
    from pi_pilco import PiPILCO

    pi_cells = groups.get((system, "pilco", "pi"))
    nat_cells = groups.get((system, "pilco", "natural"))
    if not pi_cells or not nat_cells:
        return None
    env_id = SYSTEMS[system]
    pi_model = PiPILCO.load(Path(pi_cells[min(pi_cells)]["folder"]) / "model.zip")
    nat_model = PiPILCO.load(Path(nat_cells[min(nat_cells)]["folder"]) / "model.zip")
    env: Any = gym.make(env_id).unwrapped
    transform = PiTransform(env.metadata["units"])
    nominal = env.get_context()
    d = pi_model.policy.obs_dim
    rng = np.random.default_rng(0)
    rows = rng.choice(len(pi_model.inputs), size=min(100, len(pi_model.inputs)), replace=False)
    states = np.asarray(transform.observation_from_pi(pi_model.inputs[rows, :d], nominal))

    def pi_policy(obs_pi: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return pi_model.policy(torch.as_tensor(obs_pi)).numpy()

    def pi_action(context: dict[str, float]) -> np.ndarray:
        # the Π policy's request in newtons, before the actuator's clip (no action box)
        _, action = PiPolicyStep(transform, context)(pi_policy, states)
        return action[:, 0]

    with torch.no_grad():
        natural = nat_model.policy(torch.as_tensor(states)).numpy()[:, 0]
    length_key = POLE_KEYS[env_id][1]
    perturbed = {
        str(a): pi_action({**nominal, length_key: nominal[length_key] * a}).tolist()
        for a in LENGTHS
    }
    return {
        "states": states.tolist(),
        "pi_nominal": pi_action(nominal).tolist(),
        "pi_perturbed": perturbed,
        "natural": natural.tolist(),
        "length_key": length_key,
        "action_limit": float(np.asarray(env.action_space.high).ravel()[0]),
    }


def equivariance(data: dict[str, Any], system: str) -> Any:
    """The paper's action-equivariance scatter: Π-policy actions at other pole lengths against
    the nominal ones, beside the natural policy (whose actions do not change)."""
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.6), squeeze=False)
    x = np.asarray(data["pi_nominal"])
    for a, y in data["pi_perturbed"].items():
        axes[0][0].scatter(x, y, s=8, label=f"l × {a}")
    axes[0][0].set_title("Π-PILCO: actions rescale with the pole length", fontsize=9)
    if "action_limit" in data:  # the Π policy's request, before the natural actuator's clip
        for sign in (1, -1):
            axes[0][0].axhline(
                sign * data["action_limit"],
                color="grey",
                lw=0.8,
                ls=":",
                label="actuator limit" if sign > 0 else None,
            )
    xn = np.asarray(data["natural"])
    for a in data["pi_perturbed"]:
        axes[0][1].scatter(xn, xn, s=8, label=f"l × {a}")
    axes[0][1].set_title("PILCO: the same actions at every length", fontsize=9)
    for ax in axes[0]:
        lim = max(1e-9, np.abs(ax.get_xlim()).max())
        ax.plot([-lim, lim], [-lim, lim], "k--", lw=0.8)
        ax.set_xlabel("action at the nominal length (natural units)")
        ax.set_ylabel("action at the perturbed length")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("requested action at the perturbed length")
    fig.suptitle(f"{system}: action equivariance on 100 training states", fontsize=10)
    fig.tight_layout()
    return fig


def _monitor_curve(folder: Path, dt: float) -> tuple[list[float], list[float]]:
    """Episode returns of SB3's Monitor files against cumulative interaction seconds (all
    parallel envs together, in the order the episodes ended: SB3's ``load_results`` puts
    every file on one wall clock)."""
    from stable_baselines3.common.monitor import load_results

    if not any(folder.glob("*monitor.csv")):
        return [], []
    episodes = load_results(str(folder))
    steps = np.cumsum(episodes["l"].to_numpy())
    returns = episodes["r"].to_numpy(dtype=float)
    if len(returns) >= 10:  # trailing mean of 10 episodes, plotted where its window ends
        returns = np.convolve(returns, np.ones(10) / 10, mode="valid")
        steps = steps[9:]
    return (steps * dt).tolist(), returns.tolist()


def learning_curves(groups: dict[Group, dict[int, dict[str, Any]]], system: str) -> Any:
    """Return per training episode against seconds of interaction (PILCO: the strict-success
    evaluation return at the nominal context; SB3: Monitor episode returns)."""
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for (sys, algo, variant), seeds in sorted(groups.items()):
        if sys != system:
            continue
        for k, (_seed, data) in enumerate(sorted(seeds.items())):
            train = data["train"]
            dt = ENV_DT[train["env_id"]]
            if algo == "pilco":
                hist = [h for h in train.get("history", []) if "mean_return" in h]
                t = [h["timesteps"] * dt for h in hist]
                r = [h["mean_return"] for h in hist]
            else:
                t, r = _monitor_curve(Path(data["folder"]), dt)
            if not t:
                continue
            ax.plot(
                t,
                r,
                marker="o" if algo == "pilco" else None,
                ms=3,
                lw=1,
                alpha=0.8,
                color=f"C{list(VARIANT_LABEL).index(variant) + 3 * (algo != 'pilco')}",
                label=_label(algo, variant) if k == 0 else None,
            )
    ax.set_xlabel("interaction (s)")
    ax.set_ylabel("episode return (200 steps)")
    ax.set_xscale("log")
    ax.legend(fontsize=7)
    ax.set_title(f"{system}: learning curves", fontsize=9)
    fig.tight_layout()
    return fig


def oracle_heatmap(oracle: dict[str, Any], system: str, kind: str = "oracle") -> Any:
    """Strict success of PILCO trained at each context of the oracle grid, at that context."""
    from benchmarks.oracle import KINDS

    strict = np.asarray(oracle["strict"], dtype=float)
    masses, lengths = oracle["mass_multipliers"], oracle["length_multipliers"]
    fig, ax = plt.subplots(figsize=(4.6, 3.8), constrained_layout=True)
    image = ax.imshow(strict, origin="lower", vmin=0, vmax=1, cmap="viridis", aspect="auto")
    for i in range(len(masses)):
        for j in range(len(lengths)):
            if np.isfinite(strict[i, j]):
                mark = f"{strict[i, j]:.2f}" + ("" if oracle["solved"][i, j] else "\n✗")
                shade = "k" if strict[i, j] > 0.5 else "w"  # readable on viridis' yellow
                ax.text(j, i, mark, ha="center", va="center", fontsize=7, color=shade)
    ax.set_xticks(range(len(lengths)), [f"{b:.2f}" for b in lengths])
    ax.set_yticks(range(len(masses)), [f"{a:.2f}" for a in masses])
    ax.set_xlabel("pole length multiplier")
    ax.set_ylabel("pole mass multiplier")
    ax.set_title(
        f"{system}: PILCO trained at each context,\n{KINDS[kind]} (✗ = not solved)", fontsize=9
    )
    fig.colorbar(image, ax=ax, shrink=0.8, label="strict success at its own context")
    return fig


def all_figures(
    agg: dict[Group, dict[str, Any]],
    groups: dict[Group, dict[int, dict[str, Any]]],
    folder: Path,
    oracles: dict[tuple[str, str], dict[str, Any]] | None = None,
) -> list[Path]:
    """Write every figure of every system as PNG and to TensorBoard; returns the PNG paths.

    :param oracles: the oracle grids by (kind, system) (:func:`~benchmarks.oracle.load_oracle`).
    """
    from torch.utils.tensorboard import SummaryWriter

    from benchmarks.estimation_report import estimation_data, estimation_figure

    paths = []
    # the images replace the last report's: event files would pile up, one per report run
    for old in (folder / "tb").glob("events.out.tfevents.*"):
        old.unlink()
    writer = SummaryWriter(str(folder / "tb"))
    oracles = oracles or {}
    studied = {g[0] for g in agg}
    for system in sorted(studied | {s for _, s in oracles}):
        figs: dict[str, Any] = {}
        if system in studied:
            figs[f"heatmaps_{system}"] = heatmaps(agg, system)
            figs[f"control_area_{system}"] = control_area(agg, system)
            figs[f"learning_curves_{system}"] = learning_curves(groups, system)
            figs[f"radius_{system}"] = radius_sweep(agg, system)  # None: no fixed-radius sweep
        for (kind, name), oracle in oracles.items():
            if name == system:
                figs[f"{kind}_{system}"] = oracle_heatmap(oracle, system, kind)
        data = equivariance_data(groups, system)
        if data is not None:
            write_json_atomic(folder / f"equivariance_{system}.json", data)
            figs[f"equivariance_{system}"] = equivariance(data, system)
        estimated = estimation_data(groups, system)
        if estimated is not None:
            write_json_atomic(folder / f"estimation_{system}.json", estimated)
            figs[f"estimation_{system}"] = estimation_figure(estimated)  # None: nothing to draw
        for name, fig in figs.items():
            if fig is None:  # nothing to draw (e.g. a study without the 2-D grid)
                continue
            path = folder / f"{name}.png"
            tmp = folder / f".{name}.tmp.png"
            fig.savefig(tmp, dpi=110)
            os.replace(tmp, path)  # a killed report leaves the last figure, not half a PNG
            writer.add_figure(f"report/{name}", fig, close=True)
            paths.append(path)
    writer.close()
    return paths
