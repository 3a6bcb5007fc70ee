"""The study as a resumable sweep of cells: the names of :mod:`benchmarks.cells`,
:mod:`benchmarks.study`, :mod:`benchmarks.cell_run`, :mod:`benchmarks.locks` and
:mod:`benchmarks.executors` in one place, for scripts that import them from here."""

from __future__ import annotations

from benchmarks.cell_run import evaluate_cell, load_cell_policy, run_cell
from benchmarks.cells import Cell, cell_config, cell_done, cells_of
from benchmarks.executors import run_sweep
from benchmarks.locks import CellBusyError, cell_lock
from benchmarks.study import check_finished_cells, merge_studies, prepare_root, refuse_other_config

__all__ = [
    "Cell",
    "CellBusyError",
    "cell_config",
    "cell_done",
    "cell_lock",
    "cells_of",
    "check_finished_cells",
    "evaluate_cell",
    "load_cell_policy",
    "merge_studies",
    "prepare_root",
    "refuse_other_config",
    "run_cell",
    "run_sweep",
]
