"""SB3 contract tests for PiPILCO, in the shape of sb3-contrib's, plus its faults."""

import dataclasses
import inspect
import json
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy

import pi_mdp
from pi_pilco import ModelFileError, PILCOSettings, PiPILCO
from pi_pilco.moments import saturating_cost

FAST = dict(
    horizon=5, action_repeat=2, policy_iterations=3, gp_iterations=5, initial_state_samples=20
)
STEPS = 30  # 1 random + 2 learned episodes of 10 env steps


def pendulum(pi: bool = True):
    env = gym.make("pi_mdp/Pendulum-v0")
    return pi_mdp.PiMDPWrapper(env) if pi else env


def small_model(env, seed=0, policy="RBFPolicy", **kwargs):
    return PiPILCO(
        policy,
        env,
        seed=seed,
        policy_kwargs={"n_basis": 5} if policy == "RBFPolicy" else None,
        **{**FAST, **kwargs},
    )


@pytest.mark.parametrize("pi", [True, False])
@pytest.mark.parametrize("policy", ["RBFPolicy", "LinearPolicy", "RBFLinearPolicy"])
def test_run(pi, policy):
    model = small_model(pendulum(pi), policy=policy)
    assert model.learn(STEPS) is model
    assert model.num_timesteps == STEPS
    assert len(model.inputs) == 15 and model.inputs.shape[1] == 4
    assert [h["episodes"] for h in model.history] == [1, 2, 3]
    assert "predicted_return" in model.history[-1]
    action, state = model.predict(np.array([-1.0, 0.0, 0.0], dtype=np.float32))
    assert action.shape == (1,) and state is None
    assert model.action_space.contains(action.astype(np.float32))


def test_exploring_cost_is_mean_plus_b_std_of_the_cost():
    env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0", context={"m": 2.0, "l": 0.5}))
    cost = small_model(env).cost
    g = torch.Generator().manual_seed(3)
    m = torch.tensor([0.8, 0.3, 0.5], dtype=torch.float64)  # near upright: c is uncertain
    a = torch.randn(3, 3, dtype=torch.float64, generator=g)
    S = 0.1 * a @ a.T
    # Monte Carlo in natural units, the cost's own: x = Φ_Π⁻¹(Π sample)
    eps = torch.randn(200_000, 3, dtype=torch.float64, generator=g)
    x = (m + eps @ torch.linalg.cholesky(S).T) * cost.to_natural
    d = x - cost.target
    c = 1 - torch.exp(-0.5 * ((d @ cost.weight) * d).sum(-1))
    for b in (-0.2, 0.5):
        expected = c.mean() + b * c.std()
        assert float(cost.exploring_cost(m, S, b)) == pytest.approx(float(expected), abs=3e-3)
    assert c.std() > 0.05  # the std term is not negligible here


def test_cost_exploration_changes_the_objective_not_the_predictions():
    plain = small_model(pendulum()).learn(STEPS)
    means, covs, costs = plain.predict_trajectory()
    torch.testing.assert_close(plain.predict_trajectory(exploration=True)[2], costs, rtol=0, atol=0)
    plain.cost_exploration = -0.2
    torch.testing.assert_close(plain.predict_trajectory()[2], costs, rtol=0, atol=0)
    exploring = plain.predict_trajectory(exploration=True)[2]
    # each step's objective is E[c] - 0.2 std[c] of the state it reaches
    expected = torch.stack(
        [plain.cost.exploring_cost(m, S, -0.2) for m, S in zip(means[1:], covs[1:], strict=True)]
    )
    torch.testing.assert_close(exploring, expected)
    assert torch.all(exploring < costs)


@pytest.mark.parametrize("hold", [1, 3])
def test_random_actions_are_held_for_random_action_hold_steps(hold):
    model = small_model(pendulum(False), random_action_hold=hold)
    model.learn(10)  # the random episode only: 5 model steps of 2 env steps
    actions = model.inputs[:, -1]
    assert len(actions) == 5
    # a new uniform draw starts every `hold` model steps, none in between
    changes = np.flatnonzero(np.diff(actions)) + 1
    assert changes.tolist() == list(range(hold, 5, hold))
    assert np.all(np.abs(actions) <= model.action_space.high)


def test_cost_is_taken_in_natural_units_on_a_pi_env():
    env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0", context={"m": 2.0, "l": 0.5}))
    model = small_model(env)
    transform, ctx = env.transform, env.context
    m_pi = torch.tensor([-0.9, 0.1, 0.3], dtype=torch.float64)
    a = torch.randn(3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    S_pi = 0.01 * a @ a.T
    k = torch.as_tensor(transform.observation_scale(ctx))
    natural_mean = transform.observation_from_pi(m_pi, ctx)
    expected = saturating_cost(
        natural_mean,
        S_pi / torch.outer(k, k),
        torch.tensor(env.unwrapped.reward_target),
        torch.tensor(env.unwrapped.reward_weight),
    )
    torch.testing.assert_close(model.cost.expected_cost(m_pi, S_pi), expected)
    assert model.cost.transform is transform


def test_deterministic():
    runs = []
    for _ in range(2):
        model = small_model(pendulum(), seed=3).learn(STEPS)
        runs.append(
            (
                model.history,
                [p.detach().clone() for p in model.policy.parameters()],
                model.inputs.copy(),
            )
        )

    def untimed(history):
        return [{k: v for k, v in h.items() if not k.endswith("seconds")} for h in history]

    assert untimed(runs[0][0]) == untimed(runs[1][0])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])
    for a, b in zip(runs[0][1], runs[1][1], strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    other = small_model(pendulum(), seed=4).learn(STEPS)
    assert not np.array_equal(other.inputs, runs[0][2])


def test_save_load(tmp_path):
    env = pendulum()
    model = small_model(env).learn(STEPS)
    obs = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32)
    actions, _ = model.predict(obs)
    model.save(tmp_path / "model")
    assert (tmp_path / "model.zip").exists()
    for loaded in (PiPILCO.load(tmp_path / "model.zip"), PiPILCO.load(tmp_path / "model", env=env)):
        np.testing.assert_array_equal(loaded.predict(obs)[0], actions)
        np.testing.assert_array_equal(loaded.inputs, model.inputs)
        assert loaded.num_timesteps == STEPS and loaded.horizon == FAST["horizon"]
    # training continues after a load
    loaded = PiPILCO.load(tmp_path / "model.zip", env=env)
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded.num_timesteps == STEPS + 10 and len(loaded.inputs) == 20


