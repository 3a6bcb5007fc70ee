"""benchmarks.registry's checks of PILCO configs: the keys are PILCOSettings' fields (plus
policy, policy_kwargs and verbose), the values are validated by the dataclass, without an env unless
a value depends on it."""

import dataclasses

import gymnasium as gym
import pytest

from benchmarks import registry
from benchmarks.registry import ConfigError, algo_config, check_pilco_values
from pi_pilco import PILCOSettings


def test_the_valid_model_keys_are_the_settings_plus_policy_kwargs_and_verbose():
    keys = registry._pilco_model_keys()
    assert keys == {f.name for f in dataclasses.fields(PILCOSettings)} | {
        "policy",
        "policy_kwargs",
        "verbose",
    }
    assert "n_threads" in keys
    with pytest.raises(ConfigError, match=r"unknown PiPILCO parameter\(s\) \['seed'\]"):
        algo_config("pilco", "pendulum", {"model": {"seed": 3}})  # the sweep sets it


def _without_env_keys(cfg):
    model = {k: v for k, v in cfg["model"].items() if k not in registry._PILCO_ENV_KEYS}
    return {**cfg, "model": model}


def test_settings_are_checked_without_building_an_env(monkeypatch):
    def no_env(*args, **kwargs):
        raise AssertionError("no env needed")

    monkeypatch.setattr(gym, "make", no_env)
    cfg = _without_env_keys(algo_config("pilco", "pendulum"))
    check_pilco_values(cfg, "here")  # valid
    for key, value, message in [
        ("horizon", "abc", "horizon must be a positive integer, got 'abc'"),
        ("n_threads", 0, "n_threads must be a positive integer, or None"),
        ("cost_exploration", float("nan"), "cost_exploration must be a finite number"),
        ("verbose", -1, "verbose must be an integer >= 0"),
    ]:
        bad = {**cfg, "model": {**cfg["model"], key: value}}
        with pytest.raises(ConfigError, match=f"here: model: {message}"):
            check_pilco_values(bad, "here")


def test_values_that_depend_on_the_env_are_checked_on_it():
    cfg = algo_config("pilco", "pendulum")
    bad = {**cfg, "model": {**cfg["model"], "angle_observations": [[0, 7]]}}
    with pytest.raises(ConfigError, match="here: model: "):
        check_pilco_values(bad, "here")


def test_the_policy_class_is_named_in_the_config_and_checked():
    cfg = algo_config("pilco", "pendulum", {"model": {"policy": "RBFLinearPolicy"}})
    check_pilco_values(cfg, "here")  # valid, and built on the env
    bad = {**cfg, "model": {**cfg["model"], "policy": "MlpPolicy"}}
    with pytest.raises(ConfigError, match=r"here: model.policy must be one of .*'MlpPolicy'"):
        check_pilco_values(bad, "here")
