"""The contextual cart-pole: MuJoCo physics rewritten per context, context API, reward, units."""

import math
import warnings
from fractions import Fraction

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import pi_mdp
from pi_mdp.envs.cartpole import ContextualCartpoleEnv, observation_from_qpos_qvel

ID = "pi_mdp/CartpoleSwingup-v0"
NOMINAL = ContextualCartpoleEnv.nominal_context


def pole_id(env):
    return env.model.body("pole_1").id


def cart_id(env):
    return env.model.body("cart").id


# --------------------------------------------------------------------------- API checkers


def test_gymnasium_and_sb3_env_checkers():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # non-normalised action box, unbounded x and velocities
        check_env(gym.make(ID).unwrapped)
        sb3_check_env(ContextualCartpoleEnv(), warn=True)


def test_registered_env_spaces_and_time_limit():
    env = gym.make(ID)
    assert env.spec.max_episode_steps == 200
    assert env.unwrapped.dt == pytest.approx(0.05)
    assert env.action_space.shape == (1,) and env.action_space.high[0] == 10.0
    obs, info = env.reset(seed=0)
    assert obs.shape == (5,) and obs.dtype == np.float32
    assert info["context"] == NOMINAL
    steps, truncated = 0, False
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated and obs.dtype == np.float32 and 0.0 <= reward <= 1.0
        steps += 1
    assert steps == 200


# --------------------------------------------------------------------------- physics


def measured_period(context, periods=4.0, amplitude=0.05):
    """Period of small oscillations hanging down, from zero crossings of sin θ (zero force)."""
    env = ContextualCartpoleEnv(context=context)
    env.reset(seed=0)
    env.state = np.array([0.0, np.pi + amplitude, 0.0, 0.0])
    estimate = 2 * np.pi * math.sqrt(2 * context.get("pole_length", 1.0) / (3 * env._context["g"]))
    s = [math.sin(env.state[1])]
    for _ in range(int(periods * estimate / env.dt) + 2):
        s.append(env.step(np.zeros(1))[0][2])
    s = np.asarray(s, dtype=np.float64)
    i = np.nonzero(np.sign(s[:-1]) != np.sign(s[1:]))[0]
    t = (i + s[i] / (s[i] - s[i + 1])) * env.dt  # linearly interpolated crossing times
    assert len(t) >= 5
    return 2 * (t[-1] - t[0]) / (len(t) - 1), env


def analytic_period(env):
    """Linearised free-cart pendulum about θ = π from the compiled model's masses and inertia."""
    m, M = env.model.body_mass[pole_id(env)], env.model.body_mass[cart_id(env)]
    d = env.model.body_ipos[pole_id(env)][2]  # hinge -> pole centre of mass
    inertia = env.model.body_inertia[pole_id(env)].max() + m * d**2  # about the hinge
    g = -env.model.opt.gravity[2]
    omega2 = m * g * d / (inertia - m**2 * d**2 / (M + m))
    return 2 * np.pi / math.sqrt(omega2)


@pytest.mark.parametrize(
    "context",
    [
        {},
        {"pole_length": 4.0},
        {"g": 4 * 9.81},
        {"pole_mass": 1.0},
        {"cart_mass": 0.2, "pole_mass": 0.5},
    ],
)
def test_small_oscillation_period_matches_the_compiled_model(context):
    period, env = measured_period(context)
    assert period == pytest.approx(analytic_period(env), rel=5e-3)


def test_period_scales_like_sqrt_length_over_g():
    heavy = {"cart_mass": 100.0}
    base, _ = measured_period(heavy)
    longer, _ = measured_period({**heavy, "pole_length": 4.0})
    stronger, _ = measured_period({**heavy, "g": 4 * 9.81})
    assert longer / base == pytest.approx(2.0, rel=0.03)
    assert stronger / base == pytest.approx(0.5, rel=0.03)
    # heavy cart ≈ fixed pivot: a uniform rod's 2π √(2l / 3g), up to the capsule's end caps
    assert base == pytest.approx(2 * np.pi * math.sqrt(2 / (3 * 9.81)), rel=0.03)


