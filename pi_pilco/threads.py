"""Torch's intra-op thread count, set for a call and restored afterwards."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

__all__ = ["torch_threads"]


@contextlib.contextmanager
def torch_threads(n_threads: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n_threads)`` and restore the caller's count
    afterwards, also when the block raises.

    PILCO's linear algebra is small and dense (matrices of a few hundred rows): extra threads
    mostly add synchronisation, and on a loaded machine they wait for each other (a 2-episode
    pendulum run took 548 s with torch's default threads on a loaded 2-core machine, 34 s with
    one).

    :param n_threads: threads for the block, or None to leave torch's setting alone.
    """
    if n_threads is None:
        yield
        return
    before = torch.get_num_threads()
    if before != n_threads:
        torch.set_num_threads(n_threads)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
