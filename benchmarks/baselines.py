"""Model-free baselines of the generalisation study (docs/benchmarks.md): SB3 SAC, TD3 and PPO.

Variants: ``natural`` (the env as it is), ``pi`` (the same env behind
:class:`~pi_mdp.PiMDPWrapper`, same per-step reward) and ``dr`` (natural env whose context is
resampled at every reset over the evaluation grid's box: the strong baseline). Hyperparameters
live in ``benchmarks/configs/{algo}_{system}.yaml``; see
:func:`benchmarks.sb3_config.parse_config` for the keys.
"""

from __future__ import annotations

import inspect
import io
import json
import math
import time
import warnings
from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import pi_mdp  # noqa: F401  (registers the envs)
from benchmarks._io import command_line, machine, write_bytes_atomic, write_json_atomic
from benchmarks.grids import GRID_BOX
from benchmarks.policies import SB3_ZIP, load_policy, save_policy
from benchmarks.registry import POLE_KEYS, SB3_VARIANTS
from benchmarks.sb3_config import ALGOS, check_values, load_config, parse_config
from pi_mdp import PiMDPWrapper

__all__ = [
    "ALGOS",
    "VARIANTS",
    "ContextRandomization",
    "check_values",
    "default_dr_box",
    "load_config",
    "load_sb3",
    "make_env",
    "parse_config",
    "train_sb3",
]

VARIANTS = SB3_VARIANTS


def default_dr_box(env: gym.Env[Any, Any]) -> dict[str, tuple[float, float]]:
    """The evaluation grid's box: pole mass and length times [0.5, 1.5] of their nominal values.

    :param env: the (possibly wrapped) contextual env made from a registered id.
    """
    inner = env.unwrapped
    names = POLE_KEYS.get(inner.spec.id if inner.spec else "")
    if names is None:
        raise ValueError(f"no default context box for {inner}; pass dr_box explicitly")
    lo, hi = GRID_BOX
    nominal: dict[str, float] = getattr(inner, "nominal_context")  # noqa: B009
    return {n: (lo * nominal[n], hi * nominal[n]) for n in names}


