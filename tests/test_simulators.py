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
