"""The study as a sweep of cells (algorithm × system × variant × seed), resumable.

Every cell trains at the nominal context, then evaluates each grid; each result is written
atomically, and a cell whose files exist is not redone, so a sweep killed at any point and
started again only does the missing work. Cells run in local worker processes by default or as
Ray tasks (``executor="ray"``).
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from benchmarks._io import exclusive_lock, write_json_atomic
from benchmarks.registry import SYSTEMS, ConfigError, algo_config

__all__ = [
    "Cell",
    "CellBusyError",
    "cells_of",
    "check_finished_cells",
    "evaluate_cell",
    "load_cell_policy",
    "merge_studies",
    "prepare_root",
    "run_cell",
    "run_sweep",
]


@dataclass(frozen=True, order=True)
class Cell:
    """One training run of the study and its evaluations."""

    system: str
    algo: str
    variant: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.system}-{self.algo}-{self.variant}-seed{self.seed}"

    @property
    def env_id(self) -> str:
        return SYSTEMS[self.system]


def cells_of(study: dict[str, Any], only: dict[str, str] | None = None) -> list[Cell]:
    """All cells of a study config, in a deterministic order (seed-major, so that an
    interrupted study has whole seeds of every algorithm).

    :param study: the study config.
    :param only: keep the cells whose fields equal these (``{"algo": "pilco"}``).
    """
    cells = []
    for system in study["systems"]:
        for algo, spec in study["algos"].items():
            for seed in spec["seeds"]:
                for variant in spec["variants"]:
                    cells.append(Cell(system, algo, variant, int(seed)))
    for key, value in (only or {}).items():
        if key not in ("system", "algo", "variant", "seed"):
            raise ConfigError(f"--only takes system, algo, variant or seed; got {key!r}")
        cells = [c for c in cells if str(getattr(c, key)) == value]
    return sorted(cells, key=lambda c: (c.seed, c.system, c.algo, c.variant))


class CellBusyError(ConfigError):
    """Another process is running this cell (in the same study folder)."""


@contextmanager
def cell_lock(root: Path, key: str) -> Iterator[None]:
    """Hold the cell's lock, or raise :class:`CellBusyError` at once if another process
    holds it: two sweeps in one folder must not train (or delete) each other's cells."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no locking
        yield
        return
    path = root / ".locks" / f"{key}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CellBusyError(f"{key} is being run by another process in {root}") from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def check_finished_cells(cells: Iterable[Cell], study: dict[str, Any], root: Path) -> None:
    """Refuse, before any work, a study whose trained cells were trained with another config
    than the one each cell would get now (a changed YAML would mix two configs in one row).

    :raises ConfigError: naming the cells and the first differing setting of each.
    """
    stale = []
    for cell in cells:
        record = root / "cells" / cell.key / "train.json"
        if not record.exists():
            continue
        saved = json.loads(record.read_text()).get("config")
        now = cell_config(cell, study)
        if saved != now:
            stale.append(f"{cell.key} ({_first_difference(saved, now)})")
    if stale:
        raise ConfigError(
            f"{root}: {len(stale)} trained cell(s) were trained with another config than "
            f"configs/ now gives: {'; '.join(stale[:5])}{' ...' if len(stale) > 5 else ''}; "
            "restore the config (for pi-bench train: pass the same --set overrides as "
            "before), or move those cells away to retrain them"
        )


def _first_difference(saved: Any, now: Any, path: str = "") -> str:
    if isinstance(saved, dict) and isinstance(now, dict):
        for key in sorted(set(saved) | set(now), key=str):
            if saved.get(key) != now.get(key):
                return _first_difference(saved.get(key), now.get(key), f"{path}.{key}".strip("."))
    return f"{path or 'config'} was {saved!r}, is now {now!r}"


def refuse_other_config(record: Path, cfg: dict[str, Any], source: str) -> None:
    """Refuse to go on with a run whose ``train.json`` holds another config than ``cfg``.

    :param record: the run's ``train.json`` (nothing to check when it does not exist).
    :param cfg: the config the run would get now.
    :param source: where ``cfg`` comes from, for the message ("configs/... now gives").
    :raises ConfigError: naming the run's folder.
    """
    if record.exists() and json.loads(record.read_text()).get("config") != cfg:
        raise ConfigError(
            f"{record.parent} was trained with another config than {source}; move it away to "
            "retrain"
        )


