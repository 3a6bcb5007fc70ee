"""The oracle: PILCO trained at each context of a coarse (mass, length) grid.

Where the generalisation study trains once at the nominal context and evaluates everywhere,
the oracle trains anew at every context and evaluates there: its success map is what PILCO,
with the study's settings and budget, can reach under each system's fixed actuator limit,
an upper bound for what any controller transferred from the nominal context can show on
that cell. Each run is a folder under ``<root>/oracle/`` with ``train.json`` and
``model.zip``; a finished run is never redone, so the oracle resumes like a sweep.

The study's PILCO settings are in seconds (episode length, prediction horizon). The
*time-scaled* oracle (``<root>/oracle_time_scaled/``) stretches both with the pole's natural
time scale √(l/g), i.e. by √(length multiplier): the settings a dimensional analysis would
give each context, as Π-PILCO's policy gets them implicitly.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.registry import SYSTEMS, ConfigError, algo_config, check_choice

__all__ = [
    "DEFAULT_POINTS",
    "KINDS",
    "load_oracle",
    "oracle_kind",
    "oracle_markdown",
    "oracle_runs",
    "run_oracle",
    "time_scaled_config",
]

#: oracle variants: folder name -> title in the report
KINDS = {"oracle": "settings in seconds", "oracle_time_scaled": "settings scaled with √(l/g)"}


def oracle_kind(time_scaled: bool) -> str:
    """The oracle's folder under the study root (a key of :data:`KINDS`)."""
    return "oracle_time_scaled" if time_scaled else "oracle"


#: points per axis of the oracle's grid (5 x 5 multipliers in [0.5, 1.5])
DEFAULT_POINTS = 5


def _key(system: str, mass: float, length: float, seed: int) -> str:
    return f"{system}-m{mass:.2f}-l{length:.2f}-seed{seed}"


def oracle_runs(
    system: str, points: int = DEFAULT_POINTS, seed: int = 0
) -> list[tuple[str, float, float, dict[str, float]]]:
    """The oracle's runs: ``(folder name, mass multiplier, length multiplier, context)``.

    :param system: ``pendulum`` or ``cartpole``.
    :param points: grid points per axis.
    :param seed: training seed of every run.
    """
    from benchmarks.grids import make_grid

    check_choice("system", system, SYSTEMS)
    if not isinstance(points, int) or points < 2:
        raise ConfigError(f"the oracle grid needs at least 2 points per axis, got {points!r}")
    grid = make_grid(SYSTEMS[system], "mass_length", points=points)
    return [
        (_key(system, float(a), float(b), seed), float(a), float(b), ctx)
        for a, b, ctx in zip(
            grid.mass_multipliers, grid.length_multipliers, grid.contexts, strict=True
        )
    ]


def time_scaled_config(cfg: dict[str, Any], factor: float) -> dict[str, Any]:
    """``cfg`` with its prediction horizon and episode length stretched by ``factor`` (whole
    control steps; the control interval itself stays).

    :param cfg: a PILCO config (``model`` section with ``horizon`` and maybe ``episode_steps``).
    :param factor: the ratio of time scales, √(l / l₀).
    """
    model = dict(cfg["model"])
    repeat = int(model.get("action_repeat", 1))
    model["horizon"] = max(1, round(model["horizon"] * factor))
    if model.get("episode_steps") is not None:
        model["episode_steps"] = repeat * max(1, round(model["episode_steps"] * factor / repeat))
    return {**cfg, "model": model}


