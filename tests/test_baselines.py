"""Tests of benchmarks.baselines: envs per variant, context randomisation, tiny SB3 runs."""

import json
import warnings

import numpy as np
import pytest
import torch
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.monitor import Monitor, load_results

from benchmarks.baselines import (
    ALGOS,
    ContextRandomization,
    load_config,
    load_sb3,
    make_env,
    parse_config,
    train_sb3,
)
from benchmarks.registry import SYSTEMS
from pi_mdp import PiMDPWrapper

PENDULUM, CARTPOLE = "pi_mdp/Pendulum-v0", "pi_mdp/CartpoleSwingup-v0"
BOXES = {
    PENDULUM: {"m": (0.5, 1.5), "l": (0.5, 1.5)},
    CARTPOLE: {"pole_mass": (0.05, 0.15), "pole_length": (0.5, 1.5)},
}


@pytest.mark.parametrize("env_id", [PENDULUM, CARTPOLE])
@pytest.mark.parametrize("variant", ["natural", "pi", "dr"])
def test_make_env_spaces_and_check_env(env_id, variant):
    env = make_env(env_id, variant, seed=0)
    assert isinstance(env, Monitor)
    n_obs = 3 if env_id == PENDULUM else 5
    assert env.observation_space.shape == (n_obs,)
    assert env.action_space.shape == (1,)
    natural_high = 2.0 if env_id == PENDULUM else 10.0
    if variant == "pi":
        assert isinstance(env.env, PiMDPWrapper)
        # torque / (m g l) at m = l = 1, g = 10; force / (pole_mass g) at 0.1 kg, 9.81 m/s²
        scale = 1 / 10.0 if env_id == PENDULUM else 1 / (0.1 * 9.81)
        np.testing.assert_allclose(env.action_space.high, [natural_high * scale], rtol=1e-6)
        np.testing.assert_allclose(env.action_space.low, [-natural_high * scale], rtol=1e-6)
    else:
        np.testing.assert_allclose(env.action_space.high, [natural_high])
    if variant == "dr":
        assert isinstance(env.env, ContextRandomization)
        assert env.env.box.keys() == BOXES[env_id].keys()
        for name, bounds in BOXES[env_id].items():
            np.testing.assert_allclose(env.env.box[name], bounds, rtol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.env, warn=False)
        check_env(env, warn=False)


def test_make_env_rejects_bad_variant():
    with pytest.raises(ValueError, match="bogus"):
        make_env(PENDULUM, "bogus", 0)


@pytest.mark.parametrize("env_id", [PENDULUM, CARTPOLE])
def test_context_randomization(env_id):
    env = make_env(env_id, "dr", seed=0)
    box = BOXES[env_id]

    def contexts(seed, n=6):
        out = []
        for i in range(n):
            _, info = env.reset(seed=seed if i == 0 else None)
            assert info["context"] == {**info["context"], **env.env.context}  # applied inside
            out.append(tuple(info["context"][k] for k in box))
        return np.array(out)

    a, b, c = contexts(3), contexts(3), contexts(4)
    np.testing.assert_array_equal(a, b)  # reproducible under a seed
    assert not np.array_equal(a, c)
    assert len({tuple(r) for r in a}) == len(a)  # a fresh context at every reset
    lows, highs = np.array([v[0] for v in box.values()]), np.array([v[1] for v in box.values()])
    assert np.all(a >= lows) and np.all(a <= highs)
    # the physics sees it: other context variables stay nominal
    inner = env.unwrapped
    for name in set(inner.nominal_context) - set(box):
        assert inner.get_context()[name] == inner.nominal_context[name]
    # an explicit context overrides the draw
    _, info = env.reset(options={"context": {list(box)[1]: box[list(box)[1]][0]}})
    assert info["context"][list(box)[1]] == box[list(box)[1]][0]


def test_context_randomization_validation():
    with pytest.raises(ValueError, match="mass_of_moon"):
        make_env(PENDULUM, "dr", 0, dr_box={"mass_of_moon": (1.0, 2.0)})
    with pytest.raises(ValueError, match="'l'"):
        make_env(PENDULUM, "dr", 0, dr_box={"l": (2.0, 1.0)})
    with pytest.raises(ValueError, match="'m'"):
        make_env(PENDULUM, "dr", 0, dr_box={"m": (-1.0, 1.0)})
    with pytest.raises(ValueError, match="dr_box"):
        make_env(PENDULUM, "natural", 0, dr_box={"m": (1.0, 2.0)})


@pytest.mark.parametrize("algo", sorted(ALGOS))
@pytest.mark.parametrize("system", sorted(SYSTEMS))
def test_shipped_configs_parse(algo, system):
    n_timesteps, policy, n_envs, kwargs = parse_config(algo, load_config(algo, system))
    assert n_timesteps >= 10_000 and policy == "MlpPolicy" and n_envs >= 1
    assert all(
        not isinstance(v, str) or k in ("ent_coef", "target_entropy") for k, v in kwargs.items()
    )
    assert isinstance(kwargs.get("learning_rate", 1e-3), float)


