"""Per-episode checkpoints of a PILCO training run (:func:`benchmarks.train.train_pilco`).

A run stopped between two episodes (a session that ends, a crash, Ctrl-C) goes on from its
last finished episode when it is started again, and ends exactly as the uninterrupted run
would: the checkpoint holds the model (data, GP, policy, its own random streams) and every
other random stream the run draws from (the env's resets, numpy's and torch's global ones).

A checkpoint is resumed only by the run that wrote it: the same env, variant, seed, config,
context and commit of the code. Anything else is refused by name, since PILCO runs change with
any change of the code, and a run that mixed two revisions would be reproducible at neither.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from benchmarks._io import git_revision, write_json_atomic

if TYPE_CHECKING:
    from pi_pilco import PiPILCO

__all__ = ["CHECKPOINT", "CheckpointMismatchError", "load_checkpoint", "save_checkpoint"]

#: the checkpoint's folder inside the run folder
CHECKPOINT = "checkpoint"
STATE = "state.json"
MODEL = "model.zip"


class CheckpointMismatchError(ValueError):
    """A checkpoint written by another run (config, seed, code revision) than this one."""


def run_identity(
    env_id: str, variant: str, seed: int, cfg: dict[str, Any], context: dict[str, float] | None
) -> dict[str, Any]:
    """What a run must share with the one that wrote a checkpoint to resume it."""
    return {
        "env_id": env_id,
        "variant": variant,
        "seed": seed,
        "config": json.loads(json.dumps(cfg)),  # as it reads back from JSON
        "context": context,
        # the commit, not whether the work tree had changes: a study's own result files
        # change the tree while it runs
        "git": git_revision().removesuffix("+dirty"),
    }


def _differences(there: Any, here: Any, name: str = "") -> list[tuple[str, Any, Any]]:
    """The dotted names (``config.model.horizon``) whose values differ, with both values."""
    if isinstance(there, dict) and isinstance(here, dict):
        return [
            diff
            for key in sorted(set(there) | set(here))
            for diff in _differences(there.get(key), here.get(key), f"{name}{key}.")
        ]
    return [] if there == here else [(name.rstrip("."), there, here)]


def _env_generator(model: PiPILCO) -> np.random.Generator:
    """The generator of the (single) env the model trains on, the one its resets draw from."""
    vec_env = cast(Any, model.env)
    return cast(np.random.Generator, vec_env.envs[0].unwrapped.np_random)


def _global_streams() -> dict[str, Any]:
    import torch

    state = cast(dict[str, Any], np.random.get_state(legacy=False))
    numpy_state = {**state, "state": {**state["state"], "key": state["state"]["key"].tolist()}}
    return {"numpy": numpy_state, "torch": torch.get_rng_state().tolist()}


def save_checkpoint(
    folder: Path, model: PiPILCO, identity: dict[str, Any], progress: dict[str, Any]
) -> None:
    """Write the checkpoint of ``model`` after a finished episode.

    :param folder: the run folder (the checkpoint goes to ``folder/checkpoint``).
    :param model: the model, between two episodes.
    :param identity: :func:`run_identity` of the run.
    :param progress: the trainer's own state (its episode rows, wall seconds so far).
    """
    target = folder / CHECKPOINT
    model.save(target / MODEL)
    state = {
        "identity": identity,
        "n_episodes": model.n_episodes,
        "num_timesteps": model.num_timesteps,
        "env_rng": _env_generator(model).bit_generator.state,
        "global_rng": _global_streams(),
        "progress": progress,
    }
    # written after the model: a state file always names a model that is on disk
    write_json_atomic(target / STATE, state)


def load_checkpoint(
    folder: Path, identity: dict[str, Any], env: Any, tensorboard_log: str | None = None
) -> tuple[PiPILCO, dict[str, Any]] | None:
    """The model and trainer state of ``folder``'s checkpoint, ready for the next episode.

    :param folder: the run folder.
    :param identity: :func:`run_identity` of the run that wants to resume.
    :param env: the env to attach (built as the run builds it).
    :param tensorboard_log: TensorBoard folder of the resumed run.
    :return: ``(model, progress)``, or None when there is no complete checkpoint.
    :raises CheckpointMismatchError: the checkpoint is another run's; the message names the
        fields that differ and the folder to delete to start afresh.
    """
    import torch

    from pi_pilco import PiPILCO

    target = folder / CHECKPOINT
    state_path = target / STATE
    if not state_path.exists() or not (target / MODEL).exists():
        return None
    state = json.loads(state_path.read_text())
    differ = _differences(state["identity"], identity)
    if differ:
        details = "; ".join(f"{k}: {there!r} there, {here!r} here" for k, there, here in differ)
        raise CheckpointMismatchError(
            f"{target} was written by another run ({details}). Delete that folder to train "
            "this cell afresh, or run it at the code and settings it was written with."
        )
    model = PiPILCO.load(target / MODEL, env=env)
    if model.n_episodes != state["n_episodes"] or model.num_timesteps != state["num_timesteps"]:
        # a crash between the two writes: the model is one episode ahead of the state
        print(f"{target}: model and state disagree; the checkpoint is discarded", flush=True)
        shutil.rmtree(target)
        return None
    model.tensorboard_log = tensorboard_log
    # learn() resets the env when it has no last observation; do that reset here, so that
    # the env's stream can be set to where the interrupted run left it
    model._last_obs = cast(Any, model.env).reset()
    _env_generator(model).bit_generator.state = state["env_rng"]
    streams = state["global_rng"]
    numpy_state = streams["numpy"]
    key = np.asarray(numpy_state["state"]["key"], dtype=np.uint32)
    np.random.set_state({**numpy_state, "state": {**numpy_state["state"], "key": key}})
    torch.set_rng_state(torch.tensor(streams["torch"], dtype=torch.uint8))
    return model, state["progress"]


def remove_checkpoint(folder: Path) -> None:
    """Delete ``folder``'s checkpoint (once the run's own files are written)."""
    shutil.rmtree(folder / CHECKPOINT, ignore_errors=True)