def run_oracle(
    system: str,
    root: Path,
    points: int = DEFAULT_POINTS,
    seed: int = 0,
    override: dict[str, Any] | None = None,
    on_done: Callable[[str], None] | None = None,
    time_scaled: bool = False,
    parallel_restarts: bool = False,
) -> list[dict[str, Any]]:
    """Train (natural) PILCO at every context of the oracle grid; finished runs are kept.

    :param system: ``pendulum`` or ``cartpole``.
    :param root: the study folder; runs go to ``root/oracle/<run>/`` (or
        ``root/oracle_time_scaled/<run>/``).
    :param points: grid points per axis.
    :param seed: training seed.
    :param override: changes to ``configs/pilco_<system>.yaml`` (as ``--set`` gives them).
    :param on_done: called with the name of each run trained by this call, not of those
        finished before it (progress bars start at the finished count).
    :param time_scaled: stretch horizon and episodes by √(length multiplier).
    :param parallel_restarts: optimise the fresh policy starts in a second process.
    :return: the ``train.json`` records, in grid order.
    """
    from benchmarks.locks import cell_lock
    from benchmarks.study import refuse_other_config
    from benchmarks.train import train_pilco

    base = algo_config("pilco", system, override)
    kind = oracle_kind(time_scaled)
    runs = oracle_runs(system, points, seed)
    records = []
    for name, _, length, context in runs:
        cfg = time_scaled_config(base, length**0.5) if time_scaled else base
        folder = root / kind / name
        record = folder / "train.json"
        finished_before = record.exists()
        with cell_lock(root / kind, name):
            source = f"configs/pilco_{system}.yaml (and the overrides) now give"
            refuse_other_config(record, cfg, source)
            prefix = f"[{name}] "
            records.append(
                train_pilco(
                    SYSTEMS[system],
                    "natural",
                    seed,
                    cfg,
                    folder,
                    prefix,
                    context=context,
                    parallel_restarts=parallel_restarts,
                )
            )
        if on_done and not finished_before:
            on_done(name)
    return records


def load_oracle(root: Path, system: str, kind: str = "oracle") -> dict[str, Any] | None:
    """The oracle's finished runs of ``system`` as a grid, or None when there are none.

    :param kind: ``"oracle"`` or ``"oracle_time_scaled"`` (see :data:`KINDS`).

    :return: ``mass_multipliers`` and ``length_multipliers`` (sorted axes), ``strict``
        (final strict success at each run's own context, NaN where no run finished),
        ``solved`` (bool grid), ``episodes`` and ``n_runs``.
    """
    rows = []
    for record in sorted((root / kind).glob(f"{system}-m*-l*-seed*/train.json")):
        name = record.parent.name
        mass, length = (float(p[1:]) for p in name.removeprefix(f"{system}-").split("-")[:2])
        rows.append((mass, length, json.loads(record.read_text())))
    if not rows:
        return None
    masses = sorted({r[0] for r in rows})
    lengths = sorted({r[1] for r in rows})
    strict = np.full((len(masses), len(lengths)), np.nan)
    solved = np.zeros_like(strict, dtype=bool)
    episodes = np.zeros_like(strict)
    for mass, length, rec in rows:
        i, j = masses.index(mass), lengths.index(length)
        strict[i, j] = rec["final_success_strict"]
        solved[i, j] = rec["solved"]
        episodes[i, j] = rec["episodes"]
    return {
        "mass_multipliers": masses,
        "length_multipliers": lengths,
        "strict": strict,
        "solved": solved,
        "episodes": episodes,
        "n_runs": len(rows),
    }


def oracle_markdown(oracle: dict[str, Any], system: str, kind: str = "oracle") -> list[str]:
    """Summary lines and a table (strict success at each run's own context) for the report."""
    strict, solved = oracle["strict"], oracle["solved"]
    n_solved, n = int(solved.sum()), oracle["n_runs"]
    head = "| mass \\ length | " + " | ".join(f"{b:.2f}" for b in oracle["length_multipliers"])
    lines = [
        f"**{system}, {KINDS[kind]}**: PILCO trained at each of {n} contexts solves {n_solved} "
        f"at its own context (strict success >= 0.9 within the study's episode budget).",
        "",
        head + " |",
        "|" + "---|" * (len(oracle["length_multipliers"]) + 1),
    ]
    for i, a in enumerate(oracle["mass_multipliers"]):
        cells = [
            "–" if np.isnan(v) else f"{v:.2f}{'' if ok else ' ✗'}"
            for v, ok in zip(strict[i], solved[i], strict=True)
        ]
        lines.append(f"| {a:.2f} | " + " | ".join(cells) + " |")
    return lines
