"""File locks between processes writing one study folder (POSIX and Windows, via filelock)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from filelock import FileLock, Timeout

from benchmarks.registry import ConfigError

__all__ = ["CellBusyError", "cell_lock", "exclusive_lock"]


class CellBusyError(ConfigError):
    """Another process is running this cell (in the same study folder)."""


@contextmanager
def exclusive_lock(path: Path, what: str) -> Iterator[None]:
    """Hold a lock on ``path`` (created if missing) for the ``with`` block, waiting for it.

    Two writers of the same file (a sweep's closing report and a report asked for by hand)
    would otherwise interleave their writes; the second one waits, saying so on stderr.

    :param path: the lock file.
    :param what: what is being written, for the waiting message.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(path)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        print(f"waiting for another process writing {what} ({path})", file=sys.stderr)
        lock.acquire()
    try:
        yield
    finally:
        lock.release()


@contextmanager
def cell_lock(root: Path, key: str) -> Iterator[None]:
    """Hold the cell's lock, or raise :class:`CellBusyError` at once if another process
    holds it: two sweeps in one folder must not train (or delete) each other's cells.

    :param root: the study folder (the lock is ``root/.locks/<key>.lock``).
    :param key: the cell's (or oracle run's) name.
    """
    path = root / ".locks" / f"{key}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(path)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise CellBusyError(f"{key} is being run by another process in {root}") from None
    try:
        yield
    finally:
        lock.release()