def cart_speed_after_push(context, force=10.0):
    env = ContextualCartpoleEnv(context=context)
    env.reset(seed=0)
    env.state = np.array([0.0, np.pi, 0.0, 0.0])  # hanging at rest
    obs, *_ = env.step(np.array([force], dtype=np.float32))
    return float(obs[3]), env


@pytest.mark.parametrize(
    "context", [{}, {"pole_mass": 1.0}, {"cart_mass": 5.0}, {"pole_mass": 2.0, "cart_mass": 0.5}]
)
def test_push_response_depends_on_both_masses(context):
    """Hanging at rest, F = (M + m - m² d² / I) ẍ at first: a uniform rod gives M + m/4."""
    speed, env = cart_speed_after_push(context)
    m, M = env.model.body_mass[pole_id(env)], env.model.body_mass[cart_id(env)]
    d = env.model.body_ipos[pole_id(env)][2]
    inertia = env.model.body_inertia[pole_id(env)].max() + m * d**2
    effective_mass = M + m - m**2 * d**2 / inertia
    assert speed == pytest.approx(10.0 * env.dt / effective_mass, rel=0.02)


def test_masses_change_the_dynamics():
    nominal, _ = cart_speed_after_push({})
    assert abs(cart_speed_after_push({"pole_mass": 1.0})[0] - nominal) > 0.05 * nominal
    assert abs(cart_speed_after_push({"cart_mass": 2.0})[0] - nominal) > 0.05 * nominal


@pytest.mark.parametrize("length", [0.05, 0.5, 1.0, 4.0, 10.0])
def test_model_holds_the_context_and_pole_mass_is_independent_of_length(length):
    env = ContextualCartpoleEnv(context={"pole_length": length, "pole_mass": 0.3, "g": 3.0})
    assert env.model.body_mass[pole_id(env)] == pytest.approx(0.3)
    assert env.model.body_mass[cart_id(env)] == pytest.approx(1.0)
    assert env.model.body_ipos[pole_id(env)][2] == pytest.approx(length / 2)
    np.testing.assert_allclose(env.model.opt.gravity, [0.0, 0.0, -3.0])
    env.set_context(pole_mass=0.7, cart_mass=2.5)
    assert env.model.body_mass[pole_id(env)] == pytest.approx(0.7)
    assert env.model.body_mass[cart_id(env)] == pytest.approx(2.5)


def test_theta_zero_is_upright_and_force_pushes_along_x():
    env = ContextualCartpoleEnv()
    env.reset(seed=0)
    env.state = np.array([0.2, 0.3, 0.0, 0.0])
    tip = env.data.geom_xpos[env.model.geom("pole_1").id]  # pole centre
    np.testing.assert_allclose(tip[[0, 2]], [0.2 + 0.5 * math.sin(0.3), 1 + 0.5 * math.cos(0.3)])
    env.state = np.array([0.0, 0.0, 0.0, 0.0])
    obs, *_ = env.step(np.array([5.0], dtype=np.float32))
    assert obs[0] > 0 and obs[3] > 0 and obs[4] < 0  # cart right, upright pole falls back
    np.testing.assert_allclose(env.data.ctrl, [0.5])
    env.step(np.array([50.0], dtype=np.float32))
    np.testing.assert_allclose(env.data.ctrl, [1.0])  # clipped to 10 N
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], dtype=np.float32))


def test_set_context_keeps_the_state_and_rebuilds_only_on_change():
    env = ContextualCartpoleEnv()
    env.reset(seed=1)
    state, model = env.state, env.model
    env.set_context(**NOMINAL)
    assert env.model is model
    env.set_context(pole_length=2.0)
    assert env.model is not model
    np.testing.assert_array_equal(env.state, state)
    assert env.model.dof_damping.min() > 0
    undamped = ContextualCartpoleEnv(joint_damping=False)
    undamped.set_context(g=3.0)
    np.testing.assert_array_equal(undamped.model.dof_damping, 0.0)