def test_training_after_a_load_goes_on_from_the_saved_policy_and_streams(tmp_path, monkeypatch):
    # the same run, whole or interrupted by save/load, is the same run
    whole = small_model(pendulum()).learn(STEPS)
    whole.learn(10, reset_num_timesteps=False)
    first = small_model(pendulum()).learn(STEPS)
    first.save(tmp_path / "m.zip")
    loaded = PiPILCO.load(tmp_path / "m.zip", env=pendulum())
    assert loaded._policy_initialised
    seen = {}
    optimise = PiPILCO._optimise_policy

    def spy(self):  # the policy that goes into the next optimisation is the saved one
        seen.setdefault("params", [p.detach().clone() for p in self.policy.parameters()])
        return optimise(self)

    monkeypatch.setattr(PiPILCO, "_optimise_policy", spy)
    loaded.learn(10, reset_num_timesteps=False)
    for before, after in zip(first.policy.parameters(), seen["params"], strict=True):
        torch.testing.assert_close(after, before.detach(), rtol=0, atol=0)
    np.testing.assert_array_equal(loaded.inputs[:15], whole.inputs[:15])
    obs = np.random.default_rng(1).normal(size=(10, 3)).astype(np.float32)
    np.testing.assert_allclose(loaded.predict(obs)[0], whole.predict(obs)[0], atol=1e-6)


def test_unseeded_models_draw_their_own_random_streams():
    a, b = (PiPILCO("RBFPolicy", pendulum(), **FAST) for _ in range(2))
    assert a._np_rng.uniform() != b._np_rng.uniform()


def test_a_pi_model_loads_onto_a_pi_env_built_at_another_context(tmp_path):
    model = small_model(pendulum()).learn(STEPS)
    model.save(tmp_path / "m.zip")
    short = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0", context={"l": 0.5}))
    assert short.action_space != model.action_space  # the Π box depends on the context
    loaded = PiPILCO.load(tmp_path / "m.zip", env=short)
    assert loaded.action_space == model.action_space  # the policy keeps its own limit
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    loaded.set_env(short)
    # a re-save without an env keeps what the model is for
    again = PiPILCO.load(tmp_path / "m.zip")
    again.save(tmp_path / "again.zip")
    PiPILCO.load(tmp_path / "again.zip", env=short)
    with pytest.raises(ValueError, match=r"this env is natural: wrap it in pi_mdp\.PiMDPWrapper"):
        again.set_env(pendulum(pi=False))
    natural = PiPILCO.load(small_save(tmp_path, pi=False))
    with pytest.raises(ValueError, match=r"natural env \(no Π units\)"):
        natural.set_env(short)


def small_save(tmp_path, pi: bool) -> str:
    path = str(tmp_path / f"small-{pi}.zip")
    small_model(pendulum(pi)).learn(STEPS).save(path)
    return path


def test_load_refuses_env_with_other_units(tmp_path):
    model = small_model(pendulum(pi=True)).learn(STEPS)
    model.save(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="Π units"):
        PiPILCO.load(tmp_path / "m.zip", env=pendulum(pi=False))
    cart = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/CartpoleSwingup-v0"))
    with pytest.raises(ValueError, match="Π units"):
        PiPILCO.load(tmp_path / "m.zip", env=cart)


def test_load_faulty_files(tmp_path):
    model = small_model(pendulum()).learn(STEPS)
    good = tmp_path / "good.zip"
    model.save(good)
    data = good.read_bytes()
    (tmp_path / "trunc.zip").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="truncated"):
        PiPILCO.load(tmp_path / "trunc.zip")
    (tmp_path / "noise.zip").write_bytes(b"not a zip at all")
    with pytest.raises(ModelFileError):
        PiPILCO.load(tmp_path / "noise.zip")
    with zipfile.ZipFile(good) as zf:
        settings = zf.read("pi_pilco.json")
    with zipfile.ZipFile(tmp_path / "bad_tensors.zip", "w") as zf:
        zf.writestr("pi_pilco.json", settings)
        zf.writestr("tensors.safetensors", b"\x00" * 64)
    with pytest.raises(ModelFileError, match="corrupted"):
        PiPILCO.load(tmp_path / "bad_tensors.zip")
    with zipfile.ZipFile(tmp_path / "foreign.zip", "w") as zf:
        zf.writestr("pi_pilco.json", json.dumps({"format": "something-else"}))
        zf.writestr("tensors.safetensors", b"")
    with pytest.raises(ModelFileError):
        PiPILCO.load(tmp_path / "foreign.zip")
    with pytest.raises(FileNotFoundError):
        PiPILCO.load(tmp_path / "missing.zip")


def _resave(tmp_path, good, name, edit_settings=None, edit_tensors=None):
    from safetensors.torch import load as load_tensors
    from safetensors.torch import save as save_tensors

    with zipfile.ZipFile(good) as zf:
        settings = json.loads(zf.read("pi_pilco.json"))
        tensors = load_tensors(zf.read("tensors.safetensors"))
    if edit_settings:
        edit_settings(settings)
    if edit_tensors:
        edit_tensors(tensors)
    path = tmp_path / name
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("pi_pilco.json", json.dumps(settings))
        zf.writestr("tensors.safetensors", save_tensors(tensors))
    return path


