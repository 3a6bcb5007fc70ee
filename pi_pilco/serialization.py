"""Saving and loading PiPILCO without pickle: JSON settings plus safetensors tensors in a zip.

A file made by SB3's pickle-based ``save`` (or crafted to look like one) is refused before
anything in it is deserialised, so a malicious payload never runs.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import torch
from gymnasium import spaces
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors

from pi_pilco.env_interface import pi_units_of, units_mismatch
from pi_pilco.settings import PILCOSettings

if TYPE_CHECKING:
    from stable_baselines3.common.type_aliases import GymEnv

    from pi_pilco.pilco import PiPILCO

__all__ = ["FORMAT_VERSION", "ModelFileError", "load_model", "save_model"]

FORMAT_VERSION = 1
SETTINGS = "pi_pilco.json"
TENSORS = "tensors.safetensors"
T = TypeVar("T", bound="PiPILCO")

#: the ``hyperparameters`` of a file: the settings and the seed
_HYPERPARAMETERS = (*PILCOSettings.names(), "seed")
#: settings that files of the first release held beside ``hyperparameters``
_TOP_LEVEL_SETTINGS = ("cost_target", "cost_weight")


_SPACES = ("observation_space", "action_space")
_REQUIRED = (
    "policy_class",
    "policy_kwargs",
    "hyperparameters",
    *_SPACES,
    "pi_units",
    "num_timesteps",
    "n_episodes",
)


class ModelFileError(ValueError):
    """A file that is not a readable PiPILCO model (truncated, corrupted, foreign)."""


def _box(space: spaces.Box) -> dict[str, Any]:
    return {"shape": list(space.shape), "low": space.low.tolist(), "high": space.high.tolist()}


def save_model(model: PiPILCO, path: str | Path) -> None:
    """Write ``model`` to ``path`` (``.zip`` appended when there is no suffix)."""
    path = Path(path)
    if not path.suffix:
        path = path.with_suffix(".zip")
    settings: dict[str, Any] = {
        "format": "pi_pilco",
        "format_version": FORMAT_VERSION,
        "policy_class": type(model.policy).__name__,
        "policy_kwargs": model.policy_kwargs,
        "hyperparameters": {**model.settings.to_dict(), "seed": model.seed},
        "observation_space": _box(model.observation_space),  # type: ignore[arg-type]
        "action_space": _box(model.action_space),  # type: ignore[arg-type]
        "pi_units": model.pi_units,
        "training_context": model.training_context,
        "num_timesteps": model.num_timesteps,
        "n_episodes": model.n_episodes,
        "policy_initialised": model._policy_initialised,
        # so that training goes on where it stopped instead of replaying the random streams
        "rng_state": model._np_rng.bit_generator.state,
        "particle_seed": model.particle_seed,
        "history": model.history,
    }
    tensors = {f"policy.{k}": v.detach().contiguous() for k, v in model.policy.state_dict().items()}
    tensors["data.inputs"] = torch.as_tensor(model.inputs, dtype=torch.float64)
    tensors["data.targets"] = torch.as_tensor(model.targets, dtype=torch.float64)
    if model.dynamics.is_fitted:
        for k, v in model.dynamics.get_state().items():
            tensors[f"gp.{k}"] = v.detach().contiguous()
    if model.init_mean is not None and model.init_cov is not None:
        tensors["init.mean"] = model.init_mean
        tensors["init.cov"] = model.init_cov
    tensors["rng.torch"] = model._torch_gen.get_state()
    try:
        settings_json = json.dumps(settings, indent=2)
    except TypeError as err:
        raise TypeError(f"cannot save {path}: a setting is not JSON data ({err})") from err
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(SETTINGS, settings_json)
            zf.writestr(TENSORS, save_tensors(tensors))
        tmp.replace(path)  # atomic: a crash never leaves a half-written model
    finally:
        tmp.unlink(missing_ok=True)


def _read(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    if not path.exists():
        raise FileNotFoundError(f"no model file at {path}")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if SETTINGS not in names or TENSORS not in names:
                foreign = "an SB3 pickle-based file" if "data" in names else "not a PiPILCO file"
                raise ModelFileError(
                    f"{path} is {foreign} (members {sorted(names)}); PiPILCO files hold "
                    f"{SETTINGS} and {TENSORS}, and nothing is ever unpickled"
                )
            settings = json.loads(zf.read(SETTINGS).decode("utf-8"))
            tensors = load_tensors(zf.read(TENSORS))
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError) as err:
        raise ModelFileError(f"{path} is truncated or not a zip file: {err}") from err
    except Exception as err:  # json / safetensors / zlib decoding errors
        raise ModelFileError(f"{path} is corrupted: {type(err).__name__}: {err}") from err
    if not isinstance(settings, dict) or settings.get("format") != "pi_pilco":
        raise ModelFileError(f"{path} is not a PiPILCO file (no 'format': 'pi_pilco')")
    if settings.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            f"{path} has format version {settings.get('format_version')}, this version reads "
            f"{FORMAT_VERSION}"
        )
    return settings, tensors


def _check_env(settings: dict[str, Any], env: GymEnv, path: Path) -> None:
    units = pi_units_of(env)
    if units != settings["pi_units"]:
        why = units_mismatch(settings["pi_units"], units)
        raise ValueError(f"refusing to attach {path}: {why}")
    for kind in ("observation_space", "action_space"):
        space, saved = getattr(env, kind), settings[kind]
        # a Π wrapper's boxes depend on the context it was built at: there only shapes count
        same = isinstance(space, spaces.Box) and list(space.shape) == saved["shape"]
        if same and units is None:
            same = np.allclose(space.low, saved["low"]) and np.allclose(space.high, saved["high"])
        if not same:
            raise ValueError(f"{path}: the env's {kind} {space} differs from the saved {saved}")


def _box_of(saved: Any, kind: str, path: Path) -> spaces.Box:
    try:
        low = np.array(saved["low"], dtype=np.float32)
        high = np.array(saved["high"], dtype=np.float32)
        box = spaces.Box(low, high)
    except (KeyError, TypeError, ValueError) as err:
        raise ModelFileError(f"{path}: field {kind!r} is not a Box ({saved!r})") from err
    if list(box.shape) != saved.get("shape"):
        raise ModelFileError(f"{path}: field {kind!r} has shape {box.shape}, not {saved['shape']}")
    return box


def _tensor(tensors: dict[str, torch.Tensor], key: str, shape: tuple[int, ...], path: Path) -> Any:
    if key not in tensors:
        raise ModelFileError(f"{path}: tensor {key!r} is missing")
    t = tensors[key]
    if tuple(t.shape[1:]) != shape[1:] or (shape[0] >= 0 and t.shape[0] != shape[0]):
        want = ("n", *shape[1:]) if shape[0] < 0 else shape
        raise ModelFileError(f"{path}: tensor {key!r} has shape {tuple(t.shape)}, expected {want}")
    if not torch.isfinite(t).all():
        raise ModelFileError(f"{path}: tensor {key!r} holds NaN or inf")
    return t


def load_model(
    cls: type[T],
    path: str | Path,
    env: GymEnv | None = None,
    custom_objects: dict[str, Any] | None = None,
    **kwargs: Any,
) -> T:
    """Rebuild a model saved by :func:`save_model`.

    :param cls: the model class.
    :param path: the zip file (``.zip`` appended when missing and the file is not found).
    :param env: env to attach (checked against the saved units and spaces), or None.
    :param custom_objects: ``{"policy_class": cls}`` for a policy class that is not one of
        ``cls.policy_aliases`` (a file names its policy class, it never holds code).
    :param kwargs: hyperparameters to override.
    :raises ModelFileError: for a truncated, corrupted or foreign file, naming the file and
        what is wrong: a missing or malformed field (``num_timesteps``, ``rng_state``, ...), a
        tensor of the wrong shape, NaN or inf in a tensor (the policy's included).
    """
    path = Path(path)
    if not path.exists() and not path.suffix:
        path = path.with_suffix(".zip")
    settings, tensors = _read(path)
    missing = [k for k in _REQUIRED if k not in settings]
    if missing:
        raise ModelFileError(f"{path}: settings lack {missing}")
    if env is not None:
        _check_env(settings, env, path)
    policy_name = settings["policy_class"]
    policy_class = (custom_objects or {}).get("policy_class") or cls.policy_aliases.get(policy_name)
    if policy_class is None:
        raise ModelFileError(
            f"{path}: unknown policy class {policy_name!r}; pass "
            f"custom_objects={{'policy_class': {policy_name}}} to load a custom policy"
        )
    saved_hyper = settings["hyperparameters"]
    if not isinstance(saved_hyper, dict) or set(saved_hyper) - set(_HYPERPARAMETERS):
        raise ModelFileError(f"{path}: field 'hyperparameters' is not valid: {saved_hyper!r}")
    for key in _TOP_LEVEL_SETTINGS:
        if key in settings:
            saved_hyper = {key: settings[key], **saved_hyper}
    saved_spaces = {kind: _box_of(settings[kind], kind, path) for kind in _SPACES}
    try:
        model = cls(
            policy=policy_class,  # type: ignore[arg-type]
            env=env,
            policy_kwargs=settings["policy_kwargs"],
            _init_setup_model=False,
            **{**saved_hyper, **kwargs},
        )
    except (TypeError, ValueError) as err:
        raise ModelFileError(f"{path}: the saved settings are not valid: {err}") from err
    model.pi_units = settings["pi_units"]
    model.training_context = settings.get("training_context")
    if env is None or model.pi_units is not None:
        # a Π model keeps the Π boxes it was trained with, whatever context the env is at
        model.observation_space, model.action_space = saved_spaces.values()
    try:
        model._setup_model()
    except (TypeError, ValueError) as err:
        raise ModelFileError(f"{path}: the saved settings are not valid: {err}") from err
    policy_state = {k[len("policy.") :]: v for k, v in tensors.items() if k.startswith("policy.")}
    for key, value in policy_state.items():
        # a NaN policy would load and spread NaN into every evaluation and report
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ModelFileError(f"{path}: tensor 'policy.{key}' holds NaN or inf")
    try:
        model.policy.load_state_dict(policy_state)
    except RuntimeError as err:
        raise ModelFileError(
            f"{path}: policy tensors do not fit {policy_class.__name__}: {err}"
        ) from err
    d_in, d_out = model.inputs.shape[1], model.targets.shape[1]
    model.inputs = _tensor(tensors, "data.inputs", (-1, d_in), path).numpy().copy()
    n = model.inputs.shape[0]
    model.targets = _tensor(tensors, "data.targets", (n, d_out), path).numpy().copy()
    gp_state = {k[len("gp.") :]: v for k, v in tensors.items() if k.startswith("gp.")}
    if gp_state:
        for key in ("lengthscales", "signal_variance", "noise_variance"):
            t = gp_state.get(key, torch.tensor([math.nan]))
            positive = t > 0 if key == "lengthscales" else t >= 0
            if not (torch.isfinite(t).all() and positive.all()):
                raise ModelFileError(f"{path}: GP hyperparameter {key!r} is missing or invalid")
        try:
            model.dynamics.set_state(gp_state)
        except ValueError as err:
            raise ModelFileError(f"{path}: the GP state is not valid: {err}") from err
    if ("init.mean" in tensors) != ("init.cov" in tensors):
        raise ModelFileError(f"{path}: 'init.mean' and 'init.cov' come together")
    if "init.mean" in tensors:
        d = model.state_dim
        model.init_mean = _tensor(tensors, "init.mean", (d,), path).clone()
        model.init_cov = _tensor(tensors, "init.cov", (d, d), path).clone()
    if "rng.torch" in tensors:
        try:
            model._torch_gen.set_state(tensors["rng.torch"])
        except (RuntimeError, TypeError, ValueError) as err:
            raise ModelFileError(f"{path}: tensor 'rng.torch' is not a torch RNG state") from err
    if "rng_state" in settings:
        try:
            model._np_rng.bit_generator.state = settings["rng_state"]
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            kind = type(model._np_rng.bit_generator).__name__
            raise ModelFileError(
                f"{path}: field 'rng_state' is not a numpy {kind} state "
                f"({type(err).__name__}: {err})"
            ) from err
    particle_seed = settings.get("particle_seed")
    bad = isinstance(particle_seed, bool) or not isinstance(particle_seed, int | None)
    if bad or (particle_seed is not None and particle_seed < 0):
        raise ModelFileError(f"{path}: field 'particle_seed' must be an integer >= 0 or null")
    model.particle_seed = particle_seed
    model.num_timesteps = _count(settings, "num_timesteps", path)
    model.n_episodes = _count(settings, "n_episodes", path)
    # files without the flag: the policy was initialised once a learned episode ran
    initialised = settings.get("policy_initialised", model.n_episodes > model.n_random_episodes)
    if not isinstance(initialised, bool):
        raise ModelFileError(
            f"{path}: field 'policy_initialised' must be true or false, got {initialised!r}"
        )
    model._policy_initialised = initialised
    history = settings.get("history", [])
    if not isinstance(history, list) or not all(isinstance(r, dict) for r in history):
        raise ModelFileError(f"{path}: field 'history' must be a list of records")
    model.history = list(history)
    return model


def _count(settings: dict[str, Any], key: str, path: Path) -> int:
    """The integer field ``key`` (>= 0) of a file's settings; a ModelFileError otherwise."""
    value = settings[key]
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ModelFileError(f"{path}: field {key!r} must be an integer >= 0, got {value!r}")
    return value
