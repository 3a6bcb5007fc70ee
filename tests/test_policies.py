"""SB3 policies as safetensors + JSON: same actions as SB3's zip, loaded without unpickling."""

import json
import pickle
import shutil

import numpy as np
import pytest
import torch

from benchmarks.baselines import ALGOS, make_env, train_sb3
from benchmarks.cells import Cell
from benchmarks.policies import SB3_ZIP, convert_cell, load_policy
from benchmarks.registry import ConfigError

PENDULUM = "pi_mdp/Pendulum-v0"
TINY = {
    "sac": {"n_timesteps": 150, "policy": "MlpPolicy", "learning_starts": 100,
            "batch_size": 16, "policy_kwargs": {"net_arch": [8, 8]}},
    "td3": {"n_timesteps": 150, "policy": "MlpPolicy", "learning_starts": 100,
            "batch_size": 16, "policy_kwargs": {"net_arch": [8, 8], "activation_fn": "tanh"}},
    "ppo": {"n_timesteps": 64, "policy": "MlpPolicy", "n_steps": 64, "batch_size": 32,
            "n_epochs": 1, "use_sde": True, "policy_kwargs": {"net_arch": [8, 8]}},
}  # fmt: skip
VARIANT = {"sac": "natural", "td3": "pi", "ppo": "dr"}


def states(variant, n=64):
    env = make_env(PENDULUM, variant, seed=3)
    obs = np.stack([env.reset(seed=i)[0] for i in range(n)])
    return obs + 0.5 * np.random.default_rng(0).standard_normal(obs.shape).astype(np.float32)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny run per algorithm (a second or two each)."""
    runs = {}
    for algo, config in TINY.items():
        folder = tmp_path_factory.mktemp(algo)
        train_sb3(algo, PENDULUM, VARIANT[algo], 0, config, folder)
        runs[algo] = folder
    return runs


@pytest.mark.parametrize("algo", sorted(TINY))
def test_policy_files_act_like_sb3s_zip_and_are_small(trained, algo):
    folder = trained[algo]
    original = ALGOS[algo].load(folder / SB3_ZIP, device="cpu")
    loaded = load_policy(folder)
    obs = states(VARIANT[algo])
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], original.predict(obs, deterministic=True)[0]
    )
    # only what predict uses: no critics, no optimisers
    assert (folder / "policy.safetensors").stat().st_size < (folder / SB3_ZIP).stat().st_size / 2


@pytest.mark.parametrize("algo", sorted(TINY))
def test_the_converter_gives_the_zips_actions(trained, algo, tmp_path):
    cell = tmp_path / "cell"
    cell.mkdir()
    shutil.copy(trained[algo] / SB3_ZIP, cell / "model.zip")  # a cell of the old layout
    shutil.copy(trained[algo] / "train.json", cell / "train.json")
    convert_cell(cell)
    assert not (cell / "model.zip").exists() and (cell / SB3_ZIP).exists()
    original = ALGOS[algo].load(cell / SB3_ZIP, device="cpu")
    obs = states(VARIANT[algo])
    np.testing.assert_array_equal(
        load_policy(cell).predict(obs, deterministic=True)[0],
        original.predict(obs, deterministic=True)[0],
    )
    assert json.loads((cell / "policy.json").read_text())["algo"] == algo


def test_loading_unpickles_nothing(trained, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("unpickled")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(torch, "load", refuse)
    for folder in trained.values():
        load_policy(folder)


def test_a_cell_with_only_a_pickle_or_a_truncated_policy_is_refused(trained, tmp_path):
    from benchmarks.cell_run import load_cell_policy

    cell = Cell("pendulum", "sac", "natural", 0)
    folder = tmp_path / cell.key
    folder.mkdir()
    shutil.copy(trained["sac"] / SB3_ZIP, folder / "model.zip")
    with pytest.raises(ConfigError, match=r"only SB3's model.zip, a pickle.*benchmarks.policies"):
        load_cell_policy(cell, folder)
    for name in ("policy.json", "policy.safetensors"):
        shutil.copy(trained["sac"] / name, folder / name)
    data = (folder / "policy.safetensors").read_bytes()
    (folder / "policy.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(ConfigError, match=r"policy.safetensors is not a sac policy"):
        load_cell_policy(cell, folder)
    with pytest.raises(ConfigError, match=r"is not a td3 policy.*not \('td3'"):
        load_cell_policy(Cell("pendulum", "td3", "natural", 0), folder)