def test_load_names_what_is_wrong_in_a_damaged_file(tmp_path):
    good = tmp_path / "good.zip"
    small_model(pendulum()).learn(STEPS).save(good)

    def nan_lengthscales(t):
        t["gp.lengthscales"] = t["gp.lengthscales"] * float("nan")

    cases = {
        "no_hyper": (
            lambda s: s.pop("hyperparameters"),
            None,
            r"settings lack \['hyperparameters'\]",
        ),
        "no_policy": (lambda s: s.pop("policy_class"), None, "policy_class"),
        "extra_hyper": (lambda s: s["hyperparameters"].update(bogus=1), None, "hyperparameters"),
        "bad_value": (lambda s: s["hyperparameters"].update(horizon=-3), None, "horizon"),
        "bad_box": (lambda s: s["action_space"].update(low=[0, 1]), None, "action_space"),
        "no_inputs": (None, lambda t: t.pop("data.inputs"), "'data.inputs' is missing"),
        "wide_inputs": (
            None,
            lambda t: t.update({"data.inputs": torch.zeros(15, 9, dtype=torch.float64)}),
            r"'data.inputs' has shape \(15, 9\)",
        ),
        "nan_gp": (None, nan_lengthscales, "'lengthscales'"),
        "half_init": (None, lambda t: t.pop("init.cov"), "init.cov"),
    }
    for name, (settings, tensors, match) in cases.items():
        path = _resave(tmp_path, good, f"{name}.zip", settings, tensors)
        with pytest.raises(ModelFileError, match=match):
            PiPILCO.load(path)


def _poke(key, index, value):
    def edit(t):
        t[key] = t[key].clone()
        t[key].view(-1)[index] = value

    return edit


@pytest.mark.parametrize(
    "name, edit_settings, edit_tensors, match",
    [
        ("nan_weights", None, _poke("policy.weights", 2, float("nan")), "'policy.weights'"),
        ("inf_centers", None, _poke("policy.centers", 0, float("inf")), "'policy.centers'"),
        ("nan_lengthscale", None, _poke("policy.log_lengthscales", 1, float("nan")), "lengthsc"),
        ("rng_text", lambda s: s.update(rng_state="abc"), None, "field 'rng_state' is not"),
        (
            "rng_keys",
            lambda s: s["rng_state"].update(state={"state": "x", "inc": 1}),
            None,
            "field 'rng_state' is not",
        ),
        (
            "rng_kind",
            lambda s: s["rng_state"].update(bit_generator="MT19937"),
            None,
            "field 'rng_state' is not",
        ),
        ("steps_text", lambda s: s.update(num_timesteps="30"), None, "'num_timesteps' must be"),
        ("steps_null", lambda s: s.update(num_timesteps=None), None, "'num_timesteps' must be"),
        ("steps_float", lambda s: s.update(num_timesteps=1.5), None, "'num_timesteps' must be"),
        ("episodes_neg", lambda s: s.update(n_episodes=-1), None, "'n_episodes' must be"),
        ("flag", lambda s: s.update(policy_initialised="yes"), None, "'policy_initialised'"),
        ("history", lambda s: s.update(history=3), None, "'history' must be a list"),
        ("seed_text", lambda s: s.update(particle_seed="1"), None, "'particle_seed' must be"),
        ("seed_neg", lambda s: s.update(particle_seed=-2), None, "'particle_seed' must be"),
        ("seed_bool", lambda s: s.update(particle_seed=True), None, "'particle_seed' must be"),
        ("torch_rng", None, lambda t: t.update({"rng.torch": torch.zeros(3)}), "'rng.torch'"),
    ],
)
def test_load_refuses_non_finite_policies_and_corrupt_fields(
    tmp_path, name, edit_settings, edit_tensors, match
):
    """A NaN policy would load and spread NaN into the evaluation JSON and the report; a bad
    counter or RNG state raised a raw TypeError. Both name the file and what is wrong."""
    good = tmp_path / "good.zip"
    small_model(pendulum()).learn(20).save(good)
    path = _resave(tmp_path, good, f"{name}.zip", edit_settings, edit_tensors)
    with pytest.raises(ModelFileError, match=f"{name}.zip: .*{match}") as err:
        PiPILCO.load(path)
    assert str(path) in str(err.value)


def test_the_constructor_takes_each_setting_with_its_default():
    # PiPILCO's keyword arguments build the settings: the same names and defaults
    params = inspect.signature(PiPILCO.__init__).parameters
    for field in dataclasses.fields(PILCOSettings):
        assert field.name in params, field.name
        assert params[field.name].default == field.default, field.name


def test_settings_are_validated_and_read_and_written_as_attributes():
    model = small_model(pendulum(), random_action_hold=3, cost_exploration=-1)
    assert model.settings == PILCOSettings(
        **{**FAST, "random_action_hold": 3, "cost_exploration": -1.0}
    )
    assert model.random_action_hold == 3 and model.cost_exploration == -1.0
    model.episode_steps = 20  # a validated new settings object
    assert model.settings.episode_steps == 20 and model.control_steps == 20
    with pytest.raises(ValueError, match="episode_steps must be a positive multiple of"):
        model.episode_steps = 3
    assert model.settings.episode_steps == 20
    with pytest.raises(AttributeError, match="horizn"):
        _ = model.horizn
    # plain data that JSON round-trips
    settings = PILCOSettings(
        cost_target=np.zeros(3), cost_weight=np.eye(3), angle_observations=[[0, 1]]
    )
    assert settings.angle_observations == ((0, 1),) and settings.cost_weight[1] == (0, 1, 0)
    assert PILCOSettings.from_dict(json.loads(json.dumps(settings.to_dict()))) == settings


def test_model_files_of_the_first_release_load(tmp_path):
    """Files written before the settings dataclass keep cost_target and cost_weight beside the
    hyperparameters; they load with the same settings."""
    env = gym.make("Pendulum-v1")
    target, weight = [1.0, 0.0, 0.0], np.diag([4.0, 4.0, 0.0])
    model = small_model(env, cost_target=target, cost_weight=weight).learn(STEPS)
    model.save(tmp_path / "new.zip")

    def old_layout(s):
        for key in ("cost_target", "cost_weight"):
            s[key] = s["hyperparameters"].pop(key)

    old = _resave(tmp_path, tmp_path / "new.zip", "old.zip", old_layout)
    for path in (tmp_path / "new.zip", old):
        loaded = PiPILCO.load(path, env=env)
        assert loaded.settings == model.settings
        obs = np.array([0.3, -0.9, 1.0])
        np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    # and a committed study cell, written by that release
    cell = Path(__file__).resolve().parents[1] / "benchmarks/results/paper/cells"
    path = cell / "pendulum-pilco-natural-seed0" / "model.zip"
    if path.exists():
        loaded = PiPILCO.load(path)
        assert loaded.settings.horizon == 40 and loaded.settings.action_repeat == 2