def test_observation_from_qpos_qvel_is_batched_and_matches_step():
    env = ContextualCartpoleEnv()
    env.reset(seed=3)
    obs, *_ = env.step(np.array([2.0], dtype=np.float32))
    np.testing.assert_allclose(
        observation_from_qpos_qvel(env.data.qpos, env.data.qvel), obs, atol=1e-6
    )
    qpos = np.random.default_rng(0).normal(size=(3, 7, 2))
    qvel = np.random.default_rng(1).normal(size=(3, 7, 2))
    batch = observation_from_qpos_qvel(qpos, qvel)
    assert batch.shape == (3, 7, 5)
    np.testing.assert_allclose(batch[..., 1] ** 2 + batch[..., 2] ** 2, 1.0)
    np.testing.assert_array_equal(batch[..., [0, 3, 4]], np.concatenate([qpos[..., :1], qvel], -1))


# --------------------------------------------------------------------------- context API


def test_context_validation_names_field_and_value():
    env = ContextualCartpoleEnv()
    with pytest.raises(ValueError, match="bogus"):
        env.set_context(bogus=1.0)
    with pytest.raises(ValueError, match="bogus"):
        gym.make(ID, context={"bogus": 1})
    with pytest.raises(ValueError, match=r"pole_length=-1\.0"):
        env.set_context(pole_length=-1.0)
    with pytest.raises(ValueError, match=r"cart_mass=1000\.0"):
        gym.make(ID, context={"cart_mass": 1000.0})
    with pytest.raises(ValueError, match=r"g=nan"):
        env.set_context(g=float("nan"))
    assert env.get_context() == NOMINAL


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"start": "upright"}, "start"),
        ({"init_std": -0.1}, "init_std"),
        ({"init_std": float("nan")}, "init_std"),
        ({"cost_width": 0.0}, "cost_width"),
        ({"cost_width": "wide"}, "cost_width"),
    ],
)
def test_bad_constructor_args(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ContextualCartpoleEnv(**kwargs)


def test_reset_options_change_the_context_and_start():
    env = gym.make(ID)
    _, info = env.reset(seed=0, options={"context": {"pole_length": 2.0, "cart_mass": 3.0}})
    assert info["context"]["pole_length"] == 2.0 and info["context"]["cart_mass"] == 3.0
    assert env.unwrapped.model.body_ipos[pole_id(env.unwrapped)][2] == pytest.approx(1.0)
    _, info = env.reset(seed=0)
    assert info["context"]["pole_length"] == 2.0  # the context persists
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"start": "sideways"})
    cosines = [env.reset(seed=s, options={"start": "uniform"})[0][1] for s in range(30)]
    assert min(cosines) < -0.5 and max(cosines) > 0.5


# --------------------------------------------------------------------------- start, seeding


def rollout(seed, steps=50):
    env = gym.make(ID)
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(7).uniform(-10, 10, size=(steps, 1)).astype(np.float32)
    out = [obs] + [env.step(a)[0] for a in actions]
    return np.array(out)


def test_same_seed_same_trajectory():
    np.testing.assert_array_equal(rollout(5), rollout(5))
    assert not np.array_equal(rollout(5), rollout(6))


def test_swingup_start_hangs_down_with_small_noise():
    env = ContextualCartpoleEnv()
    starts = np.array([env.reset(seed=s)[0] for s in range(50)])
    assert np.all(starts[:, 1] < -0.95)
    assert 0.03 < starts[:, 0].std() < 0.3 and 0.03 < starts[:, 3].std() < 0.3
    quiet = ContextualCartpoleEnv(init_std=0.0)
    np.testing.assert_allclose(quiet.reset(seed=0)[0], [0.0, -1.0, 0.0, 0.0, 0.0], atol=1e-7)


