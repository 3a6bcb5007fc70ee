"""One cell's work: train it (if needed), load its policy, evaluate it on the study's grids."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from benchmarks._io import cpu_kind, encode_array, write_json_atomic
from benchmarks.cells import Cell, cell_config, cell_grids, estimated_grids
from benchmarks.locks import cell_lock
from benchmarks.registry import ConfigError
from benchmarks.study import refuse_other_config
from benchmarks.train_checkpoint import CHECKPOINT

__all__ = [
    "ESTIMATOR_RECORDED",
    "ESTIMATOR_SETTINGS",
    "cell_context_estimator",
    "cell_env",
    "check_estimator_settings",
    "estimator_settings",
    "evaluate_cell",
    "load_cell_policy",
    "run_cell",
]


def cell_context_estimator(
    cell: Cell, folder: Path, interval: int, settings: dict[str, Any] | None = None
) -> Any:
    """The online context estimator of a Π cell: on a Π-PILCO cell its own GP; on an SB3 Π
    cell a GP fitted on three random-action episodes at the nominal context. It estimates the
    pole's mass and length and holds the rest at the nominal context.

    :param cell: a Π cell.
    :param folder: its folder.
    :param interval: the policy's control interval (the estimator's transition length).
    :param settings: keyword arguments of :class:`pi_pilco.GPContextEstimator` (default
        :data:`ESTIMATOR_SETTINGS` of the cell's system).
    """
    import gymnasium as gym

    import pi_mdp
    from benchmarks.registry import POLE_KEYS
    from pi_pilco import GPContextEstimator, PiPILCO, collect_pi_transitions, fit_pi_dynamics

    settings = ESTIMATOR_SETTINGS[cell.system] if settings is None else settings
    env = pi_mdp.PiMDPWrapper(gym.make(cell.env_id))
    names = POLE_KEYS[cell.env_id]
    if cell.algo == "pilco":
        model = PiPILCO.load(folder / "model.zip", env=env)
        return GPContextEstimator(model, estimate=names, **settings)
    inputs, targets = collect_pi_transitions(env, n_episodes=3, steps=100, seed=0)
    return GPContextEstimator(
        fit_pi_dynamics(inputs, targets),
        estimate=names,
        transform=env.transform,
        training_context=env.unwrapped.get_context(),  # type: ignore[attr-defined]
        transition_steps=interval,
        **settings,
    )


def cell_env(cell: Cell) -> tuple[Any, Any]:
    """The env a cell trains on at its nominal context, and its Π transform (None for a
    natural or randomised cell): the cell's env wrapped in :class:`~pi_mdp.PiMDPWrapper` for
    a ``pi`` cell."""
    import gymnasium as gym

    import pi_mdp

    env = gym.make(cell.env_id)
    if cell.variant != "pi":
        return env, None
    wrapped = pi_mdp.PiMDPWrapper(env)
    return wrapped, wrapped.transform


def load_cell_policy(cell: Cell, folder: Path) -> tuple[Callable[..., Any], Any, int]:
    """Batched policy, its Π transform (or None) and control interval, from a trained cell.

    :param cell: the cell (its algorithm, env and variant).
    :param folder: the cell folder (PILCO: ``model.zip``; SB3: ``policy.safetensors`` and
        ``policy.json``).
    :raises ConfigError: if there is no model or it is not the cell's.
    """
    from benchmarks.evaluation import policy_fn_of

    env, transform = cell_env(cell)
    # the model must be the cell's: a natural model in a Π cell would be evaluated as a Π
    # policy without a word, so it is checked against the variant's env (units and spaces)
    if cell.algo == "pilco":
        path = folder / "model.zip"
        try:
            from pi_pilco import PiPILCO

            model = PiPILCO.load(path, env=env)
        except FileNotFoundError:
            raise ConfigError(f"{folder} holds no model.zip") from None
        except Exception as err:  # the loader fails in many ways on a foreign file
            raise ConfigError(
                f"{path} is not a pilco model for {cell.env_id} ({cell.variant} variant): "
                f"{type(err).__name__}: {err}"
            ) from err
        return policy_fn_of(model), transform, model.action_repeat
    return policy_fn_of(_load_sb3_cell(cell, folder, env)), transform, 1


def _load_sb3_cell(cell: Cell, folder: Path, env: Any) -> Any:
    """The SB3 policy of a cell from its safetensors + JSON files (never its pickles)."""
    from benchmarks.baselines import load_sb3
    from benchmarks.policies import POLICY_FILE, POLICY_META

    meta_path = folder / POLICY_META
    if not meta_path.exists() or not (folder / POLICY_FILE).exists():
        if (folder / "model.zip").exists():
            raise ConfigError(
                f"{folder} holds only SB3's model.zip, a pickle that runs code when loaded: "
                "if you trust it, convert it with `python -m benchmarks.policies "
                f"{folder}`"
            )
        raise ConfigError(f"{folder} holds no {POLICY_FILE} and {POLICY_META}")
    try:
        meta = json.loads(meta_path.read_text())
        mine = (cell.algo, cell.env_id, cell.variant)
        theirs = (meta.get("algo"), meta.get("env_id"), meta.get("variant"))
        if theirs != mine:
            raise ValueError(f"it is a policy of {theirs}, not {mine}")
        return load_sb3(cell.algo, folder, env)
    except Exception as err:  # a foreign or truncated file fails in many ways
        raise ConfigError(
            f"{folder / POLICY_FILE} is not a {cell.algo} policy for {cell.env_id} "
            f"({cell.variant} variant): {type(err).__name__}: {err}"
        ) from err


#: the online context estimator of ``pi-bench evaluate --context estimated`` (each file records
#: these)
#: keyword arguments of :class:`pi_pilco.GPContextEstimator` per system. The pendulum advances
#: by one semi-implicit Euler step per control step, whose velocity increment is linear in
#: the step (the angle's is not): the linear time scaling, which measured better there. The
#: cart-pole's MuJoCo physics takes ten substeps per transition, near a continuous flow: the
#: midpoint (default). Its sparse GP's noise is 40 to 3000 times larger relative to its signal
#: than the pendulum's (per output), so its model error starts (and its prior sits) at 10
#: times the noise instead of 100.
ESTIMATOR_SETTINGS: dict[str, dict[str, Any]] = {
    "pendulum": {"window": 20, "iterations": 1, "time_scaling": "linear"},
    "cartpole": {"window": 20, "iterations": 1, "model_error": 10.0},
}


#: the estimator settings an estimated evaluation records (and is checked against)
ESTIMATOR_RECORDED = (
    "window",
    "iterations",
    "keep",
    "frozen_variance",
    "skip_uninformative",
    "time_scaling",
    "dof",
    "model_error",
)


def estimator_settings(system: str) -> dict[str, Any]:
    """The settings :func:`cell_context_estimator` gives a cell of ``system``: the
    estimator's defaults updated with :data:`ESTIMATOR_SETTINGS`."""
    import inspect

    from pi_pilco import GPContextEstimator

    defaults = {
        name: p.default
        for name, p in inspect.signature(GPContextEstimator.__init__).parameters.items()
        if name in ESTIMATOR_RECORDED
    }
    return {**defaults, **ESTIMATOR_SETTINGS[system]}


def check_estimator_settings(cell: Cell, path: Path, record: dict[str, Any]) -> None:
    """Refuse an estimated evaluation made with other estimator settings than today's.

    :raises ConfigError: naming the settings that differ and how to redo the file.
    """
    now = estimator_settings(cell.system)
    held = record.get("estimator", {})
    differ = [k for k in ESTIMATOR_RECORDED if held.get(k, "(not recorded)") != now[k]]
    if differ:
        was = ", ".join(f"{k}={held.get(k, '(not recorded)')!r}" for k in differ)
        asked = ", ".join(f"{k}={now[k]!r}" for k in differ)
        raise ConfigError(
            f"{path} was estimated with {was}, not today's {asked}; delete it to evaluate again"
        )


def evaluate_cell(
    cell: Cell, folder: Path, study: dict[str, Any], context: str = "measured"
) -> dict[str, Any]:
    """Evaluate a trained cell on every grid of the study (skipping grids already done).

    :param context: ``"measured"`` (the policy sees each context; files ``eval_<grid>.json``)
        or ``"estimated"`` (a Π policy sees the online estimate of
        :class:`pi_pilco.GPContextEstimator` from the nominal prior; files
        ``estimated_<grid>.json``, which also hold the estimates after 10, 20 and 200 steps).
    """
    import numpy as np

    from benchmarks.evaluation import evaluate
    from benchmarks.grids import make_grid

    if context not in ("measured", "estimated"):
        raise ConfigError(f"context must be 'measured' or 'estimated', got {context!r}")
    if context == "estimated" and cell.variant != "pi":
        raise ConfigError(
            f"{cell.key}: an estimated context needs a Π policy; a {cell.variant} policy "
            "sees no context"
        )
    ev = study["eval"]
    done: dict[str, Any] = {}
    policy = None
    estimator = None
    prefix = "eval" if context == "measured" else "estimated"
    for grid_name in cell_grids(cell, study):
        path = folder / f"{prefix}_{grid_name}.json"
        if path.exists():
            record = json.loads(path.read_text())
            meta = record.get("meta", {})
            differ = [k for k in ("n_episodes", "seed", "steps") if meta.get(k) != ev[k]]
            if differ:
                asked = ", ".join(f"{k}={ev[k]!r}" for k in differ)
                held = ", ".join(f"{k}={meta.get(k)!r}" for k in differ)
                raise ConfigError(
                    f"{path} was evaluated with {held}, not the {asked} asked for; delete it "
                    "to evaluate again"
                )
            if context == "estimated":
                check_estimator_settings(cell, path, record)
            done[grid_name] = record
            continue
        if policy is None:
            policy, transform, interval = load_cell_policy(cell, folder)
            if context == "estimated":
                estimator = cell_context_estimator(cell, folder, interval)
        grid = make_grid(cell.env_id, grid_name)
        start = time.perf_counter()
        res = evaluate(
            policy,
            cell.env_id,
            grid.contexts,
            n_episodes=ev["n_episodes"],
            seed=ev["seed"],
            steps=ev["steps"],
            control_interval=interval,
            transform=transform,
            context_estimator=estimator,
            env_options=grid.env_options,
        )
        record = {
            "cell": asdict(cell),
            "grid": grid_name,
            "shape": list(grid.shape),
            "mass_multipliers": grid.mass_multipliers.tolist(),
            "length_multipliers": grid.length_multipliers.tolist(),
            "meta": res.meta,
            # where a cell's time goes: the evaluation beside train.json's training seconds
            "wall_seconds": time.perf_counter() - start,
            "cpu": cpu_kind(),
            "rows": res.summary(),
            "returns": np.round(res.returns, 6).tolist(),
            # last natural observation of every episode: any success criterion can be
            # recomputed from it without simulating again (benchmarks.report does)
            "final_observations": encode_array(res.final_obs),
        }
        if estimator is not None:
            record["estimator"] = {
                "estimate": list(estimator.estimate),
                "fixed_at_nominal": [n for n in res.context_names if n not in estimator.estimate],
                **{k: getattr(estimator, k) for k in ESTIMATOR_RECORDED},
            }
            record["context_names"] = res.context_names
            record["estimates"] = {str(k): encode_array(v) for k, v in res.estimates.items()}
        write_json_atomic(path, record)
        done[grid_name] = record
    return done


def run_cell(cell: Cell, study: dict[str, Any], root: str, parallel_restarts: bool = False) -> str:
    """Train (if needed) and evaluate one cell; returns its key. Safe to call again.

    :param parallel_restarts: PILCO cells: optimise the fresh policy starts in a second
        process (the same results, in less wall time on an otherwise idle machine).
    :raises CellBusyError: if another process is running the cell.
    """
    with cell_lock(Path(root), cell.key):
        return _run_cell(cell, study, root, parallel_restarts)


def _run_cell(cell: Cell, study: dict[str, Any], root: str, parallel_restarts: bool) -> str:
    folder = Path(root) / "cells" / cell.key
    cfg = cell_config(cell, study)
    record = folder / "train.json"
    if folder.exists() and not record.exists():
        # an interrupted training: any evaluation of an older model would mix with the new
        # run's, so the cell starts afresh, or, with a PILCO checkpoint, from its last episode
        # (the checkpoint and the TensorBoard logs of the episodes it holds stay)
        kept = {CHECKPOINT, "tb"} if (folder / CHECKPOINT / "state.json").exists() else set()
        for path in folder.iterdir():
            if path.name in kept:
                continue
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()
    folder.mkdir(parents=True, exist_ok=True)
    refuse_other_config(record, cfg, f"configs/{cell.algo}_{cell.system}.yaml now gives")
    prefix = f"[{cell.key}] "
    if cell.algo == "pilco":
        from benchmarks.train import train_pilco

        train_pilco(
            cell.env_id,
            cell.variant,
            cell.seed,
            cfg,
            folder,
            prefix,
            tensorboard=True,
            parallel_restarts=parallel_restarts,
        )
    elif not (folder / "train.json").exists():
        from benchmarks.baselines import train_sb3

        train_sb3(cell.algo, cell.env_id, cell.variant, cell.seed, cfg, folder)
    evaluate_cell(cell, folder, study)
    estimated = estimated_grids(cell, study)
    if estimated:
        only = {**study, "eval": {**study["eval"], "grids": estimated}}
        evaluate_cell(cell, folder, only, context="estimated")
    return cell.key