def test_a_custom_policy_class_loads_through_custom_objects(tmp_path):
    from pi_pilco import RBFPolicy

    class MyPolicy(RBFPolicy):
        pass

    PiPILCO(MyPolicy, pendulum(), seed=0, policy_kwargs={"n_basis": 5}, **FAST).learn(STEPS).save(
        tmp_path / "m.zip"
    )
    with pytest.raises(ModelFileError, match="custom_objects"):
        PiPILCO.load(tmp_path / "m.zip")
    loaded = PiPILCO.load(tmp_path / "m.zip", custom_objects={"policy_class": MyPolicy})
    assert type(loaded.policy) is MyPolicy


def test_a_failed_save_leaves_no_temporary_file(tmp_path):
    model = small_model(pendulum()).learn(STEPS)
    model.policy_kwargs = {"n_basis": np.int64(5)}  # not JSON data
    with pytest.raises(TypeError, match="not JSON data"):
        model.save(tmp_path / "m.zip")
    assert list(tmp_path.iterdir()) == []


def test_pickle_payload_never_runs(tmp_path):
    """An SB3-style file whose pickle would create a file when unpickled."""
    import pickle

    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    with zipfile.ZipFile(tmp_path / "sb3.zip", "w") as zf:
        zf.writestr("data", pickle.dumps(Payload()))
        zf.writestr("pytorch_variables.pth", pickle.dumps(Payload()))
        zf.writestr("policy.pth", pickle.dumps(Payload()))
    with pytest.raises(ModelFileError, match="pickle"):
        PiPILCO.load(tmp_path / "sb3.zip")
    assert not marker.exists()


class StopAt(BaseCallback):
    def __init__(self, n):
        super().__init__()
        self.n = n
        self.calls = 0
        self.started = self.ended = False

    def _on_training_start(self):
        self.started = True

    def _on_training_end(self):
        self.ended = True

    def _on_step(self):
        self.calls += 1
        return self.calls < self.n


def test_callback_stops_training_early():
    cb = StopAt(13)
    model = small_model(pendulum()).learn(1000, callback=cb)
    assert model.num_timesteps == 13 and cb.started and cb.ended


def test_progress_bar_and_evaluate_policy():
    from stable_baselines3.common.vec_env import DummyVecEnv

    model = small_model(pendulum()).learn(STEPS, progress_bar=True)
    assert model.num_timesteps == STEPS
    vec = DummyVecEnv([pendulum])
    vec.seed(5)
    returns, lengths = evaluate_policy(model, vec, n_eval_episodes=2, return_episode_rewards=True)
    # SB3's evaluation is the deterministic policy run episode by episode: the same returns as
    # a hand-written loop from the same resets, over the env's 200-step time limit
    env, manual = pendulum(), []
    obs, _ = env.reset(seed=5)
    for _ in range(2):
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(model.predict(obs)[0])
            total, done = total + float(reward), terminated or truncated
        manual.append(total)
        obs, _ = env.reset()
    assert lengths == [200, 200]
    np.testing.assert_allclose(returns, manual, rtol=1e-6)  # the VecEnv keeps float32 rewards


