"""Running many cells: in this process, in local worker processes, or as Ray tasks.

Every cell trains at the nominal context, then evaluates each grid; each result is written
atomically, and a cell whose files exist is not redone, so a sweep killed at any point and
started again only does the missing work.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from benchmarks.cell_run import run_cell
from benchmarks.cells import Cell, cell_done
from benchmarks.locks import CellBusyError
from benchmarks.registry import ConfigError

__all__ = ["run_sweep"]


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
    parallel_restarts: bool = False,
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
    :param parallel_restarts: PILCO cells optimise their fresh policy starts in a second
        process (see :func:`~benchmarks.cell_run.run_cell`): two processes per worker.
    """
    todo = [c for c in cells if not cell_done(c, study, root)]
    if not todo:
        return []
    if executor == "ray":
        return _run_ray(todo, study, root, workers, address, on_done, parallel_restarts)
    if executor != "local":
        raise ConfigError(f"unknown executor {executor!r}; choose 'local' or 'ray'")
    if workers <= 1:
        finished = []
        for cell in todo:
            _init_worker()
            try:
                finished.append(run_cell(cell, study, str(root), parallel_restarts))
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
        pending: set[Future[str]] = {
            pool.submit(run_cell, c, study, str(root), parallel_restarts) for c in todo
        }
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
    parallel_restarts: bool = False,
) -> list[str]:
    try:
        import ray
    except ImportError as err:  # pragma: no cover - ray is in the bench extra
        raise ConfigError("--executor ray needs ray: pip install 'pi-mdp[bench]'") from err
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            init_local_ray(workers)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=2 if parallel_restarts else 1)(_ray_cell)
        # an absolute root: Ray workers may run in another working directory (the cluster's
        # nodes must share the filesystem)
        refs = [remote.remote(c, study, str(root.resolve()), parallel_restarts) for c in todo]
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


#: Ray's switch between a single-machine instance on the loopback address (its default on
#: Windows and macOS) and one reachable by other nodes (its default on Linux)
_RAY_CLUSTER_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def init_local_ray(workers: int) -> None:
    """Start a local Ray instance that listens on 127.0.0.1 only, without a dashboard.

    On Linux Ray's head binds its servers (GCS, raylet, workers) to the machine's external
    address, reachable from the network; ``ray.init(_node_ip_address="127.0.0.1")`` does
    not help, as Ray resolves a loopback address to the external one. Ray's single-machine
    mode (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, its default on Windows and macOS) takes
    the loopback address as the node's, and every server binds there. The setting is read
    when ``ray`` is imported, so it is also set on the imported constant, and restored
    after ``ray.init`` (the processes it started keep it).

    :param workers: CPUs of the instance (cells run at once).
    """
    import ray
    from ray._private import ray_constants

    saved_env, saved_flag = os.environ.get(_RAY_CLUSTER_ENV), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[_RAY_CLUSTER_ENV] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        ray.init(
            num_cpus=workers,
            include_dashboard=False,
            log_to_driver=False,
            _node_ip_address="127.0.0.1",
        )
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved_flag
        if saved_env is None:
            os.environ.pop(_RAY_CLUSTER_ENV, None)
        else:
            os.environ[_RAY_CLUSTER_ENV] = saved_env


def _ray_cell(cell: Cell, study: dict[str, Any], root: str, parallel_restarts: bool) -> str:
    _init_worker()
    return run_cell(cell, study, root, parallel_restarts)