# --------------------------------------------------------------------------- reward


def tip_reward(x, theta, length, width):
    d2 = (x + length * np.sin(theta)) ** 2 + (length * np.cos(theta) - length) ** 2
    return np.exp(-0.5 * d2 / (length * width) ** 2)


@pytest.mark.parametrize(("length", "width"), [(1.0, 0.5), (0.3, 0.5), (4.0, 0.25)])
def test_reward_is_the_tip_distance_reward(length, width):
    env = ContextualCartpoleEnv(context={"pole_length": length}, cost_width=width)
    assert env.reward_from_observation(env.reward_target) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    qpos = np.stack([rng.uniform(-2, 2, 200), rng.uniform(-np.pi, np.pi, 200)], -1)
    qvel = rng.normal(0, 3, (200, 2))
    rewards = env.reward_from_observation(observation_from_qpos_qvel(qpos, qvel))
    assert np.all((rewards >= 0) & (rewards <= 1))
    np.testing.assert_allclose(
        rewards, tip_reward(qpos[:, 0], qpos[:, 1], length, width), rtol=1e-12
    )
    np.testing.assert_allclose(env.reward_weight, env.reward_weight.T)
    assert np.linalg.eigvalsh(env.reward_weight).min() > -1e-12


def test_step_reward_matches_the_state():
    env = ContextualCartpoleEnv()
    env.reset(seed=2)
    for a in (10.0, -10.0, 3.0):
        _, reward, *_ = env.step(np.array([a], dtype=np.float32))
        x, theta = env.data.qpos
        assert reward == pytest.approx(tip_reward(x, theta, 1.0, 0.5), rel=1e-9)
    env.state = np.zeros(4)
    assert env.reward_from_observation(observation_from_qpos_qvel(np.zeros(2), np.zeros(2))) == 1.0


# --------------------------------------------------------------------------- units, Π


def test_units_resolve_to_the_corrected_groups():
    basis = pi_mdp.UnitSpec.from_dict(gym.make(ID).unwrapped.metadata["units"]).basis
    half = Fraction(1, 2)
    expected = {
        "x": {"pole_length": -1},
        "cos_theta": {},
        "sin_theta": {},
        "x_dot": {"pole_length": -half, "g": -half},
        "theta_dot": {"pole_length": half, "g": -half},
        "force": {"pole_mass": -1, "g": -1},
    }
    assert {k: dict(v.exponents) for k, v in basis.groups.items()} == expected
    assert [dict(g.exponents) for g in basis.context_groups] == [{"cart_mass": 1, "pole_mass": -1}]


def pi_rollout(context, state, steps=60, joint_damping=False):
    env = pi_mdp.PiMDPWrapper(gym.make(ID, context=context, joint_damping=joint_damping))
    env.reset(seed=0)
    env.unwrapped.state = state
    k = env.transform.observation_scale(env.context)
    obs = [env.unwrapped._obs64() * k]
    actions = 0.5 * np.sin(np.arange(steps) / 5.0)[:, None].astype(np.float32)
    obs += [env.step(a)[0] for a in actions]
    return np.array(obs, dtype=np.float64)


@pytest.mark.parametrize(("joint_damping", "atol"), [(False, 1e-6), (True, 1e-3)])
def test_pi_trajectory_invariant_under_mass_scaling(joint_damping, atol):
    """Scaling both masses keeps cart_mass/pole_mass: Π trajectories agree (DESIGN §7), exactly
    without the XML's joint damping (a dimensional constant outside the context)."""
    state = np.array([0.1, 2.5, -0.2, 0.3])
    a = pi_rollout({"pole_mass": 0.1, "cart_mass": 1.0}, state, joint_damping=joint_damping)
    b = pi_rollout({"pole_mass": 0.3, "cart_mass": 3.0}, state, joint_damping=joint_damping)
    np.testing.assert_allclose(a, b, atol=atol)