def cell_config(cell: Cell, study: dict[str, Any]) -> dict[str, Any]:
    """The algorithm config of a cell with the study's overrides."""
    override = (study.get("overrides") or {}).get(cell.algo, {}).get(cell.system, {})
    cfg = algo_config(cell.algo, cell.system, override)
    if cell.algo == "pilco":
        # the nominal success check during PILCO training uses the study's evaluation seed
        cfg["eval"] = {**cfg["eval"], "seed": study["eval"]["seed"]}
    return cfg


def prepare_root(root: Path, study: dict[str, Any]) -> None:
    """Create the study folder, or check that it holds a study of this same configuration.

    The configuration is what a cell's results depend on: the evaluation protocol and the
    overrides of each (algorithm, system) pair. Which cells the study holds is its extent,
    and may grow: another seed, variant, algorithm, system or grid in the same folder
    (e.g. ``pi-bench train`` once per seed) is added to ``study.json``.

    :raises ConfigError: if ``root`` holds a study of another configuration.
    """
    root.mkdir(parents=True, exist_ok=True)
    marker = root / "study.json"
    # two `pi-bench train` into one folder must not lose one of their merges
    with exclusive_lock(root / ".locks" / "study.lock", str(marker)):
        if not marker.exists():
            write_json_atomic(marker, study)
            return
        saved = json.loads(marker.read_text())
        merged = merge_studies(saved, study, where=str(marker))
        if merged != saved:
            write_json_atomic(marker, merged)


def merge_studies(saved: dict[str, Any], new: dict[str, Any], where: str) -> dict[str, Any]:
    """The union of two studies' extents, if their configurations agree.

    :param saved: the study already in the folder.
    :param new: the study to add.
    :param where: the folder's marker file, named in the error.
    :raises ConfigError: naming the first setting on which the two differ.
    """

    def refuse(what: str, old: Any, other: Any) -> ConfigError:
        return ConfigError(
            f"{where} holds a study of another configuration: {what} is {old!r} there, "
            f"{other!r} here; use another --out or delete the folder"
        )

    old_eval = {k: v for k, v in saved["eval"].items() if k != "grids"}
    new_eval = {k: v for k, v in new["eval"].items() if k != "grids"}
    for key in sorted(set(old_eval) | set(new_eval)):
        if old_eval.get(key) != new_eval.get(key):
            raise refuse(f"eval.{key}", old_eval.get(key), new_eval.get(key))
    old_over, new_over = saved.get("overrides") or {}, new.get("overrides") or {}
    old_pairs, new_pairs = _pairs(saved), _pairs(new)
    for algo, system in sorted(old_pairs & new_pairs):
        a = old_over.get(algo, {}).get(system, {})
        b = new_over.get(algo, {}).get(system, {})
        if a != b:
            raise refuse(f"overrides.{algo}.{system}", a, b)

    def union(a: list[Any], b: list[Any]) -> list[Any]:
        return a + [x for x in b if x not in a]

    algos = {name: dict(spec) for name, spec in saved["algos"].items()}
    for name, spec in new["algos"].items():
        if name in algos:
            algos[name]["variants"] = union(algos[name]["variants"], spec["variants"])
            algos[name]["seeds"] = union(algos[name]["seeds"], spec["seeds"])
        else:
            algos[name] = dict(spec)
    overrides = {a: dict(per) for a, per in old_over.items()}
    for algo, per_system in new_over.items():
        overrides.setdefault(algo, {}).update(per_system)
    merged = {
        **saved,
        "systems": union(saved["systems"], new["systems"]),
        "algos": algos,
        "eval": {**saved["eval"], "grids": union(saved["eval"]["grids"], new["eval"]["grids"])},
        "overrides": overrides,
    }
    if new_pairs <= old_pairs and merged == saved:
        return saved  # nothing new: leave the marker as it is
    # the (algorithm, system) pairs really run here, not the product of the two lists
    merged["pairs"] = [list(p) for p in sorted(old_pairs | new_pairs)]
    return merged


def _pairs(study: dict[str, Any]) -> set[tuple[str, str]]:
    if "pairs" in study:  # a merged marker
        return {(a, s) for a, s in study["pairs"]}
    return {(a, s) for a in study["algos"] for s in study["systems"]}