class ContextRandomization(gym.Wrapper[Any, Any, Any, Any]):
    """Domain randomisation: a new context at every reset, uniform over a box.

    Uniform (not log-uniform) because the evaluation grid is evenly spaced in the multipliers
    and the controllable area weighs the box uniformly: training and evaluation measures match.
    Draws come from the wrapper's own generator, seeded at ``reset(seed=s)`` from a child of
    ``SeedSequence(s)`` (independent of the inner env's start-state stream). A context given in
    ``reset(options={"context": ...})`` overrides the draw for the names it holds.

    :param env: a contextual env (accepts ``reset(options={"context": {...}})``).
    :param box: name -> (low, high) in natural units; default :func:`default_dr_box`.
    :raises ValueError: for names the env has no context for, or invalid ranges.
    """

    def __init__(
        self, env: gym.Env[Any, Any], box: Mapping[str, tuple[float, float]] | None = None
    ) -> None:
        super().__init__(env)
        inner = env.unwrapped
        valid: dict[str, tuple[float, float]] = dict(getattr(inner, "context_range", {}))
        box = default_dr_box(env) if box is None else box
        self.box: dict[str, tuple[float, float]] = {}
        for name, bounds in box.items():
            if name not in valid:
                raise ValueError(f"unknown context name {name!r}; valid names: {sorted(valid)}")
            low, high = (float(b) for b in bounds)
            vmin, vmax = valid[name]
            if not (math.isfinite(low) and math.isfinite(high) and vmin <= low <= high <= vmax):
                raise ValueError(
                    f"bad range for {name!r}: [{low}, {high}] must be finite, "
                    f"ordered and inside [{vmin}, {vmax}]"
                )
            self.box[name] = (low, high)
        self.context_rng = np.random.default_rng()
        self.context: dict[str, float] = {}

    def sample_context(self) -> dict[str, float]:
        """Draw one context from :attr:`box` with :attr:`context_rng`."""
        return {n: float(self.context_rng.uniform(lo, hi)) for n, (lo, hi) in self.box.items()}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Draw a context and reset the inner env with it."""
        if seed is not None:
            self.context_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        options = dict(options or {})
        self.context = {**self.sample_context(), **(options.get("context") or {})}
        options["context"] = self.context
        return self.env.reset(seed=seed, options=options)


def make_env(
    env_id: str,
    variant: str,
    seed: int,
    dr_box: dict[str, tuple[float, float]] | None = None,
    monitor_file: str | Path | None = None,
) -> gym.Env[Any, Any]:
    """``gym.make(env_id)`` for a variant, inside SB3's :class:`Monitor`, seeded.

    :param env_id: a registered id, e.g. ``"pi_mdp/Pendulum-v0"``.
    :param variant: ``"natural"``, ``"pi"`` (``Monitor(PiMDPWrapper(env))``; its action box is
        fixed at the nominal context) or ``"dr"`` (``Monitor(ContextRandomization(env))``).
    :param seed: seeds the env's first reset and its action space.
    :param dr_box: the ``dr`` context box (name -> (low, high)); default the evaluation box.
    :param monitor_file: where the Monitor writes its CSV (``<file>.monitor.csv``), or None.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose from {VARIANTS}")
    if dr_box is not None and variant != "dr":
        raise ValueError(f"dr_box is only used by the 'dr' variant, not {variant!r}")
    env: gym.Env[Any, Any] = gym.make(env_id)
    if variant == "pi":
        env = PiMDPWrapper(env)
    elif variant == "dr":
        env = ContextRandomization(env, dr_box)
    env = Monitor(env, filename=None if monitor_file is None else str(monitor_file))
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def train_sb3(
    algo: str,
    env_id: str,
    variant: str,
    seed: int,
    config: dict[str, Any],
    folder: Path,
    progress_bar: bool = False,
    dr_box: dict[str, tuple[float, float]] | None = None,
) -> BaseAlgorithm:
    """Train one baseline; write ``policy.safetensors`` and ``policy.json`` (what evaluation
    loads), SB3's ``sb3_model.zip`` (to resume training), ``tb/``, ``monitor_*.monitor.csv`` and
    ``train.json`` (last, atomically: its presence marks a finished run) into ``folder``.

    :param algo: ``"sac"``, ``"td3"`` or ``"ppo"``. :param env_id: a registered env id.
    :param variant: one of :data:`VARIANTS`. :param seed: model seed; env ``i`` gets ``seed + i``.
    :param config: hyperparameters (see :func:`parse_config`), checked before anything runs.
    :param folder: the run folder (created). :param progress_bar: show SB3's progress bar.
    :param dr_box: the context box of the ``dr`` variant (default: the evaluation box).
    """
    n_timesteps, policy, n_envs, kwargs = parse_config(algo, config)
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose from {VARIANTS}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # One thread: with torch's default (one per core) a run beside another busy process
    # oversubscribes the cores and its small matrix products slow down ~40x.
    torch.set_num_threads(1)
    make = partial(make_env, env_id, variant)
    venv = DummyVecEnv(
        [partial(make, seed + i, dr_box, folder / f"monitor_{i}") for i in range(n_envs)]
    )
    _, _, _, kwargs = parse_config(algo, config, n_actions=gym.spaces.flatdim(venv.action_space))
    kwargs = {"verbose": 0, "device": "cpu", **kwargs}
    if algo == "ppo":
        rollout = int(kwargs.get("n_steps", inspect.signature(PPO).parameters["n_steps"].default))
        rollout *= n_envs
        if n_timesteps % rollout:
            done = math.ceil(n_timesteps / rollout) * rollout
            warnings.warn(
                f"PPO collects whole rollouts of n_steps x n_envs = {rollout} steps: "
                f"n_timesteps={n_timesteps} trains {done} steps (train.json records "
                "timesteps_done)",
                stacklevel=2,
            )
    model = ALGOS[algo](policy, venv, seed=seed, tensorboard_log=str(folder / "tb"), **kwargs)
    start = time.perf_counter()
    model.learn(n_timesteps, tb_log_name=algo, progress_bar=progress_bar)
    wall = time.perf_counter() - start
    # the policy as safetensors + JSON (evaluation never unpickles), and SB3's own zip beside
    # it for resuming training (pickles: not committed)
    save_policy(model, algo, env_id, variant, config, folder)
    buffer = io.BytesIO()
    model.save(buffer)
    write_bytes_atomic(folder / SB3_ZIP, buffer.getvalue())
    rewards = [ep["r"] for ep in model.ep_info_buffer or []]
    n_episodes = sum(len(e.get_episode_rewards()) for e in venv.envs if isinstance(e, Monitor))
    box = venv.envs[0].get_wrapper_attr("box") if variant == "dr" else None
    venv.close()
    write_json_atomic(
        folder / "train.json",
        {
            "command": command_line(),
            "machine": machine(),
            "algo": algo,
            "env_id": env_id,
            "variant": variant,
            "seed": seed,
            "config": json.loads(json.dumps(config, default=str)),
            "n_envs": n_envs,
            "dr_box": box,
            "n_timesteps": n_timesteps,
            "timesteps_done": int(model.num_timesteps),
            "wall_seconds": wall,
            "n_episodes": n_episodes,
            "final_mean_return": float(np.mean(rewards)) if rewards else None,
            "final_mean_return_episodes": len(rewards),
        },
    )
    return model


def load_sb3(algo: str, folder: Path, env: gym.Env[Any, Any] | None = None) -> BaseAlgorithm:
    """Load a run's policy for evaluation, on the CPU, from ``policy.safetensors`` and
    ``policy.json`` (nothing is unpickled; see :mod:`benchmarks.policies`).

    :param algo: the algorithm the run must be of.
    :param folder: the run folder.
    :param env: an env with the run's spaces (default: made from ``policy.json``).
    :raises ValueError: if the run is of another algorithm or its files do not fit.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; choose from {sorted(ALGOS)}")
    model = load_policy(Path(folder), env)
    if not isinstance(model, ALGOS[algo]):
        raise ValueError(f"{folder} holds a {type(model).__name__} policy, not {algo}")
    return model
