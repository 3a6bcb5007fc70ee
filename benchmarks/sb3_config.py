"""SB3 configs of the study: read (``configs/<algo>_<system>.yaml``), parsed into
constructor arguments, and their values checked before any work (see :func:`parse_config`)."""

from __future__ import annotations

import inspect
import re
import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from torch import nn

from benchmarks.registry import CONFIG_DIR, SB3_ALGOS, SYSTEM_OF_ENV, load_yaml

__all__ = ["ALGOS", "check_values", "load_config", "parse_config"]

#: the SB3 class of each algorithm name of :data:`benchmarks.registry.SB3_ALGOS`
ALGOS: dict[str, type[BaseAlgorithm]] = {
    a: getattr(stable_baselines3, a.upper()) for a in SB3_ALGOS
}
_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}
_POLICY_KWARGS = ("net_arch", "log_std_init", "activation_fn", "ortho_init", "n_critics")
_META_KEYS = ("n_timesteps", "policy", "n_envs", "noise_type", "noise_std")
# constructor parameters train_sb3 sets itself (or that YAML cannot express)
_SET_HERE = {"self", "policy", "env", "seed", "tensorboard_log", "action_noise"}
_SET_HERE |= {"_init_setup_model", "replay_buffer_class", "rollout_buffer_class"}


class _Loader(yaml.SafeLoader):
    """Safe YAML that also reads ``1e-3`` as a float (YAML 1.2), as rl-zoo's configs write it."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^[-+]?\.(inf|Inf|INF)$|^\.(nan|NaN)$"),
    list("-+0123456789."),
)


def load_config(algo: str, env_id: str) -> dict[str, Any]:
    """Read ``configs/{algo}_{system}.yaml`` for an env id (system: pendulum or cartpole)."""
    path = CONFIG_DIR / f"{algo}_{SYSTEM_OF_ENV.get(env_id, env_id)}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"no config {path.name} in {CONFIG_DIR}")
    return dict(load_yaml(path, _Loader) or {})


def _policy_kwargs(raw: Any) -> dict[str, Any]:
    if not isinstance(raw, Mapping):
        raise ValueError(f"policy_kwargs must be a YAML mapping (never a code string), got {raw!r}")
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in _POLICY_KWARGS:
            raise ValueError(f"unsupported policy_kwargs key {key!r}; supported: {_POLICY_KWARGS}")
        if key == "activation_fn":
            if value not in _ACTIVATIONS:
                raise ValueError(f"activation_fn {value!r} not in {sorted(_ACTIVATIONS)}")
            value = _ACTIVATIONS[value]
        elif key == "net_arch":
            sizes = value.values() if isinstance(value, Mapping) else [value]
            if not all(isinstance(s, list) and all(isinstance(n, int) for n in s) for s in sizes):
                raise ValueError(f"net_arch must be a list of ints (or pi/qf/vf lists): {value!r}")
            value = dict(value) if isinstance(value, Mapping) else list(value)
        elif key == "log_std_init":
            value = float(value)
        out[key] = value
    return out


def parse_config(
    algo: str, config: Mapping[str, Any], n_actions: int = 1
) -> tuple[int, str, int, dict[str, Any]]:
    """Check a config and split it into ``(n_timesteps, policy, n_envs, constructor kwargs)``.

    Keys: ``n_timesteps``, ``policy`` (required), ``n_envs`` (default 1), ``noise_type``
    (``normal`` or ``ornstein-uhlenbeck``) with ``noise_std`` (off-policy only), and any SB3
    constructor parameter; ``policy_kwargs`` as a mapping of :data:`_POLICY_KWARGS`.

    :param n_actions: the action dimension (for the action noise).
    :raises ValueError: for an unknown algorithm, a missing or unknown key (naming it and the
        valid parameters), or a malformed value.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; choose from {sorted(ALGOS)}")
    cls = ALGOS[algo]
    valid = [p for p in inspect.signature(cls.__init__).parameters if p not in _SET_HERE]
    for key in config:
        if key not in valid and key not in _META_KEYS:
            raise ValueError(
                f"unknown config key {key!r} for {cls.__name__}; valid keys: "
                f"{list(_META_KEYS)} and the {cls.__name__} parameters {valid}"
            )
    for key in ("n_timesteps", "policy"):
        if key not in config:
            raise ValueError(f"config lacks the required key {key!r}")
    kwargs = {k: v for k, v in config.items() if k not in _META_KEYS}
    for key, value in kwargs.items():
        if isinstance(value, str) and re.fullmatch(r"[-+]?[\d.]+([eE][-+]?\d+)?", value):
            raise ValueError(f"config {key}={value!r} is a string; write it as a number")
    if "policy_kwargs" in kwargs:
        kwargs["policy_kwargs"] = _policy_kwargs(kwargs["policy_kwargs"])
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    n_envs = int(config.get("n_envs", 1))
    if "noise_type" in config:
        if algo == "ppo":
            raise ValueError("noise_type is for off-policy algorithms (sac, td3), not ppo")
        noises = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
        if config["noise_type"] not in noises:
            raise ValueError(f"noise_type {config['noise_type']!r} not in {sorted(noises)}")
        std = float(config.get("noise_std", 0.1))  # in SB3's [-1, 1]-rescaled action units
        kwargs["action_noise"] = noises[config["noise_type"]](
            np.zeros(n_actions), np.full(n_actions, std)
        )
    elif "noise_std" in config:
        raise ValueError("noise_std needs noise_type")
    n_timesteps = int(config["n_timesteps"])
    if n_timesteps <= 0 or n_envs <= 0:
        raise ValueError(f"n_timesteps and n_envs must be positive: {n_timesteps}, {n_envs}")
    return n_timesteps, str(config["policy"]), n_envs, kwargs


