"""PiMDPWrapper on the pendulum and on a user env that declares its units."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import pi_mdp
from pi_mdp import PiMDPWrapper, UnitSpec

SPRING_UNITS = {
    "observation": {"x": "m", "v": "m/s"},
    "action": {"force": "N"},
    "context": {"mass": "kg", "stiffness": "N/m", "length": "m"},
}


class SpringMass(gym.Env):
    """A user env: context as plain attributes, units as plain data (no pi_mdp import)."""

    metadata = {"units": SPRING_UNITS}

    def __init__(self, mass=1.0, stiffness=4.0, length=0.5, with_units=True):
        self.mass, self.stiffness, self.length = mass, stiffness, length
        if not with_units:
            self.metadata = {}
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.state = np.zeros(2)
        self.last_force = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.normal(size=2)
        return self.state.astype(np.float32), {}

    def step(self, action):
        self.last_force = float(action[0])
        x, v = self.state
        v = v + 0.01 * (-self.stiffness * x + self.last_force) / self.mass
        self.state = np.array([x + 0.01 * v, v])
        return self.state.astype(np.float32), 0.0, False, False, {}


def test_pendulum_spaces_and_observation():
    env = PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0", context={"m": 2.0, "l": 0.5}))
    np.testing.assert_allclose(env.action_space.high, [2.0 / (2.0 * 0.5 * 10.0)])
    assert env.observation_space.high[0] == 1.0 and np.isinf(env.observation_space.high[2])
    obs, info = env.reset(seed=0)
    natural = info["natural_observation"]
    np.testing.assert_allclose(obs, natural * np.array([1, 1, np.sqrt(0.5 / 10.0)]), rtol=1e-6)
    assert env.context == {"m": 2.0, "l": 0.5, "g": 10.0}


def test_action_mapped_back_and_clipped_to_actuator_limit():
    env = PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))
    env.reset(seed=0)
    *_, info = env.step(np.array([0.05], dtype=np.float32))
    np.testing.assert_allclose(info["natural_action"], [0.5], rtol=1e-6)  # 0.05·m·g·l
    env.reset(seed=0, options={"context": {"m": 10.0}})
    *_, info = env.step(np.array([0.2], dtype=np.float32))
    np.testing.assert_allclose(info["natural_action"], [2.0])  # 20 N·m clipped to 2


def test_context_reread_at_reset():
    env = PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))
    env.unwrapped.set_context(l=2.0)
    assert env.context["l"] == 1.0  # fixed within the episode
    env.reset(seed=0)
    assert env.context["l"] == 2.0


def test_user_env_with_attributes_and_metadata_units():
    inner = SpringMass(mass=2.0, stiffness=8.0)
    env = PiMDPWrapper(inner)
    assert env.context == {"mass": 2.0, "stiffness": 8.0, "length": 0.5}
    groups = env.transform.basis.groups
    assert str(groups["force"]) == "force * stiffness^(-1) * length^(-1)"
    assert str(groups["v"]) == "v * mass^(1/2) * stiffness^(-1/2) * length^(-1)"
    env.reset(seed=0)
    env.step(np.array([0.1], dtype=np.float32))
    assert inner.last_force == pytest.approx(0.1 * 8.0 * 0.5, rel=1e-6)


def test_units_and_context_arguments():
    inner = SpringMass(with_units=False)
    with pytest.raises(ValueError, match="declares no units"):
        PiMDPWrapper(inner)
    env = PiMDPWrapper(
        inner,
        units=UnitSpec.from_dict(SPRING_UNITS),
        context={"mass": 3.0, "stiffness": 1.0, "length": 1.0},
    )
    assert env.context["mass"] == 3.0
    calls = []

    def source():
        calls.append(1)
        return {"mass": 1.0 + len(calls), "stiffness": 1.0, "length": 1.0}

    env = PiMDPWrapper(inner, units=SPRING_UNITS, context=source)
    env.reset(seed=0)
    assert env.context["mass"] == 3.0 and len(calls) == 2


def test_units_that_do_not_match_the_spaces():
    bad = {**SPRING_UNITS, "observation": {"x": "m"}}
    with pytest.raises(ValueError, match="observation has 2 entries but its units name 1"):
        PiMDPWrapper(SpringMass(), units=bad)
    bad = {**SPRING_UNITS, "action": {"f1": "N", "f2": "N"}}
    with pytest.raises(ValueError, match="action has 1 entries but its units name 2"):
        PiMDPWrapper(SpringMass(), units=bad)


def test_missing_context_attribute_and_bad_values():
    units = {**SPRING_UNITS, "context": {"mass": "kg", "damping": "N*s/m", "length": "m"}}
    with pytest.raises(AttributeError, match=r"\['damping'\]"):
        PiMDPWrapper(SpringMass(), units=units)
    with pytest.raises(ValueError, match=r"context value mass=-1.0"):
        PiMDPWrapper(SpringMass(mass=-1.0))
    with pytest.raises(ValueError, match=r"context value mass='heavy' is not a number"):
        PiMDPWrapper(SpringMass(), context={"mass": "heavy", "stiffness": 1.0, "length": 1.0})


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_actions_are_refused(bad):
    env = PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([bad], dtype=np.float32))


def test_context_groups_in_observation():
    units = {
        "observation": {"x": "m", "v": "m/s"},
        "action": {"force": "N"},
        "context": {"mass": "kg", "stiffness": "N/m", "length": "m", "mass2": "kg"},
    }
    inner = SpringMass()
    inner.mass2 = 4.0
    env = PiMDPWrapper(inner, units=units, context_groups_in_observation=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3,) and env.observation_space.shape == (3,)
    assert obs[2] == pytest.approx(4.0)  # mass2 / mass


def test_does_not_mutate_inner_env_and_records_args():
    inner = gym.make("pi_mdp/Pendulum-v0")
    space = inner.action_space
    env = PiMDPWrapper(inner, context_groups_in_observation=False)
    assert inner.action_space is space
    assert env.spec is not None
    recorded = env.spec.additional_wrappers[-1]
    assert recorded.name == "PiMDPWrapper"
    assert recorded.kwargs["context_groups_in_observation"] is False


def test_checkers_pass_on_wrapped_envs():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))
        check_env(env, skip_render_check=True)
        sb3_check_env(env)
        sb3_check_env(PiMDPWrapper(SpringMass()))


def test_import_is_quiet(tmp_path):
    import subprocess
    import sys

    out = subprocess.run(
        [
            sys.executable,
            "-W",
            "error",
            "-c",
            "import pi_mdp, gymnasium; gymnasium.make('pi_mdp/Pendulum-v0')",
        ],
        capture_output=True,
        text=True,
        env={
            k: v for k, v in __import__("os").environ.items() if k not in ("MUJOCO_GL", "DISPLAY")
        },
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and out.stderr == ""
    assert pi_mdp.__version__


def test_a_context_that_contradicts_the_env_is_refused():
    """Φ_Π at m = 2 on physics at m = 1 would be silently wrong: refused, at construction
    and when a reset moves the env's own context away from a fixed context=."""
    with pytest.raises(ValueError, match=r"m=2.0 where the env has m=1.0"):
        PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"), context={"m": 2.0, "l": 1.0, "g": 10.0})
    agreeing = PiMDPWrapper(
        gym.make("pi_mdp/Pendulum-v0", context={"m": 2.0}), context={"m": 2.0, "l": 1.0, "g": 10.0}
    )
    agreeing.reset(seed=0)
    with pytest.raises(ValueError, match=r"l=1.0 where the env has l=2.0"):
        agreeing.reset(seed=0, options={"context": {"l": 2.0}})
    with pytest.raises(ValueError, match=r"names \['mass'\], not contexts"):
        PiMDPWrapper(
            gym.make("pi_mdp/Pendulum-v0"), context={"m": 1.0, "l": 1.0, "g": 10.0, "mass": 3.0}
        )