def test_tensorboard_tags(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = small_model(pendulum(), tensorboard_log=str(tmp_path))
    model.learn(STEPS, tb_log_name="run")
    (run_dir,) = list(tmp_path.iterdir())
    acc = EventAccumulator(str(run_dir), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    scalars = set(acc.Tags()["scalars"])
    for tag in (
        "gp/out0/lengthscale0",
        "gp/out2/noise_variance",
        "gp/out1/mll_per_point",
        "pilco/predicted_return",
        "pilco/predicted_episode_return",
        "pilco/real_return",
        "pilco/real_return_model_cost",
        "gp/out0/heldout_rmse",
        "gp/out2/heldout_nll",
        "pilco/policy_loss",
        "pilco/n_data",
        "time/policy_opt_seconds",
    ):
        assert tag in scalars, tag
    images = set(acc.Tags()["images"])
    assert {"pilco/predicted_state", "pilco/policy_loss_curve"} <= images


def test_nan_objective_keeps_best_parameters(monkeypatch):
    model = small_model(pendulum(), policy_iterations=6).learn(20)  # fitted once
    # a fresh policy: the warm-started one sits where L-BFGS stops after one evaluation
    model._initialise_policy()
    calls = {"n": 0}
    original = PiPILCO.predict_trajectory

    def flaky(self, horizon=None, exploration=False):
        calls["n"] += 1
        means, covs, costs = original(self, horizon, exploration)
        if calls["n"] == 3:
            costs = costs * float("nan")
        return means, covs, costs

    results = []
    optimise = PiPILCO._optimise_policy

    def spy(self):
        results.append(optimise(self))
        return results[-1]

    monkeypatch.setattr(PiPILCO, "predict_trajectory", flaky)
    monkeypatch.setattr(PiPILCO, "_optimise_policy", spy)
    model.learn(10, reset_num_timesteps=False)
    assert model.num_timesteps == 30
    (result,) = results
    assert result["nonfinite"] == 1  # the 3rd evaluation, and no other
    # the policy kept is the best one seen, not the one of the NaN or a later, worse one
    assert result["best_loss"] == min(result["losses"])
    with torch.no_grad():
        loss = float(original(model, exploration=True)[2].sum())
    assert loss == pytest.approx(result["best_loss"], rel=1e-9, abs=1e-12)


def test_nan_objective_leaves_the_optimiser_its_budget(monkeypatch):
    """A NaN at a line-search trial point restarts L-BFGS from the best parameters with the
    evaluations left, so the optimisation gets the budget of one that met no NaN."""
    model = small_model(pendulum(), policy_iterations=40).learn(20)  # fitted once
    model._initialise_policy()
    start = [p.detach().clone() for p in model.policy.parameters()]
    clean = model._lbfgs_policy()
    calls = {"n": 0}
    original = PiPILCO.predict_trajectory

    def flaky(self, horizon=None, exploration=False):
        calls["n"] += 1
        means, covs, costs = original(self, horizon, exploration)
        if calls["n"] in (3, 9):
            costs = costs * float("nan")
        return means, covs, costs

    monkeypatch.setattr(PiPILCO, "predict_trajectory", flaky)
    with torch.no_grad():
        for p, s in zip(model.policy.parameters(), start, strict=True):
            p.copy_(s)
    result = model._lbfgs_policy()
    assert result["nonfinite"] == 2
    # torch's L-BFGS checks its evaluation budget between iterations, so the two runs may end
    # a few evaluations apart; before, each NaN halved what was left (22 evaluations in all)
    evaluations = len(result["losses"]) + result["nonfinite"]
    assert evaluations >= 0.9 * len(clean["losses"]) >= 0.9 * 40


class UnboundedActions(gym.Env):
    observation_space = spaces.Box(-1, 1, (2,), np.float32)
    action_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}


class ImageObs(UnboundedActions):
    observation_space = spaces.Box(0, 255, (8, 8, 3), np.uint8)
    action_space = spaces.Box(-1, 1, (1,), np.float32)


def test_bad_spaces_are_refused_at_construction():
    with pytest.raises(TypeError, match="continuous Box action space"):
        PiPILCO("RBFPolicy", gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="bounded action Box"):
        PiPILCO("RBFPolicy", UnboundedActions())
    with pytest.raises(TypeError, match="images are not supported"):
        PiPILCO("RBFPolicy", ImageObs())


def test_bad_settings_and_env_without_cost():
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        PiPILCO("RBFPolicy", pendulum(), horizon=0)
    with pytest.raises(ValueError, match="multiple of action_repeat"):
        PiPILCO("RBFPolicy", pendulum(), action_repeat=2, episode_steps=5)
    for name, value in [
        ("n_random_episodes", 1.5),
        ("random_action_hold", 0),
        ("cost_exploration", float("nan")),
        ("cost_exploration", "-0.2"),
        ("num_inducing", 0),
        ("sparse_threshold", -1),
        ("lengthscale_reset", 0.5),
        ("lengthscale_reset", True),
        ("lengthscale_reset", "10"),
    ]:
        with pytest.raises(ValueError, match=name):
            PiPILCO("RBFPolicy", pendulum(), **{name: value})
    with pytest.raises(ValueError, match="needs an env"):
        PiPILCO("RBFPolicy", None)
    with pytest.raises(ValueError, match=r"\['nbasis'\] are not parameters.*'n_basis'"):
        PiPILCO("RBFPolicy", pendulum(), policy_kwargs={"nbasis": 5})
    env = gym.make("Pendulum-v1")
    with pytest.raises(ValueError, match="reward_target"):
        PiPILCO("RBFPolicy", env)
    target, weight = np.array([1.0, 0.0, 0.0]), np.diag([4.0, 4.0, 0.0])
    PiPILCO("RBFPolicy", env, cost_target=target, cost_weight=weight)
    with pytest.raises(ValueError, match="cost_weight"):
        PiPILCO("RBFPolicy", env, cost_target=target, cost_weight=np.eye(2))
    for bad in (np.diag([1.0, -1.0, 0.0]), np.triu(np.ones((3, 3))), np.full((3, 3), np.nan)):
        with pytest.raises(ValueError, match="cost_weight must be"):
            PiPILCO("RBFPolicy", env, cost_target=target, cost_weight=bad)


def test_set_env():
    model = small_model(pendulum()).learn(STEPS)
    # the Π action box is fixed at the wrapper's construction context; the context then moves
    other = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))
    other.unwrapped.set_context(l=0.5)
    model.set_env(other)
    model.learn(10, reset_num_timesteps=False)
    assert model.cost.context["l"] == 0.5
    assert model.num_timesteps == STEPS + 10


def cartpole(pi: bool = True):
    env = gym.make("pi_mdp/CartpoleSwingup-v0")
    return pi_mdp.PiMDPWrapper(env) if pi else env