TINY = {
    "sac": {
        "n_timesteps": 300,
        "policy": "MlpPolicy",
        "learning_starts": 100,
        "batch_size": 32,
        "policy_kwargs": {"net_arch": [16, 16]},
    },
    "td3": {
        "n_timesteps": 300,
        "policy": "MlpPolicy",
        "learning_starts": 100,
        "batch_size": 32,
        "noise_type": "normal",
        "noise_std": 0.1,
        "policy_kwargs": {"net_arch": [16, 16], "activation_fn": "tanh"},
    },
    "ppo": {
        "n_timesteps": 400,  # 4 rollouts of 2 x 64 steps = 512: one 200-step episode per env
        "policy": "MlpPolicy",
        "n_envs": 2,
        "n_steps": 64,
        "batch_size": 64,
        "n_epochs": 2,
        "use_sde": True,
        "policy_kwargs": {"net_arch": [16, 16], "log_std_init": -1.0},
    },
}


@pytest.mark.parametrize(
    ("algo", "env_id", "variant"),
    [
        ("sac", PENDULUM, "natural"),
        ("td3", PENDULUM, "pi"),
        ("ppo", PENDULUM, "dr"),
        ("sac", CARTPOLE, "dr"),
    ],
)
def test_train_and_load(tmp_path, algo, env_id, variant):
    folder = tmp_path / "run"
    torch.set_num_threads(2)  # the run must go to one thread whatever the caller set
    try:
        if algo == "ppo":  # 400 steps are not whole rollouts of 2 x 64
            with pytest.warns(UserWarning, match="n_timesteps=400 trains 512 steps"):
                model = train_sb3(algo, env_id, variant, 0, TINY[algo], folder)
        else:
            model = train_sb3(algo, env_id, variant, 0, TINY[algo], folder)
    finally:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
    assert threads == 1
    # the policy as safetensors + JSON for evaluation, SB3's zip beside it for resuming
    assert (folder / "policy.safetensors").is_file() and (folder / "policy.json").is_file()
    assert (folder / "sb3_model.zip").is_file() and not (folder / "model.zip").exists()
    assert any((folder / "tb").rglob("events.out.tfevents.*"))
    n_envs = TINY[algo].get("n_envs", 1)
    assert sorted(p.name for p in folder.glob("*.monitor.csv")) == [
        f"monitor_{i}.monitor.csv" for i in range(n_envs)
    ]
    record = json.loads((folder / "train.json").read_text())
    assert record["algo"] == algo and record["variant"] == variant and record["seed"] == 0
    assert record["env_id"] == env_id and record["config"] == TINY[algo]
    assert (record["dr_box"] is None) == (variant != "dr")
    n = TINY[algo]["n_timesteps"]
    assert record["n_timesteps"] == n and record["timesteps_done"] >= n
    if algo == "ppo":
        assert record["timesteps_done"] == 512
    # each env finishes exactly one 200-step episode: the record's mean return is the mean of
    # the Monitor files' episodes (SB3's ep_info_buffer holds the same rounded rewards)
    episodes = load_results(str(folder))
    assert record["n_episodes"] == len(episodes) == n_envs
    assert record["final_mean_return"] == pytest.approx(episodes["r"].mean(), rel=1e-12)
    assert record["final_mean_return_episodes"] == n_envs and record["wall_seconds"] > 0
    assert record["machine"]["torch_threads"] == 1 and record["command"]
    assert not list(folder.glob(".*"))  # no temporary files left behind
    loaded = load_sb3(algo, folder)
    env = make_env(env_id, variant, seed=5)
    obs = np.stack([env.reset(seed=i)[0] for i in range(8)])
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    assert env.action_space.contains(a2[0].astype(np.float32))


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_unknown_config_key_rejected_before_training(tmp_path, algo):
    folder = tmp_path / "never"
    config = {**TINY[algo], "learning_ratee": 1e-3}
    with pytest.raises(ValueError, match="learning_ratee") as info:
        train_sb3(algo, PENDULUM, "natural", 0, config, folder)
    assert "'learning_rate'," in str(info.value)  # lists the valid parameters
    assert not folder.exists()


@pytest.mark.parametrize(
    "bad",
    [
        {"policy_kwargs": "dict(net_arch=[64, 64])"},
        {"policy_kwargs": {"net_arch": [64, 64], "features_extractor_class": "os.system"}},
        {"policy_kwargs": {"activation_fn": "__import__"}},
        {"learning_rate": "1e-3"},
        {"noise_std": 0.1},
        {"env": "CartPole-v1"},
    ],
)
def test_bad_config_values(bad):
    with pytest.raises(ValueError):
        parse_config("sac", {"n_timesteps": 10, "policy": "MlpPolicy", **bad})
    with pytest.raises(ValueError, match="noise_type"):
        parse_config("ppo", {"n_timesteps": 10, "policy": "MlpPolicy", "noise_type": "normal"})
    with pytest.raises(ValueError, match="n_timesteps"):
        parse_config("sac", {"policy": "MlpPolicy"})
