"""Names the CLI accepts: systems, algorithms, variants, and their configs."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "ALGOS",
    "CONFIG_DIR",
    "ENV_DT",
    "POLE_KEYS",
    "SB3_ALGOS",
    "SB3_VARIANTS",
    "SYSTEMS",
    "SYSTEM_OF_ENV",
    "VARIANTS",
    "ConfigError",
    "algo_config",
    "check_choice",
    "check_study",
    "load_yaml",
    "merge",
    "study_config",
]

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
# The one registry of the benchmark's names: every other module reads these.
#: system name -> registered env id
SYSTEMS = {"pendulum": "pi_mdp/Pendulum-v0", "cartpole": "pi_mdp/CartpoleSwingup-v0"}
#: env id -> system name
SYSTEM_OF_ENV = {env_id: name for name, env_id in SYSTEMS.items()}
#: the pole's (mass, length) context names per env: the two axes of the evaluation grid
POLE_KEYS: dict[str, tuple[str, str]] = {
    "pi_mdp/Pendulum-v0": ("m", "l"),
    "pi_mdp/CartpoleSwingup-v0": ("pole_mass", "pole_length"),
}
#: control step of each env (s), for interaction times
ENV_DT = {"pi_mdp/Pendulum-v0": 0.05, "pi_mdp/CartpoleSwingup-v0": 0.05}
#: the PILCO policy class a config gets when its ``model.policy`` is not set
DEFAULT_PILCO_POLICY = "RBFPolicy"
#: the Stable-Baselines3 algorithms (class ``stable_baselines3.<NAME>``)
SB3_ALGOS = ("sac", "td3", "ppo")
ALGOS = ("pilco", *SB3_ALGOS)
#: SB3 variants: ``dr`` is the natural env with the context randomised at every reset
SB3_VARIANTS = ("natural", "pi", "dr")
VARIANTS = {"pilco": ("natural", "pi"), **{algo: SB3_VARIANTS for algo in SB3_ALGOS}}
PILCO_SECTIONS = {"env", "model", "train", "eval"}
STUDY_KEYS = {"systems", "algos", "eval", "overrides"}
STUDY_EVAL_KEYS = {"n_episodes", "seed", "steps", "grids"}
#: eval keys a study may add: ``estimated_context: true`` also evaluates every Π cell with the
#: context estimated online (files ``estimated_<grid>.json``) on every grid, a mapping such as
#: ``{pendulum: [mass_length], cartpole: [length]}`` on those grids of those systems only
STUDY_EVAL_OPTIONAL = {"estimated_context"}
#: keys a config may set that its YAML file leaves out (absent: the default behaviour)
OPTIONAL_KEYS = {"pilco_pendulum.train": {"stop_seed"}, "pilco_cartpole.train": {"stop_seed"}}


class ConfigError(ValueError):
    """A config key or name that does not exist, reported before any work starts."""


def check_choice(kind: str, value: str, choices: Any, where: str = "") -> str:
    """Return ``value`` if it is one of ``choices``, else raise naming both.

    :param where: the file and field, put before the message (``study.yaml: eval.grids``).
    """
    # a mapping or list where a name belongs (YAML indentation) is unhashable: same message
    if not isinstance(value, str) or value not in choices:
        prefix = f"{where}: " if where else ""
        raise ConfigError(f"{prefix}unknown {kind} {value!r}; choose from {sorted(choices)}")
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
        optional = key in OPTIONAL_KEYS.get(where, ())
        if key not in out and where.rpartition(".")[2] not in open_at and not optional:
            raise ConfigError(f"config key {path!r} does not exist; valid keys: {sorted(out)}")
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "policy_kwargs":
            out[key] = merge(out[key], value, path, open_at)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_yaml(path: Path, loader: type[yaml.SafeLoader] = yaml.SafeLoader) -> Any:
    """A YAML file's data; a syntax error is a :class:`ConfigError` naming file and line.

    :param path: the file.
    :param loader: a safe loader class (the SB3 configs use one that reads ``1e-3``).
    """
    try:
        return yaml.load(path.read_text(), Loader=loader)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{where}: not valid YAML: {problem}") from None


def algo_config(algo: str, system: str, override: dict[str, Any] | None = None) -> dict[str, Any]:
    """The YAML config ``configs/<algo>_<system>.yaml``, with ``override`` merged in."""
    check_choice("algorithm", algo, ALGOS)
    check_choice("system", system, SYSTEMS)
    path = CONFIG_DIR / f"{algo}_{system}.yaml"
    if not path.exists():
        raise ConfigError(f"no config {path.name} for {algo} on {system}")
    name = f"{algo}_{system}"
    if algo == "pilco":
        cfg = load_yaml(path) or {}
        # any PiPILCO parameter may be set in "model"; checked after the merge
        merged = merge(cfg, override or {}, name, frozenset({"model"}))
        _check_pilco(merged, path.name)
        return merged
    from benchmarks.sb3_config import load_config, parse_config

    # SB3 configs are constructor arguments: any may be added, the SB3 signature checks them
    merged = merge(load_config(algo, SYSTEMS[system]), override or {}, name, frozenset({name}))
    try:
        parse_config(algo, merged)
    except ValueError as err:
        raise ConfigError(f"{path.name}: {err}") from err
    return merged


#: the keys of a PILCO config's "model" section besides the settings (the sweep sets the
#: seed, the log folder and the device itself)
PILCO_MODEL_EXTRA = frozenset({"policy", "policy_kwargs", "verbose"})
#: model keys whose values can only be checked against an env (its observation size)
_PILCO_ENV_KEYS = frozenset({"policy_kwargs", "cost_target", "cost_weight", "angle_observations"})


def _pilco_model_keys() -> frozenset[str]:
    from pi_pilco import PILCOSettings

    return frozenset(PILCOSettings.names()) | PILCO_MODEL_EXTRA


def _check_pilco(cfg: dict[str, Any], name: str) -> None:
    unknown = set(cfg) - PILCO_SECTIONS
    if unknown:
        raise ConfigError(
            f"{name}: unknown section(s) {sorted(unknown)}; valid: {sorted(PILCO_SECTIONS)}"
        )
    params = _pilco_model_keys()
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
    cfg = load_yaml(path) or {}
    if not isinstance(cfg, dict):
        raise ConfigError(f"{path.name}: a study is a mapping of {sorted(STUDY_KEYS)}")
    if override:
        cfg = merge(cfg, override)
    return check_study(cfg, path.name)


def _check_estimated_context(value: Any, ev: dict[str, Any], systems: list[str], name: str) -> None:
    """``eval.estimated_context``: true/false, or a mapping of systems to the study's grids
    that their Π cells are also evaluated on with the context estimated."""
    if isinstance(value, bool):
        return
    if not isinstance(value, dict):
        raise ConfigError(
            f"{name}: eval.estimated_context must be true, false or a mapping of systems to "
            f"grids, got {value!r}"
        )
    for system, grids in value.items():
        if system not in systems:
            raise ConfigError(
                f"{name}: eval.estimated_context names the system {system!r}, which is not "
                f"among the study's systems {systems}"
            )
        if not isinstance(grids, list) or not all(g in ev["grids"] for g in grids):
            raise ConfigError(
                f"{name}: eval.estimated_context.{system} must be a list of the study's grids "
                f"{ev['grids']}, got {grids!r}"
            )


def check_study(cfg: dict[str, Any], name: str) -> dict[str, Any]:
    """Validate a study config (from a file or built in memory), with every override's values.

    :param cfg: the study config.
    :param name: where it comes from, for the messages (a file name, "the command line").
    :return: ``cfg``.
    :raises ConfigError: naming the field and the value.
    """
    unknown = set(cfg) - STUDY_KEYS
    if unknown:
        raise ConfigError(f"{name}: unknown key(s) {sorted(unknown)}; valid: {sorted(STUDY_KEYS)}")
    _check_study(cfg, name)
    overrides = cfg.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise ConfigError(f"{name}: overrides must map algorithms to systems to overrides")
    for algo, per_system in overrides.items():
        check_choice("algorithm", algo, ALGOS, f"{name}: overrides")
        if not isinstance(per_system, dict):
            raise ConfigError(f"{name}: overrides.{algo} must map systems to overrides")
        for system, over in per_system.items():
            where = f"overrides.{algo}.{system}"
            if not isinstance(over, dict):
                raise ConfigError(f"{name}: {where} must be a mapping of config keys")
            merged = algo_config(algo, system, over)  # raises on unknown keys
            if algo == "pilco":
                check_pilco_values(merged, where)
            else:
                check_sb3_values(algo, system, merged, where)
    return cfg


def check_sb3_values(algo: str, system: str, cfg: dict[str, Any], name: str) -> None:
    """Check an SB3 config's values (``batch_size: abc``) before anything is written.

    :raises ConfigError: naming ``name``, the key and the value.
    """
    from benchmarks.sb3_config import check_values

    try:
        check_values(algo, SYSTEMS[system], cfg)
    except ValueError as err:
        raise ConfigError(f"{name}: {err}") from err


def check_pilco_values(cfg: dict[str, Any], name: str) -> None:
    """Check a PILCO config's values, so that a bad value (``horizon: abc``) fails now,
    naming the override, rather than when its cell starts training.

    The settings are validated by :class:`~pi_pilco.PILCOSettings` alone; the PiPILCO is built
    on the config's env only when a value depends on the env (``policy_kwargs``, the cost, the
    angle pairs: they are checked against the observation size) or the policy is not the
    default ``RBFPolicy``.

    :raises ConfigError: naming the section and the error.
    """
    from pi_pilco import PILCOSettings, PiPILCO

    train, ev = cfg.get("train", {}), cfg.get("eval", {})
    for section, key in (("train", "max_episodes"), ("eval", "n_episodes"), ("eval", "steps")):
        value = (train if section == "train" else ev).get(key)
        if not _positive_int(value):
            raise ConfigError(f"{name}: {section}.{key} must be a positive integer, got {value!r}")
    stop_seed = train.get("stop_seed", 0)
    if not isinstance(stop_seed, int) or isinstance(stop_seed, bool) or stop_seed < 0:
        raise ConfigError(f"{name}: train.stop_seed must be an integer >= 0, got {stop_seed!r}")
    target = train.get("success_target")
    if not isinstance(target, int | float) or not 0 < target <= 1:
        raise ConfigError(f"{name}: train.success_target must be in (0, 1], got {target!r}")
    model = cfg.get("model", {})
    if "parallel_restarts" in model:
        # it changes the wall time only, so a run's config (and identity) leaves it out
        raise ConfigError(
            f"{name}: model.parallel_restarts is not a config setting (it changes no result); "
            "pass --parallel-restarts to pi-bench train, reproduce or oracle instead"
        )
    verbose = model.get("verbose", 0)
    if not isinstance(verbose, int) or isinstance(verbose, bool) or verbose < 0:
        raise ConfigError(f"{name}: model: verbose must be an integer >= 0, got {verbose!r}")
    model = dict(model)
    policy = model.pop("policy", DEFAULT_PILCO_POLICY)
    if policy not in PiPILCO.policy_aliases:  # the names PiPILCO itself accepts
        raise ConfigError(
            f"{name}: model.policy must be one of {sorted(PiPILCO.policy_aliases)}, got {policy!r}"
        )
    try:
        PILCOSettings.from_dict(model)
        if _PILCO_ENV_KEYS & set(model) or policy != DEFAULT_PILCO_POLICY:
            import gymnasium as gym

            import pi_mdp  # noqa: F401  (registers the envs)

            PiPILCO(policy, gym.make(cfg["env"]), **model)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name}: model: {err}") from err


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def _check_study(cfg: dict[str, Any], name: str) -> None:
    """Every field a sweep reads, present and valid: a bad grid name or episode count must
    fail here, not after an hour of training."""
    from benchmarks.grids import GRIDS, grid_applies, make_grid

    missing = [k for k in ("systems", "algos", "eval") if k not in cfg]
    if missing:
        raise ConfigError(f"{name}: missing key(s) {missing}; a study names {sorted(STUDY_KEYS)}")
    systems, algos, ev = cfg["systems"], cfg["algos"], cfg["eval"]
    if not isinstance(systems, list) or not systems:
        raise ConfigError(f"{name}: systems must be a non-empty list, got {systems!r}")
    for system in systems:
        check_choice("system", system, SYSTEMS, f"{name}: systems")
    if not isinstance(algos, dict) or not algos:
        raise ConfigError(f"{name}: algos must map algorithms to variants and seeds")
    for algo, spec in algos.items():
        check_choice("algorithm", algo, ALGOS, f"{name}: algos")
        if not isinstance(spec, dict) or set(spec) != {"variants", "seeds"}:
            got = sorted(spec) if isinstance(spec, dict) else spec
            raise ConfigError(f"{name}: algos.{algo} must hold variants and seeds, got {got!r}")
        if not isinstance(spec["variants"], list) or not spec["variants"]:
            raise ConfigError(f"{name}: algos.{algo}.variants must be a non-empty list")
        for variant in spec["variants"]:
            check_choice(f"{algo} variant", variant, VARIANTS[algo], f"{name}: algos.{algo}")
        seeds = spec["seeds"]
        if (
            not isinstance(seeds, list)
            or not seeds
            or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in seeds)
        ):
            raise ConfigError(
                f"{name}: algos.{algo}.seeds must be a non-empty list of integers >= 0, "
                f"got {seeds!r}"
            )
    if not isinstance(ev, dict):
        raise ConfigError(f"{name}: eval must be a mapping, got {ev!r}")
    bad_eval = set(ev) - STUDY_EVAL_KEYS - STUDY_EVAL_OPTIONAL
    if bad_eval:
        raise ConfigError(f"{name}: unknown eval key(s) {sorted(bad_eval)}")
    lacking = sorted(STUDY_EVAL_KEYS - set(ev))
    if lacking:
        raise ConfigError(f"{name}: eval lacks {lacking}")
    for key in ("n_episodes", "steps"):
        if not _positive_int(ev[key]):
            raise ConfigError(f"{name}: eval.{key} must be a positive integer, got {ev[key]!r}")
    if not isinstance(ev["seed"], int) or isinstance(ev["seed"], bool) or ev["seed"] < 0:
        raise ConfigError(f"{name}: eval.seed must be an integer >= 0, got {ev['seed']!r}")
    if not isinstance(ev["grids"], list):
        raise ConfigError(f"{name}: eval.grids must be a list, got {ev['grids']!r}")
    for grid in ev["grids"]:
        check_choice("grid", grid, GRIDS, f"{name}: eval.grids")
        applies = [s for s in systems if grid_applies(SYSTEMS[s], grid)]
        if not applies:
            raise ConfigError(
                f"{name}: eval.grids {grid!r} applies to none of the study's systems {systems}"
            )
        for system in applies:
            try:  # the grid's contexts must lie in the env's valid range
                make_grid(SYSTEMS[system], grid)
            except ValueError as err:
                raise ConfigError(f"{name}: eval.grids {grid!r} on {system}: {err}") from err
    _check_estimated_context(ev.get("estimated_context", False), ev, systems, name)