@pytest.mark.parametrize("pi", [True, False])
def test_angle_observations_run_and_round_trip(tmp_path, pi):
    env = cartpole(pi)
    model = small_model(env, angle_observations=[(1, 2)])
    model.learn(STEPS)
    # GP inputs are observations and actions, targets Δ(x, θ, ẋ, θ̇) with θ unwrapped
    assert model.inputs.shape == (15, 6) and model.targets.shape == (15, 4)
    obs, nxt = model.inputs[:, :5], np.vstack([model.inputs[1:, :5], model.inputs[-1:, :5]])
    dtheta = np.arctan2(nxt[:, 2], nxt[:, 1]) - np.arctan2(obs[:, 2], obs[:, 1])
    dtheta = np.angle(np.exp(1j * dtheta))
    same_episode = np.arange(15) % 5 != 4
    np.testing.assert_allclose(model.targets[same_episode, 1], dtheta[same_episode], atol=1e-5)
    np.testing.assert_allclose(
        model.targets[same_episode][:, [0, 2, 3]],
        (nxt - obs)[same_episode][:, [0, 3, 4]],
        atol=1e-6,
    )
    # the hanging start is one cluster at θ ≈ π (not split across ±π)
    assert abs(float(model.init_mean[1]) - np.pi) < 0.05
    assert float(model.init_cov[1, 1]) < 0.05
    with torch.no_grad():
        means, covs, costs = model.predict_trajectory()
    assert means.shape == (6, 4) and covs.shape == (6, 4, 4) and costs.shape == (5,)
    assert torch.isfinite(costs).all() and ((costs >= 0) & (costs <= 1)).all()
    assert len(model.history) == 3 and "predicted_return" in model.history[-1]
    # the policy acts on observations
    probe = np.random.default_rng(0).normal(size=(20, 5)).astype(np.float32)
    actions, _ = model.predict(probe)
    assert actions.shape == (20, 1)
    model.save(tmp_path / "cart")
    for loaded in (PiPILCO.load(tmp_path / "cart.zip"), PiPILCO.load(tmp_path / "cart", env=env)):
        assert loaded.angle_observations == ((1, 2),)
        assert loaded.targets.shape == (15, 4)
        np.testing.assert_array_equal(loaded.predict(probe)[0], actions)
    loaded = PiPILCO.load(tmp_path / "cart.zip", env=env)
    with torch.no_grad():
        again = loaded.predict_trajectory()
    for a, b in zip(again, (means, covs, costs), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded.num_timesteps == STEPS + 10 and loaded.targets.shape == (20, 4)


def test_angle_observations_on_the_pendulum_and_bad_pairs():
    model = small_model(pendulum(), angle_observations=[(0, 1)]).learn(STEPS)
    assert model.targets.shape == (15, 2) and model.inputs.shape == (15, 4)
    assert model.predict_trajectory()[0].shape == (6, 2)
    for bad in ([(0, 0)], [(0, 3)], [(0, 1), (1, 2)], [(0.9, 1.2)], [(0, 1, 2)], [0]):
        with pytest.raises(ValueError, match="angle_observations"):
            PiPILCO("RBFPolicy", pendulum(), angle_observations=bad)


def test_angle_observations_default_is_the_plain_model():
    model = small_model(pendulum())
    assert model.angle_observations is None and model.angle_layout is None
    model.learn(STEPS)
    assert model.targets.shape == (15, 3)
    np.testing.assert_array_equal(model.targets[:4], model.inputs[1:5, :3] - model.inputs[:4, :3])


def test_policy_restarts_keep_the_best_policy():
    results = []
    optimise = PiPILCO._optimise_policy

    def spy(self):
        results.append(optimise(self))
        return results[-1]

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(PiPILCO, "_optimise_policy", spy)
        model = small_model(cartpole(), angle_observations=[(1, 2)], policy_restarts=2)
        model.learn(STEPS)
    learned = [h for h in model.history if "predicted_return" in h]
    # restart_won says whether a fresh start beat the warm start, in each iteration
    assert [h["restart_won"] for h in learned] == [
        float(min(r["restart_losses"][1:]) < r["restart_losses"][0]) for r in results
    ]
    assert [h["predicted_return"] for h in learned] == [5 - r["best_loss"] for r in results]
    result = model._optimise_policy()
    assert len(result["restart_losses"]) == 3
    assert result["best_loss"] == min(result["restart_losses"])
    with torch.no_grad():
        loss = float(model.predict_trajectory()[2].sum())
    assert loss == pytest.approx(result["best_loss"], rel=1e-9, abs=1e-12)
    with pytest.raises(ValueError, match="policy_restarts"):
        PiPILCO("RBFPolicy", pendulum(), policy_restarts=-1)


def test_screened_restarts_in_training_and_their_bad_values():
    model = small_model(
        pendulum(), policy_restarts=2, policy_iterations=4, restart_screen_iterations=1
    )
    result = model.learn(STEPS)._optimise_policy()
    assert len(result["screened_losses"]) == 2 and len(result["restart_losses"]) == 3
    assert result["best_loss"] == min(result["restart_losses"])
    with torch.no_grad():
        loss = float(model.predict_trajectory()[2].sum())
    assert loss == pytest.approx(result["best_loss"], rel=1e-9, abs=1e-12)
    assert "restart_won" in model.history[-1]
    for bad in (0, 4, 2.5, True):
        with pytest.raises(ValueError, match=rf"restart_screen_iterations .* got {bad!r}"):
            PiPILCO("RBFPolicy", pendulum(), policy_iterations=4, restart_screen_iterations=bad)


def test_parallel_restarts_train_exactly_as_one_after_the_other():
    """The fresh starts in a second process: the same policy, data and losses, bit for bit
    (the initialisations are drawn in the same order; the objective draws nothing)."""
    runs = []
    for parallel in (False, True):
        model = small_model(
            cartpole(),
            angle_observations=[(1, 2)],
            policy_restarts=2,
            policy_iterations=4,
            restart_screen_iterations=1,
            parallel_restarts=parallel,
        ).learn(STEPS)
        runs.append(model)
    sequential, parallel = runs
    for a, b in zip(sequential.policy.parameters(), parallel.policy.parameters(), strict=True):
        assert torch.equal(a, b)
    np.testing.assert_array_equal(sequential.inputs, parallel.inputs)
    timings = {"gp_seconds", "policy_seconds"}
    for h_seq, h_par in zip(sequential.history, parallel.history, strict=True):
        assert {k: v for k, v in h_seq.items() if k not in timings} == {
            k: v for k, v in h_par.items() if k not in timings
        }
    assert "restart_won" in parallel.history[-1]
    assert parallel.parallel_restarts and not sequential.parallel_restarts
    # and the draws after the optimisation go on alike
    assert torch.equal(sequential._torch_gen.get_state(), parallel._torch_gen.get_state())
    for bad in ("yes", 1):
        message = rf"parallel_restarts must be true or false, got {bad!r}"
        with pytest.raises(ValueError, match=message):
            PiPILCO("RBFPolicy", pendulum(), parallel_restarts=bad)


def test_save_load_keeps_angles_and_restarts(tmp_path):
    # training after a load must go on with the same settings
    model = small_model(
        cartpole(),
        angle_observations=[(1, 2)],
        policy_restarts=2,
        random_action_hold=2,
        cost_exploration=-0.2,
    ).learn(STEPS)
    model.save(tmp_path / "m.zip")
    loaded = PiPILCO.load(tmp_path / "m.zip")
    assert loaded.policy_restarts == 2
    assert loaded.random_action_hold == 2 and loaded.cost_exploration == -0.2
    assert loaded.angle_observations == ((1, 2),)


def _strict_success(model, env, n_starts=20):
    """Fraction of ``n_starts`` swing-up starts after which the policy, run for 200 steps at
    its control interval, holds the pendulum upright: at the last step |θ| ≤ 0.1 rad and
    |θ̇| ≤ 0.05 (the study's strict success, docs/benchmarks.md)."""
    solved = 0
    for i in range(n_starts):
        obs, _ = env.reset(seed=1000 + i)
        for t in range(200):
            if t % model.action_repeat == 0:
                action = model.predict(obs)[0]
            obs, *_ = env.step(action)
        theta, theta_dot = env.unwrapped.state
        theta = (theta + np.pi) % (2 * np.pi) - np.pi
        solved += abs(theta) <= 0.1 and abs(theta_dot) <= 0.05
    return solved / n_starts


#: a run that solves the swing-up (natural PILCO, tuning seed 104: strict success 0.99 on the
#: stopping test after 4 episodes)
SOLVE_PI, SOLVE_SEED, SOLVE_EPISODES = False, 104, 4


@pytest.mark.slow
def test_pilco_solves_the_pendulum_swing_up():
    """The study's pendulum settings (benchmarks/configs/pilco_pendulum.yaml) swing the
    pendulum up and hold it from a fixed seed within SOLVE_EPISODES episodes of 4 s."""
    torch.set_num_threads(1)
    env = pendulum(SOLVE_PI)
    model = PiPILCO(
        "RBFPolicy",
        env,
        seed=SOLVE_SEED,
        horizon=40,
        action_repeat=2,
        policy_restarts=3,
        restart_screen_iterations=20,
        policy_kwargs={"n_basis": 30},
        policy_iterations=100,
        gp_iterations=100,
    )
    model.learn(SOLVE_EPISODES * model.control_steps)
    assert model.n_episodes == SOLVE_EPISODES
    assert _strict_success(model, pendulum(SOLVE_PI)) >= 0.9


class ThreadSpy(BaseCallback):
    """Records torch's thread count at every env step; raises at step ``fail_at`` if set."""

    def __init__(self, fail_at=None):
        super().__init__()
        self.seen: set[int] = set()
        self.fail_at = fail_at

    def _on_step(self):
        self.seen.add(torch.get_num_threads())
        if self.fail_at is not None and self.num_timesteps >= self.fail_at:
            raise RuntimeError("callback failed on purpose")
        return True


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_learn_runs_on_n_threads_and_restores_the_callers_count(two_threads):
    spy = ThreadSpy()
    model = small_model(pendulum()).learn(STEPS, callback=spy)
    assert model.n_threads == 1 and spy.seen == {1}
    assert torch.get_num_threads() == 2
    # also when training raises (here in a callback, after the GP fit and the optimisation)
    failing = ThreadSpy(fail_at=STEPS - 2)
    with pytest.raises(RuntimeError, match="on purpose"):
        small_model(pendulum()).learn(STEPS, callback=failing)
    assert failing.seen == {1} and torch.get_num_threads() == 2
    # predict_trajectory outside learn too
    calls = []
    original = model._predict_trajectory

    def spy_predict(horizon, exploration):
        calls.append(torch.get_num_threads())
        return original(horizon, exploration)

    model._predict_trajectory = spy_predict
    model.predict_trajectory()
    assert calls == [1] and torch.get_num_threads() == 2
    # None leaves torch's setting alone
    spy = ThreadSpy()
    small_model(pendulum(), n_threads=None).learn(20, callback=spy)
    assert spy.seen == {2} and torch.get_num_threads() == 2


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True])
def test_n_threads_is_validated(bad):
    with pytest.raises(ValueError, match="n_threads must be a positive integer, or None"):
        PILCOSettings(n_threads=bad)