def _type_error(key: str, value: Any, default: Any) -> str | None:
    """Why ``value`` cannot stand where the SB3 default is ``default`` (None if it can).

    YAML gives numbers, strings, booleans and lists; the default's type says which a
    parameter takes (a float parameter takes an int, a string one such as ``ent_coef: auto``
    also takes a number). Parameters whose default is None are left to the constructor.
    """

    def number(x: Any) -> bool:
        return isinstance(x, int | float) and not isinstance(x, bool)

    if default is None or default is inspect.Parameter.empty:
        return None
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "a boolean"
    if isinstance(default, int):
        if key == "train_freq" and isinstance(value, list | tuple):  # [4, "step"]
            ok = len(value) == 2 and isinstance(value[0], int) and isinstance(value[1], str)
            return None if ok else "an integer or [integer, 'step' | 'episode']"
        return None if isinstance(value, int) and not isinstance(value, bool) else "an integer"
    if isinstance(default, float):
        return None if number(value) else "a number"
    if isinstance(default, str):
        return None if isinstance(value, str) or number(value) else "a string or a number"
    return None


def check_values(algo: str, env_id: str, config: Mapping[str, Any]) -> None:
    """Check an SB3 config's values before anything is written, so that ``batch_size: abc``
    fails when it is given, not when its cell starts training: each value against the type
    of the SB3 parameter's default, then the model is built on the natural env (which
    catches, e.g., an unknown ``ent_coef`` string).

    :param algo: ``"sac"``, ``"td3"`` or ``"ppo"``.
    :param env_id: the registered env the config is for.
    :param config: the config (see :func:`parse_config`).
    :raises ValueError: naming the key and the value.
    """
    _, policy, _, kwargs = parse_config(algo, config)
    params = inspect.signature(ALGOS[algo].__init__).parameters
    for key, value in kwargs.items():
        if key in params and (want := _type_error(key, value, params[key].default)):
            raise ValueError(f"{key}={value!r} must be {want}")
    from benchmarks.baselines import make_env

    env = make_env(env_id, "natural", 0)
    _, _, _, kwargs = parse_config(algo, config, n_actions=gym.spaces.flatdim(env.action_space))
    if "buffer_size" in kwargs:  # the buffer is not what is checked: keep the check cheap
        kwargs["buffer_size"] = 1
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ALGOS[algo](policy, env, **{"verbose": 0, "device": "cpu", **kwargs})
    except Exception as err:  # SB3 constructors fail in many ways on a bad value
        raise ValueError(f"{ALGOS[algo].__name__} rejects it: {type(err).__name__}: {err}") from err
    finally:
        env.close()
