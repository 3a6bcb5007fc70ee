"""Saving and loading PiPILCO without pickle: JSON settings plus safetensors tensors in a zip.

A file made by SB3's pickle-based ``save`` (or crafted to look like one) is refused before
anything in it is deserialised, so a malicious payload never runs.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import torch
from gymnasium import spaces
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors

from pi_pilco.common import pi_units_of

if TYPE_CHECKING:
    from stable_baselines3.common.type_aliases import GymEnv

    from pi_pilco.pilco import PiPILCO

__all__ = ["FORMAT_VERSION", "ModelFileError", "load_model", "save_model"]

FORMAT_VERSION = 1
SETTINGS = "pi_pilco.json"
TENSORS = "tensors.safetensors"
T = TypeVar("T", bound="PiPILCO")

_HYPERPARAMETERS = (
    "horizon",
    "action_repeat",
    "episode_steps",
    "n_random_episodes",
    "policy_iterations",
    "gp_iterations",
    "sparse_threshold",
    "num_inducing",
    "initial_state_samples",
    "checkpoint",
    "angle_observations",
    "policy_restarts",
    "seed",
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
        "hyperparameters": {k: getattr(model, k) for k in _HYPERPARAMETERS},
        "observation_space": _box(model.observation_space),  # type: ignore[arg-type]
        "action_space": _box(model.action_space),  # type: ignore[arg-type]
        "pi_units": None if model.env is None else pi_units_of(model.env),
        "training_context": None if model.cost is None else model.cost.context,
        "num_timesteps": model.num_timesteps,
        "n_episodes": model.n_episodes,
        "history": model.history,
        # user overrides of the cost; otherwise the env's own is read when one is attached
        "cost_target": None if model.cost_target is None else model.cost_target.tolist(),
        "cost_weight": None if model.cost_weight is None else model.cost_weight.tolist(),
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
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(SETTINGS, json.dumps(settings, indent=2))
        zf.writestr(TENSORS, save_tensors(tensors))
    tmp.replace(path)  # atomic: a crash never leaves a half-written model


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
        raise ValueError(
            f"{path} was trained on an env with Π units {settings['pi_units']}, but this env "
            f"has {units}; refusing to attach it"
        )
    for kind in ("observation_space", "action_space"):
        space, saved = getattr(env, kind), settings[kind]
        same = (
            isinstance(space, spaces.Box)
            and list(space.shape) == saved["shape"]
            and np.allclose(space.low, saved["low"])
            and np.allclose(space.high, saved["high"])
        )
        if not same:
            raise ValueError(f"{path}: the env's {kind} {space} differs from the saved {saved}")


def load_model(cls: type[T], path: str | Path, env: GymEnv | None = None, **kwargs: Any) -> T:
    """Rebuild a model saved by :func:`save_model`.

    :param cls: the model class.
    :param path: the zip file (``.zip`` appended when missing and the file is not found).
    :param env: env to attach (checked against the saved units and spaces), or None.
    :param kwargs: hyperparameters to override.
    """
    path = Path(path)
    if not path.exists() and not path.suffix:
        path = path.with_suffix(".zip")
    settings, tensors = _read(path)
    if env is not None:
        _check_env(settings, env, path)
    hyper = {**settings["hyperparameters"], **kwargs}
    policy_class = cls.policy_aliases.get(settings["policy_class"])
    if policy_class is None:
        raise ModelFileError(f"{path}: unknown policy class {settings['policy_class']!r}")
    model = cls(
        policy=settings["policy_class"],
        env=env,
        policy_kwargs=settings["policy_kwargs"],
        cost_target=settings.get("cost_target"),
        cost_weight=settings.get("cost_weight"),
        _init_setup_model=False,
        **hyper,
    )
    if env is None:
        for kind in ("observation_space", "action_space"):
            saved = settings[kind]
            box = spaces.Box(
                np.array(saved["low"], dtype=np.float32), np.array(saved["high"], dtype=np.float32)
            )
            setattr(model, kind, box)
    model._setup_model()
    policy_state = {k[len("policy.") :]: v for k, v in tensors.items() if k.startswith("policy.")}
    try:
        model.policy.load_state_dict(policy_state)
    except RuntimeError as err:
        raise ModelFileError(
            f"{path}: policy tensors do not fit {policy_class.__name__}: {err}"
        ) from err
    model.inputs = tensors["data.inputs"].numpy().copy()
    model.targets = tensors["data.targets"].numpy().copy()
    gp_state = {k[len("gp.") :]: v for k, v in tensors.items() if k.startswith("gp.")}
    if gp_state:
        model.dynamics.set_state(gp_state)
    if "init.mean" in tensors:
        model.init_mean = tensors["init.mean"].clone()
        model.init_cov = tensors["init.cov"].clone()
    model.num_timesteps = int(settings["num_timesteps"])
    model.n_episodes = int(settings["n_episodes"])
    model.history = list(settings.get("history", []))
    return model
