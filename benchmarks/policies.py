"""SB3 policies of the study as safetensors + JSON: what ``predict`` needs, no pickle.

SB3's own ``model.zip`` holds pickles (loading it runs code from the file), the critics and
the optimiser states. A study's SB3 cell keeps instead ``policy.safetensors`` (the weights
``predict`` uses: SAC's and TD3's actor, PPO's policy without its value head) and
``policy.json`` (the algorithm, the config that built the network, the env and its spaces),
and :func:`load_policy` rebuilds the network from the config and loads the weights without
unpickling anything. SB3's zip is still written beside them as ``sb3_model.zip``, for
resuming training (not committed; see docs/benchmarks.md).

Convert cells that hold only SB3's ``model.zip`` (trusted files only: it is unpickled)::

    python -m benchmarks.policies benchmarks/results/paper/cells/*-sac-*
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._io import write_bytes_atomic, write_json_atomic

__all__ = ["POLICY_FILE", "POLICY_META", "SB3_ZIP", "convert_cell", "load_policy", "save_policy"]

POLICY_FILE = "policy.safetensors"
POLICY_META = "policy.json"
#: SB3's own zip (pickles, critics, optimisers), for resuming training
SB3_ZIP = "sb3_model.zip"
_FORMAT = 1
# the parts of each policy that predict() does not use
_NOT_PREDICT = {
    "sac": ("critic.", "critic_target."),
    "td3": ("critic.", "critic_target.", "actor_target."),
    "ppo": ("mlp_extractor.value_net.", "value_net.", "vf_features_extractor."),
}


def _space(space: Any) -> dict[str, Any]:
    return {
        "shape": list(space.shape),
        "low": np.asarray(space.low).tolist(),
        "high": np.asarray(space.high).tolist(),
    }


def save_policy(
    model: Any, algo: str, env_id: str, variant: str, config: dict[str, Any], folder: Path
) -> None:
    """Write ``policy.safetensors`` and ``policy.json`` of a trained SB3 model (atomically).

    :param model: the SB3 model.
    :param algo: ``"sac"``, ``"td3"`` or ``"ppo"``.
    :param env_id: the registered env it was trained on.
    :param variant: ``natural``, ``pi`` or ``dr``.
    :param config: the config it was built from (see :func:`benchmarks.baselines.parse_config`).
    :param folder: the cell folder.
    """
    from safetensors.torch import save

    state = {
        k: v.detach().cpu().contiguous()
        for k, v in model.policy.state_dict().items()
        if not k.startswith(_NOT_PREDICT[algo])
    }
    meta = {
        "format": _FORMAT,
        "algo": algo,
        "env_id": env_id,
        "variant": variant,
        "config": json.loads(json.dumps(config, default=str)),
        "observation_space": _space(model.observation_space),
        "action_space": _space(model.action_space),
    }
    folder.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(folder / POLICY_FILE, save(state))
    write_json_atomic(folder / POLICY_META, meta)


def load_policy(folder: Path, env: Any | None = None) -> Any:
    """The SB3 model of ``policy.json`` with the weights of ``policy.safetensors``, on the CPU,
    for ``predict`` (its critics are untrained; never train it). Nothing is unpickled.

    :param folder: a cell folder holding the two files.
    :param env: an env with the cell's spaces (default: made from ``policy.json``).
    :raises FileNotFoundError: if either file is missing.
    :raises ValueError: if the weights do not fit the network the config builds.
    """
    import gymnasium as gym
    from safetensors.torch import load

    from benchmarks.baselines import ALGOS, make_env, parse_config

    meta = json.loads((folder / POLICY_META).read_text())
    if meta.get("format") != _FORMAT:
        raise ValueError(f"{folder / POLICY_META}: unknown format {meta.get('format')!r}")
    state = load((folder / POLICY_FILE).read_bytes())
    algo = meta["algo"]
    own_env = env is None
    env = make_env(meta["env_id"], meta["variant"], 0) if env is None else env
    try:
        for kind in ("observation_space", "action_space"):
            if _space(getattr(env, kind)) != meta[kind]:
                raise ValueError(f"its {kind} {meta[kind]} is not the env's {getattr(env, kind)}")
        n_actions = gym.spaces.flatdim(env.action_space)
        _, policy, _, kwargs = parse_config(algo, meta["config"], n_actions=n_actions)
        kwargs.pop("action_noise", None)
        if "buffer_size" in kwargs:  # no replay buffer is needed to act
            kwargs["buffer_size"] = 1
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = ALGOS[algo](policy, env, **{**kwargs, "verbose": 0, "device": "cpu"})
    finally:
        if own_env:
            env.close()
    result = model.policy.load_state_dict(state, strict=False)
    missing = [k for k in result.missing_keys if not k.startswith(_NOT_PREDICT[algo])]
    if missing or result.unexpected_keys:
        raise ValueError(
            f"{folder / POLICY_FILE} does not fit the {algo} network of its config: missing "
            f"{missing}, unexpected {result.unexpected_keys}"
        )
    model.policy.set_training_mode(False)
    return model


def convert_cell(folder: Path) -> None:
    """Write a cell's policy files from SB3's ``model.zip`` (unpickled: trusted files only),
    then rename the zip to ``sb3_model.zip``. A cell already converted is left alone.

    :param folder: an SB3 cell folder holding ``train.json`` and ``model.zip``.
    """
    from benchmarks.baselines import ALGOS

    if (folder / POLICY_META).exists() and not (folder / "model.zip").exists():
        return
    record = json.loads((folder / "train.json").read_text())
    algo = record["algo"]
    model = ALGOS[algo].load(folder / "model.zip", device="cpu")
    save_policy(model, algo, record["env_id"], record["variant"], record["config"], folder)
    (folder / "model.zip").replace(folder / SB3_ZIP)


def main(argv: list[str] | None = None) -> None:
    """``python -m benchmarks.policies CELL...``: convert SB3 cells to policy files."""
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.policies",
        description="Convert SB3 cells' model.zip (trusted files: they are unpickled) into "
        "policy.safetensors + policy.json.",
    )
    parser.add_argument("cells", nargs="+", type=Path, help="SB3 cell folders")
    for folder in parser.parse_args(argv).cells:
        convert_cell(folder)
        print(f"converted {folder}")


if __name__ == "__main__":
    main()