# --------------------------------------------------------- stock envs, specs and pi_mdp.make

INVERTED_PENDULUM_UNITS = {
    "observation": {"x": "m", "theta": "rad", "x_dot": "m/s", "theta_dot": "rad/s"},
    # the action is the motor's control: force = gear (100) * ctrl, still a force
    "action": {"force": "hN"},
    "context": {"pole_mass": "kg", "pole_length": "m", "g": "m/s^2"},
}


def inverted_pendulum_context(env):
    """The context of Gymnasium's InvertedPendulum, read from its MuJoCo model."""
    model = env.unwrapped.model
    pole = model.body("pole").id
    half_length = float(model.geom("cpole").size[1])
    return {
        "pole_mass": float(model.body_mass[pole]),
        "pole_length": 2.0 * half_length,
        "g": float(-model.opt.gravity[2]),
    }


def test_check_env_passes_on_a_wrapped_stock_mujoco_env():
    """Gymnasium's check_env rebuilds the env from its spec: units passed to the wrapper, or
    read from metadata set on the instance, and the context callable must survive that."""
    pytest.importorskip("mujoco")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = PiMDPWrapper(
            gym.make("InvertedPendulum-v5"),
            units=INVERTED_PENDULUM_UNITS,
            context=inverted_pendulum_context,
        )
        check_env(env, skip_render_check=True)
        inner = gym.make("InvertedPendulum-v5")
        inner.unwrapped.metadata = {
            **inner.unwrapped.metadata,
            "units": INVERTED_PENDULUM_UNITS,
        }
        check_env(PiMDPWrapper(inner, context=inverted_pendulum_context), skip_render_check=True)
    assert env.context["g"] == pytest.approx(9.81)
    assert env.context["pole_length"] == pytest.approx(0.6, rel=1e-5)