@pytest.mark.parametrize(("joint_damping", "atol"), [(False, 1e-6), (True, 1e-3)])
def test_pi_trajectory_invariant_under_g_and_l_scaled_together(joint_damping, atol):
    """Keeping √(g/l) keeps the dimensionless step dt·√(g/l): Π trajectories agree."""
    kw = {"joint_damping": joint_damping}
    a = pi_rollout({"pole_length": 0.5, "g": 4.905}, np.array([0.05, 2.5, -0.1, 0.3]), **kw)
    b = pi_rollout({"pole_length": 1.0, "g": 9.81}, np.array([0.1, 2.5, -0.2, 0.3]), **kw)
    np.testing.assert_allclose(a, b, atol=atol)
    c = pi_rollout({"pole_length": 1.0, "g": 4.905}, np.array([0.1, 2.5, -0.1414, 0.2121]))
    assert np.abs(a - c).max() > 0.05  # changing √(g/l) changes the Π dynamics


# --------------------------------------------------------------------------- the pole's radius

# the nominal trajectory of the code before the pole_radius option (60 steps of 10 sin(0.3 t) N
# from reset(seed=0)), as float.hex: the default must stay bit for bit
NOMINAL_TRAJECTORY_END = [
    "-0x1.2cc3151a38740p-2",
    "-0x1.c89907e1f0421p-1",
    "-0x1.cf4da0682b1a5p-2",
    "-0x1.5fd2008913ba6p+1",
    "-0x1.613b1fe09bbc0p+2",
]


def _pole(env):
    geom = env.model.geom("pole_1").id
    return float(env.model.geom_size[geom][0]), env.model.body_inertia[pole_id(env)].copy()


@pytest.mark.parametrize("kwargs", [{}, {"pole_radius": 0.045}])
def test_default_and_fixed_radius_are_bit_for_bit_the_old_physics_at_the_nominal_context(kwargs):
    env = gym.make(ID, **kwargs).unwrapped
    env.reset(seed=0)
    for t in range(60):
        env.step(np.array([10 * np.sin(0.3 * t)], dtype=np.float32))
    assert [float(v).hex() for v in env._obs64()] == NOMINAL_TRAJECTORY_END


def test_default_radius_scales_with_the_length_so_the_inertia_scales_like_m_l2():
    nominal_radius, nominal_inertia = _pole(ContextualCartpoleEnv())
    assert nominal_radius == pytest.approx(0.045)
    radius, inertia = _pole(ContextualCartpoleEnv(context={"pole_length": 2.0}))
    assert radius == pytest.approx(0.09)  # geometric similarity: 0.045 l
    np.testing.assert_allclose(inertia, 4.0 * nominal_inertia, rtol=1e-12)  # ∝ m l², all axes


def test_fixed_radius_option_holds_the_radius_and_changes_the_inertia():
    fixed = gym.make(ID, pole_radius=0.045, context={"pole_length": 2.0}).unwrapped
    radius, inertia = _pole(fixed)
    assert radius == pytest.approx(0.045)
    _, scaled = _pole(ContextualCartpoleEnv(context={"pole_length": 2.0}))
    # half the scaled radius: the axial inertia (∝ m r² for a slender capsule) is about a
    # quarter, and the transverse one no longer 4 times the nominal (r is a fifth length)
    assert inertia[2] == pytest.approx(scaled[2] / 4.0, rel=0.01)
    assert abs(inertia[0] / scaled[0] - 1.0) > 0.03
    fixed.set_context(pole_length=0.5)
    assert _pole(fixed)[0] == pytest.approx(0.045)
    with pytest.raises(ValueError, match=r"pole_radius must be a finite number > 0, got -1\.0"):
        ContextualCartpoleEnv(pole_radius=-1.0)