class FakeBar:
    def __init__(self):
        self.descriptions = []

    def set_description(self, text, refresh=True):
        self.descriptions.append(text)

    def update(self, n):
        pass

    def refresh(self):
        pass

    def close(self):
        pass


def test_progress_bar_shows_the_gp_fit_and_the_policy_optimisation():
    from stable_baselines3.common.callbacks import CallbackList, ProgressBarCallback

    class RecordingBar(ProgressBarCallback):
        def _on_training_start(self):
            self.pbar = FakeBar()

    bar = RecordingBar()
    plain = small_model(pendulum(), policy_restarts=1).learn(STEPS)
    model = small_model(pendulum(), policy_restarts=1)
    model.learn(STEPS, callback=CallbackList([StopAt(10**6), bar]))
    seen = bar.pbar.descriptions
    assert "episode 2: fitting the GP on 5 points" in seen
    assert "optimising policy 1/2: evaluation 0/3" in seen
    fresh = "optimising policy 2/2: evaluation 1/3, predicted return"
    assert any(d.startswith(fresh) for d in seen)
    assert any(d.startswith("episode 3: predicted return") for d in seen)
    # the reports only read the optimisation
    assert [h["predicted_return"] for h in model.history[1:]] == [
        h["predicted_return"] for h in plain.history[1:]
    ]
    assert model._progress is None  # no reports outside learn
    model._lbfgs_policy()


def test_verbose_logs_the_policy_optimisation(monkeypatch, capsys):
    import pi_pilco.progress

    monkeypatch.setattr(pi_pilco.progress, "LOG_EVERY_S", 0.0)
    small_model(pendulum(), verbose=1).learn(20)
    out = capsys.readouterr().out
    assert "PiPILCO: optimising policy 1/1: evaluation 1/3, predicted return" in out


