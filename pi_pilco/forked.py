"""Run one function in a forked child process while the parent goes on (POSIX only).

PILCO's policy restarts are independent optimisations of one deterministic objective: the
warm start can run here while the fresh starts run in a child that inherits the model, the
data and the fresh initialisations by ``fork`` (nothing to pickle on the way in). On one
machine at a fixed thread count the child computes exactly what the parent would have, so
the result is bit-identical to running the two one after the other.

``os.fork`` rather than :mod:`multiprocessing`: the child only computes and writes one pickle
to a pipe, and this also works inside daemonic worker processes (which multiprocessing does
not let have children).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pickle
import signal
import sys
import traceback
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import torch

__all__ = ["ForkedCall", "can_fork"]

T = TypeVar("T")


def can_fork() -> bool:
    """Whether this platform has ``os.fork`` (Linux, macOS; not Windows)."""
    return hasattr(os, "fork")


class ForkedCall(Generic[T]):
    """``fn()`` started in a forked child; :meth:`result` waits for it and returns its value.

    The child runs at the parent's torch thread count, sends its return value (pickled) or
    its traceback through a pipe and leaves with ``os._exit``, so it runs no ``atexit``
    handler and flushes no buffer it inherited. On Linux it is killed when the parent ends.

    :param fn: the function to run; its return value must pickle.
    :raises RuntimeError: from :meth:`result`, with the child's traceback if ``fn`` raised,
        or with its exit status if it died without an answer.
    """

    def __init__(self, fn: Callable[[], T]) -> None:
        if not can_fork():
            raise RuntimeError("ForkedCall needs os.fork (Linux or macOS)")
        threads = torch.get_num_threads()
        read_fd, write_fd = os.pipe()
        # unflushed output would otherwise be written twice, by the parent and by the child
        sys.stdout.flush()
        sys.stderr.flush()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:  # the child
            status = 1
            try:
                _die_with(parent)
                os.close(read_fd)
                torch.set_num_threads(threads)
                try:
                    payload: tuple[str, Any] = ("value", fn())
                except BaseException as exc:  # reported to the parent
                    payload = ("error", "".join(traceback.format_exception(exc)))
                with os.fdopen(write_fd, "wb") as pipe:
                    pickle.dump(payload, pipe, protocol=pickle.HIGHEST_PROTOCOL)
                status = 0
            finally:
                os._exit(status)
        os.close(write_fd)
        self.pid = pid
        self._read_fd = read_fd
        self._done = False

    def result(self) -> T:
        """Wait for the child and return ``fn()``'s value."""
        if self._done:
            raise RuntimeError("the forked call's result was already taken")
        self._done = True
        with os.fdopen(self._read_fd, "rb") as pipe:
            data = pipe.read()
        _, status = os.waitpid(self.pid, 0)
        if not data:
            raise RuntimeError(
                f"the forked process {self.pid} ended without an answer "
                f"({_describe_status(status)})"
            )
        kind, value = pickle.loads(data)
        if kind == "error":
            raise RuntimeError(f"the forked process {self.pid} raised:\n{value}")
        return value

    def cancel(self) -> None:
        """Kill the child (if it still runs) and reap it; :meth:`result` is then unavailable."""
        if self._done:
            return
        self._done = True
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGKILL)
        os.waitpid(self.pid, 0)
        os.close(self._read_fd)


def _die_with(parent: int) -> None:
    """End this (child) process when ``parent`` ends, however it ends (Linux): a killed
    training must not leave an optimisation running for minutes."""
    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() != parent:  # it ended before the line above ran
        os._exit(1)


def _describe_status(status: int) -> str:
    if os.WIFSIGNALED(status):
        return f"killed by signal {os.WTERMSIG(status)}"
    return f"exit status {os.WEXITSTATUS(status)}"
