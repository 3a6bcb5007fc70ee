"""A study folder's configuration: created, checked against the cells' records, merged."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from benchmarks._io import remove_stale_temps, write_json_atomic
from benchmarks.cells import Cell, cell_config
from benchmarks.locks import exclusive_lock
from benchmarks.registry import ConfigError

__all__ = ["check_finished_cells", "merge_studies", "prepare_root", "refuse_other_config"]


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


def prepare_root(root: Path, study: dict[str, Any]) -> None:
    """Create the study folder, or check that it holds a study of this same configuration.

    The configuration is what a cell's results depend on: the evaluation protocol and the
    overrides of each (algorithm, system) pair. Which cells the study holds is its extent,
    and may grow: another seed, variant, algorithm, system or grid in the same folder
    (e.g. ``pi-bench train`` once per seed) is added to ``study.json``.

    :raises ConfigError: if ``root`` holds a study of another configuration.
    """
    root.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(root)  # of writes killed midway by an earlier run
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

    extent = ("grids", "estimated_context")  # what the study holds, not how it evaluates
    old_eval = {k: v for k, v in saved["eval"].items() if k not in extent}
    new_eval = {k: v for k, v in new["eval"].items() if k not in extent}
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
    estimated = _merge_estimated(
        saved["eval"].get("estimated_context", False), new["eval"].get("estimated_context", False)
    )
    if estimated:
        merged["eval"]["estimated_context"] = estimated
    if new_pairs <= old_pairs and merged == saved:
        return saved  # nothing new: leave the marker as it is
    # the (algorithm, system) pairs really run here, not the product of the two lists
    merged["pairs"] = [list(p) for p in sorted(old_pairs | new_pairs)]
    return merged


def _merge_estimated(a: bool | dict[str, list[str]], b: bool | dict[str, list[str]]) -> Any:
    """The union of two ``eval.estimated_context`` values: true (every grid) wins, two mappings
    join their systems' grids."""
    if a is True or b is True:
        return True
    joined = {system: list(grids) for system, grids in (a or {}).items()}
    for system, grids in (b or {}).items():
        have = joined.setdefault(system, [])
        have += [g for g in grids if g not in have]
    return joined or False


def _pairs(study: dict[str, Any]) -> set[tuple[str, str]]:
    if "pairs" in study:  # a merged marker
        return {(a, s) for a, s in study["pairs"]}
    return {(a, s) for a in study["algos"] for s in study["systems"]}