def test_gym_make_of_the_spec_rebuilds_the_wrapped_env():
    pytest.importorskip("mujoco")
    env = pi_mdp.make(
        "InvertedPendulum-v5", units=INVERTED_PENDULUM_UNITS, context=inverted_pendulum_context
    )
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, PiMDPWrapper) and rebuilt.unwrapped is not env.unwrapped
    assert rebuilt.transform.spec == env.transform.spec
    assert rebuilt.context == env.context
    obs, _ = env.reset(seed=3)
    obs_rebuilt, _ = rebuilt.reset(seed=3)
    np.testing.assert_array_equal(obs_rebuilt, obs)
    action = env.action_space.high * 0.5
    for _ in range(5):
        obs, *_ = env.step(action)
        obs_rebuilt, *_ = rebuilt.step(action)
        np.testing.assert_array_equal(obs_rebuilt, obs)
    # Π(x_dot) = x_dot / sqrt(l g) at l = 0.6 m, g = 9.81 m/s²
    natural = env.unwrapped.data.qvel[0]
    assert obs[2] == pytest.approx(natural / np.sqrt(0.6 * 9.81), rel=1e-5)


def test_make_gives_a_contextual_env_its_context():
    env = pi_mdp.make("pi_mdp/Pendulum-v0", context={"m": 2.0, "l": 0.5}, max_speed=None)
    assert env.unwrapped.get_context() == {"m": 2.0, "l": 0.5, "g": 10.0}
    assert env.unwrapped.max_speed is None
    np.testing.assert_allclose(env.action_space.high, [2.0 / (2.0 * 0.5 * 10.0)], rtol=1e-6)
    rebuilt = gym.make(env.spec)
    assert rebuilt.unwrapped.get_context() == env.unwrapped.get_context()
    # units read from the env's metadata are recorded as plain data in the spec
    assert env.spec.additional_wrappers[-1].kwargs["units"]["action"] == {"torque": "N*m"}


class Float64Spring(SpringMass):
    """SpringMass with float64 spaces and observations."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        _, info = super().reset(seed=seed, options=options)
        return self.state.copy(), info

    def step(self, action):
        super().step(action)
        return self.state.copy(), 0.0, False, False, {}


def test_the_inner_envs_dtype_is_kept():
    env = PiMDPWrapper(Float64Spring(mass=2.0, stiffness=8.0))
    assert env.observation_space.dtype == np.float64 and env.action_space.dtype == np.float64
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float64
    # float64 all the way: Π(x) = x / length exactly, no float32 rounding
    assert obs[0] == info["natural_observation"][0] / 0.5
    obs, *_, info = env.step(np.array([0.1]))
    assert obs.dtype == np.float64 and info["natural_action"].dtype == np.float64
    assert env.observation_space.contains(obs) and env.action_space.contains(np.array([0.1]))
    float32 = PiMDPWrapper(SpringMass())
    assert float32.observation_space.dtype == np.float32
    assert float32.reset(seed=0)[0].dtype == np.float32


def test_context_callables_with_and_without_the_env():
    inner = SpringMass(with_units=False)
    env = PiMDPWrapper(
        inner,
        units=SPRING_UNITS,
        context=lambda e: {"mass": e.mass, "stiffness": 2.0, "length": 1.0},
    )
    assert env.context["mass"] == 1.0
    inner.mass = 5.0
    env.reset(seed=0)
    assert env.context["mass"] == 5.0
    with pytest.raises(TypeError, match="needs 2 arguments"):
        PiMDPWrapper(inner, units=SPRING_UNITS, context=lambda a, b: {})