def load_cell_policy(cell: Cell, folder: Path) -> tuple[Callable[..., Any], Any, int]:
    """Batched policy, its Π transform (or None) and control interval, from a trained cell.

    :param cell: the cell (its algorithm, env and variant).
    :param folder: the cell folder holding ``model.zip``.
    :raises ConfigError: if there is no model or it is not the cell's.
    """
    import gymnasium as gym

    import pi_mdp
    from benchmarks.evaluation import policy_fn_of
    from pi_mdp import PiTransform

    transform = None
    env = gym.make(cell.env_id)
    if cell.variant == "pi":
        transform = PiTransform(env.unwrapped.metadata["units"])
        env = pi_mdp.PiMDPWrapper(env)
    path = folder / "model.zip"
    # the model must be the cell's: a natural model in a Π cell would be evaluated as a Π
    # policy without a word, so it is checked against the variant's env (units and spaces)
    try:
        if cell.algo == "pilco":
            from pi_pilco import PiPILCO

            model = PiPILCO.load(path, env=env)
            return policy_fn_of(model), transform, model.action_repeat
        from benchmarks.baselines import load_sb3

        sb3 = load_sb3(cell.algo, folder)
        for kind in ("observation_space", "action_space"):
            if getattr(sb3, kind) != getattr(env, kind):
                raise ValueError(
                    f"its {kind} {getattr(sb3, kind)} is not the env's {getattr(env, kind)}"
                )
    except FileNotFoundError:
        raise ConfigError(f"{folder} holds no model.zip") from None
    except Exception as err:  # SB3 and PiPILCO loaders fail in many ways on a foreign file
        raise ConfigError(
            f"{path} is not a {cell.algo} model for {cell.env_id} ({cell.variant} variant): "
            f"{type(err).__name__}: {err}"
        ) from err
    return policy_fn_of(sb3), transform, 1


def evaluate_cell(cell: Cell, folder: Path, study: dict[str, Any]) -> dict[str, Any]:
    """Evaluate a trained cell on every grid of the study (skipping grids already done)."""
    import numpy as np

    from benchmarks.evaluation import evaluate
    from benchmarks.grids import make_grid

    ev = study["eval"]
    done: dict[str, Any] = {}
    policy = None
    for grid_name in ev["grids"]:
        path = folder / f"eval_{grid_name}.json"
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
            done[grid_name] = record
            continue
        if policy is None:
            policy, transform, interval = load_cell_policy(cell, folder)
        grid = make_grid(cell.env_id, grid_name)
        res = evaluate(
            policy,
            cell.env_id,
            grid.contexts,
            n_episodes=ev["n_episodes"],
            seed=ev["seed"],
            steps=ev["steps"],
            control_interval=interval,
            transform=transform,
        )
        record = {
            "cell": asdict(cell),
            "grid": grid_name,
            "shape": list(grid.shape),
            "mass_multipliers": grid.mass_multipliers.tolist(),
            "length_multipliers": grid.length_multipliers.tolist(),
            "meta": res.meta,
            "rows": res.summary(),
            "returns": np.round(res.returns, 6).tolist(),
        }
        write_json_atomic(path, record)
        done[grid_name] = record
    return done


def run_cell(cell: Cell, study: dict[str, Any], root: str) -> str:
    """Train (if needed) and evaluate one cell; returns its key. Safe to call again.

    :raises CellBusyError: if another process is running the cell.
    """
    with cell_lock(Path(root), cell.key):
        return _run_cell(cell, study, root)


def _run_cell(cell: Cell, study: dict[str, Any], root: str) -> str:
    folder = Path(root) / "cells" / cell.key
    cfg = cell_config(cell, study)
    record = folder / "train.json"
    if folder.exists() and not record.exists():
        # an interrupted training: its logs and any evaluation of an older model would mix
        # with the new run's, so the cell starts afresh
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    refuse_other_config(record, cfg, f"configs/{cell.algo}_{cell.system}.yaml now gives")
    prefix = f"[{cell.key}] "
    if cell.algo == "pilco":
        from benchmarks.train import train_pilco

        train_pilco(cell.env_id, cell.variant, cell.seed, cfg, folder, prefix, tensorboard=True)
    elif not (folder / "train.json").exists():
        from benchmarks.baselines import train_sb3

        train_sb3(cell.algo, cell.env_id, cell.variant, cell.seed, cfg, folder)
    evaluate_cell(cell, folder, study)
    return cell.key


