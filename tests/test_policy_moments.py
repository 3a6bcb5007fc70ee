"""The policies' moments at a Gaussian state against Monte Carlo, and the RBF + linear policy."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import pi_mdp  # noqa: F401  (registers the envs)
from pi_pilco import LinearPolicy, PiPILCO, RBFLinearPolicy, RBFPolicy

DT = torch.float64
N_MC = 400_000


def _spaces(D: int = 3, F: int = 1) -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-np.inf, np.inf, shape=(D,), dtype=np.float64)
    act = spaces.Box(-2.0, 2.0, shape=(F,), dtype=np.float32)
    return obs, act


def _random_rbf_linear(seed: int) -> RBFLinearPolicy:
    policy = RBFLinearPolicy(*_spaces(), n_basis=7)
    g = torch.Generator().manual_seed(seed)
    policy.initialise(torch.zeros(3, dtype=DT), torch.ones(3, dtype=DT), g)
    with torch.no_grad():
        policy.weights.copy_(torch.randn(policy.weights.shape, generator=g, dtype=DT))
        policy.A.copy_(torch.tensor([[0.7, -0.4, 1.1]], dtype=DT))
        policy.b.copy_(torch.tensor([0.3], dtype=DT))
    return policy


def _state(seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    m = 0.5 * torch.randn(3, generator=g, dtype=DT)
    a = torch.randn(3, 3, generator=g, dtype=DT)
    return m, 0.2 * a @ a.T + 0.05 * torch.eye(3, dtype=DT)


def test_unsquashed_moments_are_exact_against_monte_carlo() -> None:
    """RBF and linear parts have exact Gaussian moments, so their sum does too: mean, variance
    and Cov[x, ũ] agree with 400 000 samples to within a few standard errors."""
    policy = _random_rbf_linear(0).requires_grad_(False)
    m, S = _state(1)
    with torch.no_grad():
        M, V, C = policy.pre_squash_moments(m, S)
        g = torch.Generator().manual_seed(2)
        x = m + torch.randn(N_MC, 3, generator=g, dtype=DT) @ torch.linalg.cholesky(S).T
        u = policy.pre_squash(x)
    se = u.std() / N_MC**0.5
    assert abs(float(M[0] - u.mean())) < 5 * se
    assert float(V[0, 0]) == pytest.approx(float(u.var()), rel=1e-2)
    cov_xu = ((x - x.mean(0)) * (u - u.mean(0))).mean(0)
    torch.testing.assert_close(
        S @ C[:, 0], cov_xu, rtol=0, atol=float(5 * u.std() * x.std(0).max() / N_MC**0.5)
    )
    # the linear part is not negligible here: without it the moments would differ
    assert float((policy.A @ S @ policy.A.T)[0, 0]) > 0.1 * float(V[0, 0])


def test_with_zero_gain_it_is_the_rbf_policy() -> None:
    mixed = _random_rbf_linear(3)
    rbf = RBFPolicy(*_spaces(), n_basis=7)
    rbf.load_state_dict({k: v for k, v in mixed.state_dict().items() if k not in ("A", "b")})
    with torch.no_grad():
        mixed.A.zero_()
        mixed.b.zero_()
    m, S = _state(4)
    for a, b in zip(mixed.moment_match(m, S), rbf.moment_match(m, S), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    obs = torch.randn(5, 3, dtype=DT, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(mixed(obs), rbf(obs), rtol=0, atol=0)


def test_linear_part_alone_is_the_linear_policy() -> None:
    mixed = _random_rbf_linear(6)
    with torch.no_grad():
        mixed.weights.zero_()
    linear = LinearPolicy(*_spaces())
    linear.load_state_dict({"A": mixed.A.detach(), "b": mixed.b.detach()}, strict=False)
    m, S = _state(7)
    for a, b in zip(mixed.moment_match(m, S), linear.moment_match(m, S), strict=True):
        torch.testing.assert_close(a, b)


def test_initialisation_starts_without_linear_feedback() -> None:
    policy = RBFLinearPolicy(*_spaces(), n_basis=4)
    policy.A.data.fill_(1.0)
    policy.initialise(
        torch.zeros(3, dtype=DT), torch.ones(3, dtype=DT), torch.Generator().manual_seed(0)
    )
    assert float(policy.A.detach().abs().sum()) == 0.0
    assert float(policy.b.detach().abs().sum()) == 0.0
    assert float(policy.weights.detach().abs().sum()) > 0.0


def test_pilco_saves_and_loads_it(tmp_path) -> None:
    env = gym.make("pi_mdp/Pendulum-v0")
    model = PiPILCO(
        "RBFLinearPolicy", env, policy_kwargs={"n_basis": 5}, horizon=5, episode_steps=5,
        policy_iterations=3, gp_iterations=3, initial_state_samples=10, seed=0,
    )  # fmt: skip
    model.learn(10)
    with torch.no_grad():
        model.policy.A.copy_(torch.tensor([[0.5, -1.0, 0.25]], dtype=DT))
    model.save(tmp_path / "model.zip")
    loaded = PiPILCO.load(tmp_path / "model.zip", env=env)
    assert isinstance(loaded.policy, RBFLinearPolicy)
    torch.testing.assert_close(loaded.policy.A, model.policy.A, rtol=0, atol=0)
    obs = np.array([-1.0, 0.2, 0.3], dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
