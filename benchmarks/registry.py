"""Names the CLI accepts: systems, algorithms, variants, and their configs."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "ALGOS",
    "CONFIG_DIR",
    "SYSTEMS",
    "VARIANTS",
    "ConfigError",
    "algo_config",
    "check_choice",
    "merge",
    "study_config",
]

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
SYSTEMS = {"pendulum": "pi_mdp/Pendulum-v0", "cartpole": "pi_mdp/CartpoleSwingup-v0"}
ALGOS = ("pilco", "sac", "td3", "ppo")
VARIANTS = {
    "pilco": ("natural", "pi"),
    "sac": ("natural", "pi", "dr"),
    "td3": ("natural", "pi", "dr"),
    "ppo": ("natural", "pi", "dr"),
}
PILCO_SECTIONS = {"env", "model", "train", "eval"}
STUDY_KEYS = {"systems", "algos", "eval", "overrides"}
STUDY_EVAL_KEYS = {"n_episodes", "seed", "steps", "grids"}


class ConfigError(ValueError):
    """A config key or name that does not exist, reported before any work starts."""


def check_choice(kind: str, value: str, choices: Any) -> str:
    """Return ``value`` if it is one of ``choices``, else raise naming both."""
    if value not in choices:
        raise ConfigError(f"unknown {kind} {value!r}; choose from {sorted(choices)}")
    return value


def merge(
    base: dict[str, Any],
    override: dict[str, Any],
    where: str = "",
    open_at: frozenset[str] = frozenset(),
) -> dict[str, Any]:
    """Deep-merge ``override`` into a copy of ``base``; unknown keys are an error, except in
    the sections named in ``open_at`` (validated by their owner afterwards)."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        path = f"{where}.{key}" if where else key
        if key not in out and where.rpartition(".")[2] not in open_at:
            raise ConfigError(f"config key {path!r} does not exist; valid keys: {sorted(out)}")
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "policy_kwargs":
            out[key] = merge(out[key], value, path, open_at)
        else:
            out[key] = copy.deepcopy(value)
    return out


def algo_config(algo: str, system: str, override: dict[str, Any] | None = None) -> dict[str, Any]:
    """The YAML config ``configs/<algo>_<system>.yaml``, with ``override`` merged in."""
    check_choice("algorithm", algo, ALGOS)
    check_choice("system", system, SYSTEMS)
    path = CONFIG_DIR / f"{algo}_{system}.yaml"
    if not path.exists():
        raise ConfigError(f"no config {path.name} for {algo} on {system}")
    name = f"{algo}_{system}"
    if algo == "pilco":
        cfg = yaml.safe_load(path.read_text()) or {}
        # any PiPILCO parameter may be set in "model"; checked after the merge
        merged = merge(cfg, override or {}, name, frozenset({"model"}))
        _check_pilco(merged, path.name)
        return merged
    from benchmarks.baselines import load_config, parse_config

    # SB3 configs are constructor arguments: any may be added, the SB3 signature checks them
    merged = merge(load_config(algo, SYSTEMS[system]), override or {}, name, frozenset({name}))
    try:
        parse_config(algo, merged)
    except ValueError as err:
        raise ConfigError(f"{path.name}: {err}") from err
    return merged


def _check_pilco(cfg: dict[str, Any], name: str) -> None:
    import inspect

    from pi_pilco import PiPILCO

    unknown = set(cfg) - PILCO_SECTIONS
    if unknown:
        raise ConfigError(
            f"{name}: unknown section(s) {sorted(unknown)}; valid: {sorted(PILCO_SECTIONS)}"
        )
    # the sweep sets the seed, the log folder and the device itself
    set_here = {"self", "policy", "env", "seed", "tensorboard_log", "device", "_init_setup_model"}
    params = set(inspect.signature(PiPILCO.__init__).parameters) - set_here
    bad = set(cfg.get("model", {})) - params
    if bad:
        raise ConfigError(
            f"{name}: unknown PiPILCO parameter(s) {sorted(bad)}; valid: {sorted(params)}"
        )


def study_config(
    name_or_path: str | Path, override: dict[str, Any] | None = None
) -> dict[str, Any]:
    """A study config (``study_<name>.yaml`` or a path), validated."""
    path = Path(name_or_path)
    if not path.suffix:
        path = CONFIG_DIR / f"study_{name_or_path}.yaml"
    if not path.exists():
        raise ConfigError(f"no study config {path}")
    cfg = yaml.safe_load(path.read_text()) or {}
    unknown = set(cfg) - STUDY_KEYS
    if unknown:
        raise ConfigError(
            f"{path.name}: unknown key(s) {sorted(unknown)}; valid: {sorted(STUDY_KEYS)}"
        )
    bad_eval = set(cfg.get("eval", {})) - STUDY_EVAL_KEYS
    if bad_eval:
        raise ConfigError(f"{path.name}: unknown eval key(s) {sorted(bad_eval)}")
    for system in cfg.get("systems", []):
        check_choice("system", system, SYSTEMS)
    for algo, spec in cfg.get("algos", {}).items():
        check_choice("algorithm", algo, ALGOS)
        for variant in spec.get("variants", []):
            check_choice(f"{algo} variant", variant, VARIANTS[algo])
    for algo, per_system in (cfg.get("overrides") or {}).items():
        check_choice("algorithm", algo, ALGOS)
        for system, over in per_system.items():
            algo_config(algo, system, over)  # raises on unknown keys
    if override:
        cfg = merge(cfg, override)
    return cfg