def cell_done(cell: Cell, study: dict[str, Any], root: Path) -> bool:
    """Whether a cell is trained and evaluated on every grid of the study."""
    folder = root / "cells" / cell.key
    names = ["train.json"] + [f"eval_{g}.json" for g in study["eval"]["grids"]]
    return all((folder / n).exists() for n in names)


def _init_worker() -> None:
    # one torch thread per process: stable timings, no contention between workers
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def _die_with_parent() -> None:
    """Worker initialiser: also end when the sweep process ends, however it ends (Linux)."""
    _init_worker()
    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


class _TerminatedError(Exception):
    """SIGTERM received by the sweep process."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise _TerminatedError(f"signal {signum}")


def run_sweep(
    cells: Iterable[Cell],
    study: dict[str, Any],
    root: Path,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    on_done: Callable[[str], None] | None = None,
) -> list[str]:
    """Run every unfinished cell; returns the keys run now. Finished cells are skipped.

    :param cells: the cells to run.
    :param study: the study config.
    :param root: the study folder.
    :param workers: local worker processes (``executor="local"``).
    :param executor: ``"local"`` or ``"ray"``.
    :param address: Ray cluster address (``"auto"``, ``"ray://host:port"``); None starts a
        local Ray instance.
    :param on_done: called with each finished cell's key (progress bars).
    """
    todo = [c for c in cells if not cell_done(c, study, root)]
    if not todo:
        return []
    if executor == "ray":
        return _run_ray(todo, study, root, workers, address, on_done)
    if executor != "local":
        raise ConfigError(f"unknown executor {executor!r}; choose 'local' or 'ray'")
    if workers <= 1:
        finished = []
        for cell in todo:
            _init_worker()
            try:
                finished.append(run_cell(cell, study, str(root)))
            except CellBusyError as err:
                print(f"skipped: {err}", file=sys.stderr)
                continue
            if on_done:
                on_done(cell.key)
        return finished
    finished = []
    pool = ProcessPoolExecutor(
        workers, mp_context=get_context("spawn"), initializer=_die_with_parent
    )
    in_main = threading.current_thread() is threading.main_thread()  # signals need it
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if in_main else None
    try:
        pending: set[Future[str]] = {pool.submit(run_cell, c, study, str(root)) for c in todo}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    key = fut.result()
                except CellBusyError as err:
                    print(f"skipped: {err}", file=sys.stderr)
                    continue
                finished.append(key)
                if on_done:
                    on_done(key)
    except (KeyboardInterrupt, _TerminatedError) as err:
        # Ctrl-C or SIGTERM: finished cells are on disk; stop the running ones now (they
        # restart afresh on resume) rather than wait for them
        processes = list((getattr(pool, "_processes", None) or {}).values())  # no API on 3.11
        for process in processes:
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise KeyboardInterrupt(str(err)) from err
    except BaseException:
        # a failed cell: start no new ones, but let the running ones finish and be kept
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    else:
        pool.shutdown()
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
    return finished


def _run_ray(
    todo: list[Cell],
    study: dict[str, Any],
    root: Path,
    workers: int,
    address: str | None,
    on_done: Callable[[str], None] | None,
) -> list[str]:
    try:
        import ray
    except ImportError as err:  # pragma: no cover - ray is in the bench extra
        raise ConfigError("--executor ray needs ray: pip install 'pi-mdp[bench]'") from err
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(_ray_cell)
        # an absolute root: Ray workers may run in another working directory (the cluster's
        # nodes must share the filesystem)
        refs = [remote.remote(c, study, str(root.resolve())) for c in todo]
        finished = []
        while refs:
            ready, refs = ray.wait(refs, num_returns=1)
            try:
                key = ray.get(ready[0])
            except CellBusyError as err:
                print(f"skipped: {err}", file=sys.stderr)
                continue
            finished.append(key)
            if on_done:
                on_done(key)
        return finished
    finally:
        if started_here:
            ray.shutdown()


def _ray_cell(cell: Cell, study: dict[str, Any], root: str) -> str:
    _init_worker()
    return run_cell(cell, study, root)
