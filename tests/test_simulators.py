"""The batched simulators reproduce the single envs step by step, for every context row."""

import gymnasium as gym
import numpy as np
import pytest

from benchmarks.simulators import BatchCartpole, BatchPendulum

CASES = [
    (BatchPendulum, "pi_mdp/Pendulum-v0", [{}, {"m": 1.4, "l": 0.6}]),
    (BatchCartpole, "pi_mdp/CartpoleSwingup-v0", [{}, {"pole_mass": 0.05, "pole_length": 1.5}]),
]


@pytest.mark.parametrize(("cls", "env_id", "contexts"), CASES)
def test_batch_matches_env(cls, env_id, contexts):
    sim = cls(contexts, n_episodes=2, seed=3)
    sim.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(60, sim.batch, 1)) * sim.action_high
    for row in range(sim.batch):
        env = gym.make(env_id, context=contexts[row // 2]).unwrapped
        env.reset(seed=0)
        obs0 = sim.observe()[row]
        if cls is BatchPendulum:
            env.state = np.array([np.arctan2(obs0[1], obs0[0]), obs0[2]])
        else:
            qpos, qvel = sim._qpos_qvel()
            env.set_state(qpos[row], qvel[row])
        trajectory = []
        for t in range(60):
            obs, reward, *_ = env.step(actions[t, row].astype(np.float32))
            trajectory.append((obs, reward))
        replay = cls(contexts, n_episodes=2, seed=3)
        replay.reset()
        for t in range(60):
            replay.step(actions[t])
            obs_b = replay.observe()
            np.testing.assert_allclose(obs_b[row], trajectory[t][0], atol=2e-5)
            assert replay.reward(obs_b)[row] == pytest.approx(trajectory[t][1], abs=1e-5)


def test_same_initial_states_at_every_context():
    sim = BatchCartpole([{}, {"pole_length": 1.3}], n_episodes=4, seed=1)
    sim.reset()
    obs = sim.observe()
    np.testing.assert_array_equal(obs[:4], obs[4:])


# ------------------------------------------------ the evaluator and the wrapper, side by side

PI_CASES = [
    ("pi_mdp/Pendulum-v0", [{"m": 1.0, "l": 1.0}, {"m": 2.5, "l": 0.6, "g": 9.0}]),
    ("pi_mdp/CartpoleSwingup-v0", [{}, {"pole_mass": 0.3, "pole_length": 0.6, "cart_mass": 2.0}]),
]


def _policy_of(amplitude):
    """A fixed nonlinear Π policy, large enough to hit the actuator limits at some states."""

    def pi_policy(obs_pi):
        obs_pi = np.asarray(obs_pi, dtype=np.float64)
        weights = np.linspace(-2.0, 3.0, obs_pi.shape[-1])
        return amplitude * np.tanh(obs_pi @ weights + 0.3)[..., None]

    return pi_policy


@pytest.mark.parametrize(("env_id", "contexts"), PI_CASES)
def test_batched_evaluator_and_wrapped_env_take_the_same_pi_steps(env_id, contexts, monkeypatch):
    """benchmarks.evaluation.evaluate and PiMDPWrapper compose Φ_Π, the policy, Φ_Π⁻¹ and the
    clip the same way: on the evaluator's states, the wrapped env sees the same Π observations
    and sends the same natural actions (up to the env's float32 observations)."""
    import benchmarks.evaluation as evaluation
    from pi_mdp import PiMDPWrapper, PiTransform

    base = evaluation.SIMULATORS[env_id]
    seen_states, sent_actions, policy_inputs = [], [], []

    class Recording(base):  # records the state before each step and the action it gets
        def step(self, action):
            if base is BatchPendulum:
                seen_states.append(np.stack([self.theta, self.theta_dot], axis=-1))
            else:
                seen_states.append(np.concatenate(self._qpos_qvel(), axis=-1))
            sent_actions.append(np.array(action, dtype=np.float64))
            super().step(action)

    # 1.5 times the Π actuator limit at the first context: clipped at some states only
    _pi_policy = _policy_of(1.5 * PiMDPWrapper(gym.make(env_id)).action_space.high[0])

    def policy(obs_pi):
        policy_inputs.append(np.array(obs_pi))
        return _pi_policy(obs_pi)

    monkeypatch.setitem(evaluation.SIMULATORS, env_id, Recording)
    steps, n_episodes = 25, 2
    transform = PiTransform(gym.make(env_id).unwrapped.metadata["units"])
    evaluation.evaluate(
        policy, env_id, contexts, n_episodes=n_episodes, steps=steps, transform=transform
    )
    states, actions, inputs = map(np.stack, (seen_states, sent_actions, policy_inputs))
    high = Recording.action_high[0]
    assert np.any(np.abs(actions) == high) and np.any(np.abs(actions) < high)  # clip exercised

    for row in range(len(contexts) * n_episodes):
        env = PiMDPWrapper(gym.make(env_id, context=contexts[row // n_episodes]))
        env.reset(seed=0)
        inner = env.unwrapped
        for t in range(steps):
            if base is BatchPendulum:
                inner.state = states[t, row].copy()
                natural_obs = inner._obs()
            else:
                inner.set_state(states[t, row, :2], states[t, row, 2:])
                natural_obs = inner._obs64().astype(np.float32)
            obs_pi = env.observation_to_pi(natural_obs)
            np.testing.assert_allclose(obs_pi, inputs[t, row], rtol=2e-6, atol=1e-6)
            *_, info = env.step(_pi_policy(obs_pi))
            np.testing.assert_allclose(
                info["natural_action"], actions[t, row], rtol=2e-5, atol=1e-5
            )
            # on the evaluator's own float64 Π observation, the wrapper's Φ_Π⁻¹ and clip agree
            # to rounding (the per-row scales are exp(E log c), the one-context ones powers)
            same_input = env.policy_step.action_from_pi(_pi_policy(inputs[t, row]))
            np.testing.assert_allclose(same_input, actions[t, row], rtol=1e-13, atol=0)


def test_the_batched_reward_is_the_envs_reward_row_by_row():
    """One definition of the reward: a W per row gives, row by row, the env's reward."""
    from pi_mdp.envs.base import saturating_reward

    sim = BatchCartpole([{}, {"pole_length": 0.5}], n_episodes=3, seed=0)
    sim.reset()
    obs = sim.observe() + np.random.default_rng(0).normal(scale=0.3, size=(6, 5))
    rewards = sim.reward(obs)
    for row in range(6):
        env = gym.make("pi_mdp/CartpoleSwingup-v0", context=sim.contexts[row // 3]).unwrapped
        assert rewards[row] == env.reward_from_observation(obs[row])
        assert rewards[row] == saturating_reward(obs[row], env.reward_target, env.reward_weight)


def test_the_fixed_radius_grid_simulates_the_env_with_that_radius():
    """The cart-pole's length_fixed_radius grid carries pole_radius=0.045 to the batched
    simulator: row by row the same steps as the single env with that radius, and other
    steps than the default env's at a short pole. The pendulum has no such grid."""
    from benchmarks.grids import make_grid

    grid = make_grid("pi_mdp/CartpoleSwingup-v0", "length_fixed_radius")
    assert grid.env_options == {"pole_radius": 0.045} and grid.shape == (21,)
    assert make_grid("pi_mdp/CartpoleSwingup-v0", "length").env_options == {}
    short = [c for c in grid.contexts if c["pole_length"] == pytest.approx(0.5)]
    runs = {}
    for options in ({}, grid.env_options):
        sim = BatchCartpole(short, n_episodes=1, seed=3, env_options=options)
        sim.reset()
        env = gym.make("pi_mdp/CartpoleSwingup-v0", context=short[0], **options).unwrapped
        env.reset(seed=0)
        qpos, qvel = sim._qpos_qvel()
        env.set_state(qpos[0], qvel[0])
        for t in range(40):
            action = np.array([[8.0 * np.sin(0.4 * t)]])
            sim.step(action)
            obs, *_ = env.step(action[0].astype(np.float32))
            np.testing.assert_allclose(sim.observe()[0], obs, atol=2e-5)
        runs[bool(options)] = sim.observe()[0]
    assert np.abs(runs[True] - runs[False]).max() > 1e-3
    with pytest.raises(ValueError, match=r"'length_fixed_radius' applies to .*CartpoleSwingup"):
        make_grid("pi_mdp/Pendulum-v0", "length_fixed_radius")