def test_real_return_under_the_model_cost_matches_the_predicted_episode_return_steps():
    """The pendulum's reward is 1 - the saturating cost: its return under the model's cost is
    the reward return. With a custom cost they differ, and the model-cost return is the one
    on the scale of the predicted return. The predicted episode return covers the episode's
    model steps even past the horizon."""
    horizons = []
    model = small_model(pendulum(), horizon=3, episode_steps=10)  # 5 model steps
    original = model._predict_trajectory

    def spy(horizon, exploration):
        horizons.append((horizon, exploration))
        return original(horizon, exploration)

    model._predict_trajectory = spy
    model.learn(30)
    for record in model.history:
        assert record["real_return_model_cost"] == pytest.approx(record["real_return"], abs=1e-5)
    assert set(horizons) == {(None, True), (5, False)}  # the objective keeps the horizon
    with torch.no_grad():  # as in learn: the last iteration's prediction
        means, _, costs = model.predict_trajectory(5)
    last = model.history[-1]
    assert last["predicted_episode_return"] == float(5 - costs.sum())
    assert len(means) == 6

    target = np.array([1.0, 0.0, 0.0])  # hanging down: another cost than the env's reward
    custom = small_model(pendulum(False), cost_target=target, cost_weight=np.eye(3)).learn(20)
    first = custom.history[0]
    states = custom._last_trajectory[1:]
    expected = sum(float(np.exp(-0.5 * np.sum((s - target) ** 2))) for s in states)
    assert first["real_return_model_cost"] != pytest.approx(first["real_return"], abs=0.1)
    assert custom.history[-1]["real_return_model_cost"] == pytest.approx(expected, rel=1e-6)


def test_heldout_one_step_errors_of_the_gp_on_each_new_episode():
    model = small_model(pendulum()).learn(STEPS)  # 1 random + 2 learned episodes of 5 steps
    assert "heldout_rmse_out0" not in model.history[0]  # no GP before the first episode
    last = model.history[-1]
    # the GP of the last iteration was fitted before the last episode's 5 transitions joined
    with torch.no_grad():
        mean, var = model.dynamics.predict(model.inputs[-5:], include_noise=True)
    y = torch.as_tensor(model.targets[-5:]).T
    for a in range(model.state_dim):
        rmse = float(((y[a] - mean[a]) ** 2).mean().sqrt())
        assert last[f"heldout_rmse_out{a}"] == pytest.approx(rmse, rel=1e-12)
        nll = 0.5 * (torch.log(2 * torch.pi * var[a]) + (y[a] - mean[a]) ** 2 / var[a])
        assert last[f"heldout_nll_out{a}"] == pytest.approx(float(nll.mean()), rel=1e-12)
    assert f"heldout_rmse_out{model.state_dim}" not in last


def test_state_plots_use_the_declared_names_and_say_the_units():
    from pi_pilco.diagnostics import prediction_figure, state_names

    assert state_names(small_model(pendulum())) == (
        ["cos_theta (Π)", "sin_theta (Π)", "theta_dot (Π)"],
        "Π units",
    )
    assert state_names(small_model(pendulum(False))) == (
        ["cos_theta [1]", "sin_theta [1]", "theta_dot [rad/s]"],
        "natural units",
    )
    cartpole = small_model(gym.make("pi_mdp/CartpoleSwingup-v0"), angle_observations=[[1, 2]])
    assert state_names(cartpole) == (
        ["x [m]", "theta [rad]", "x_dot [m/s]", "theta_dot [rad/s]"],
        "natural units",
    )
    bare = small_model(gym.make("Pendulum-v1"), cost_target=[1, 0, 0], cost_weight=np.eye(3))
    assert state_names(bare) == (["obs[0]", "obs[1]", "obs[2]"], "natural units")
    means, covs = torch.zeros(4, 2, dtype=torch.float64), torch.zeros(4, 2, 2, dtype=torch.float64)
    fig = prediction_figure(means, covs, np.zeros((4, 2)), ["a (Π)", "b (Π)"], "in Π units")
    assert fig._suptitle.get_text() == "in Π units"
    assert [ax.get_title() for ax in fig.axes] == ["a (Π)", "b (Π)"]


def test_blind_lengthscales_are_reset_to_the_datas_spread_before_a_warm_start():
    model = small_model(pendulum(), lengthscale_reset=10.0).learn(STEPS)
    spread = torch.as_tensor(model.inputs[:, : model.policy.obs_dim]).std(0)
    with torch.no_grad():
        model.policy.log_lengthscales[0, 2] = float(torch.log(50 * spread[2]))  # blind to θ̇
        model.policy.log_lengthscales[0, 0] = float(torch.log(5 * spread[0]))  # long, not blind
    before = model.policy.log_lengthscales.detach().clone()
    assert model._reset_blind_lengthscales() == 1
    after = model.policy.log_lengthscales.detach()
    assert float(after[0, 2]) == pytest.approx(float(torch.log(spread[2])))
    torch.testing.assert_close(after[0, :2], before[0, :2], rtol=0, atol=0)
    assert model._reset_blind_lengthscales() == 0
    # in training: counted in the history of every learned episode
    model.policy.log_lengthscales.data[0, 2] = float(torch.log(50 * spread[2]))
    model.learn(5, reset_num_timesteps=False)
    assert model.history[-1]["lengthscales_reset"] == 1.0


def test_lengthscale_reset_floors_the_spread_of_an_input_that_barely_varies():
    """An input whose spread is under 1 % of the largest is reset to that floor, the scale the
    policy's initialisation gives it, and not to a vanishing lengthscale."""
    model = small_model(pendulum(), lengthscale_reset=10.0).learn(STEPS)
    d = model.policy.obs_dim
    model.inputs[:, 1] = 0.3 + 1e-9 * np.arange(len(model.inputs))  # sin θ all but constant
    spread = torch.as_tensor(model.inputs[:, :d]).std(0)
    floor = 1e-2 * float(spread.max()) + 1e-12
    assert float(spread[1]) < 1e-6 < floor
    with torch.no_grad():
        model.policy.log_lengthscales[0, 1] = float(torch.log(torch.tensor(20 * floor)))
    assert model._reset_blind_lengthscales() == 1
    assert float(model.policy.log_lengthscales.detach()[0, 1]) == pytest.approx(np.log(floor))


def test_without_lengthscale_reset_training_is_unchanged():
    """The option off (the default) is the code path of before: no record, same policy."""
    a = small_model(pendulum()).learn(STEPS)
    b = small_model(pendulum(), lengthscale_reset=1e6).learn(STEPS)  # never fires
    assert "lengthscales_reset" not in a.history[-1] and b.history[-1]["lengthscales_reset"] == 0
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
