"""Trigonometric state augmentation (gTrig) and the angle-aware propagation, against sampling."""

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces

from pi_pilco.angles import AngleLayout, initial_state_distribution
from pi_pilco.moments import (
    GPMomentParams,
    gp_moment_match,
    observation_moments,
    propagate_step,
    rollout,
    saturating_cost,
    trig_augment,
)
from pi_pilco.policies import RBFPolicy

DT = torch.float64
N_MC = 400_000


def _gaussian(D, scale, seed):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(D, D, generator=g, dtype=DT)
    m = torch.randn(D, generator=g, dtype=DT)
    return m, scale * (a @ a.T / D + 0.1 * torch.eye(D, dtype=DT)), g


def _samples(m, S, n, g):
    L = torch.linalg.cholesky(S)
    return m + torch.randn(n, len(m), generator=g, dtype=DT) @ L.T


def _mc_moments(x, y):
    """Mean and covariance of y and Cov[x, y] from joint samples."""
    xc, yc = x - x.mean(0), y - y.mean(0)
    n = len(x)
    return y.mean(0), yc.T @ yc / (n - 1), xc.T @ yc / (n - 1)


CARTPOLE = AngleLayout.make(5, [(1, 2)])


def test_layout_indices():
    assert CARTPOLE.state_dim == 4 and CARTPOLE.aug_dim == 6
    assert CARTPOLE.state_from_obs == (0, 1, 3, 4)
    assert CARTPOLE.angle_state == (1,)
    # augmented [x, θ, ẋ, θ̇, sin θ, cos θ] -> observation [x, cos θ, sin θ, ẋ, θ̇]
    assert CARTPOLE.obs_from_aug == (0, 5, 4, 2, 3)
    two = AngleLayout.make(6, [(4, 0), (1, 3)])  # sin before cos, interleaved
    assert two.state_from_obs == (1, 2, 4, 5) and two.angle_state == (2, 0)
    z = np.array([0.3, 0.7, -2.0, 5.0])  # θ_a = -2.0 at state 2, θ_b = 0.3 at state 0
    aug = np.concatenate([z, np.sin(z[[2, 0]]), np.cos(z[[2, 0]])])
    obs = aug[list(two.obs_from_aug)]
    np.testing.assert_allclose(obs, [np.sin(-2.0), np.cos(0.3), 0.7, np.sin(0.3), np.cos(-2.0), 5])
    np.testing.assert_allclose(two.states_of(obs[None]), z[None])
    for bad in ([(1, 1)], [(0, 5)], [(0, 1), (1, 2)], [], [(0,)]):
        with pytest.raises(ValueError):
            AngleLayout.make(5, bad)


@pytest.mark.parametrize(("D", "angles", "scale"), [(3, [1], 0.3), (4, [0, 2], 0.5), (4, [3], 2.0)])
def test_trig_augment_matches_monte_carlo(D, angles, scale):
    m, S, g = _gaussian(D, scale, seed=D + len(angles))
    M, V, C = trig_augment(m, S, angles)
    z = _samples(m, S, N_MC, g)
    th = z[:, angles]
    aug = torch.cat([z, torch.sin(th), torch.cos(th)], 1)
    mc_M, mc_V, mc_cross = _mc_moments(z, aug)
    tol = 4.0 / math.sqrt(N_MC) * (1 + float(S.diagonal().max()))
    torch.testing.assert_close(M, mc_M, atol=tol, rtol=0)
    torch.testing.assert_close(V, mc_V, atol=tol, rtol=0)
    # C = S^-1 Cov[z, x~] exactly (Stein's lemma), and V's first block row is S C
    torch.testing.assert_close(S @ C, mc_cross, atol=tol, rtol=0)
    torch.testing.assert_close(V[:D], S @ C, atol=1e-12, rtol=0)
    assert torch.equal(V, V.T)


def test_trig_augment_gradcheck():
    m, S, _ = _gaussian(3, 0.4, seed=7)
    A = torch.linalg.cholesky(S).clone().requires_grad_(True)
    m = m.clone().requires_grad_(True)

    def f(m, A):
        return trig_augment(m, A @ A.T, [0, 2])

    assert torch.autograd.gradcheck(f, (m, A))


def test_observation_moments_at_a_point_and_unwrapping():
    z = torch.tensor([0.2, 3.0, -0.5, 4.0], dtype=DT)
    m_o, S_o, _ = observation_moments(z, 1e-14 * torch.eye(4, dtype=DT), CARTPOLE)
    torch.testing.assert_close(
        m_o, torch.tensor([0.2, math.cos(3.0), math.sin(3.0), -0.5, 4.0], dtype=DT)
    )
    assert float(S_o.abs().max()) < 1e-12
    # a spinning pole: θ crosses ±π several times; states_of unwraps it
    theta = np.linspace(2.5, 12.0, 40)
    obs = np.stack([0 * theta, np.cos(theta), np.sin(theta), 0 * theta, 0 * theta + 3], 1)
    z = CARTPOLE.states_of(obs.astype(np.float32))
    np.testing.assert_allclose(z[:, 1], theta, atol=1e-6)
    z = CARTPOLE.states_of(obs, reference=np.array([2.5 - 4 * np.pi]))
    np.testing.assert_allclose(z[:, 1], theta - 4 * np.pi, atol=1e-9)


def test_initial_state_distribution_at_the_hanging_start():
    rng = np.random.default_rng(0)
    th = np.pi + 0.1 * rng.standard_normal(2000)  # straddles the ±π branch cut of atan2
    obs = np.stack([0.1 * rng.standard_normal(2000), np.cos(th), np.sin(th), 0 * th, 0 * th], 1)
    mean, cov = initial_state_distribution(obs, CARTPOLE)
    assert abs(mean[1] - np.pi) < 0.01 and abs(np.sqrt(cov[1, 1]) - 0.1) < 0.005
    # an upright start stays near 0
    th = 0.1 * rng.standard_normal(500)
    obs = np.stack([0 * th, np.cos(th), np.sin(th), 0 * th, 0 * th], 1)
    mean, cov = initial_state_distribution(obs, CARTPOLE)
    assert abs(mean[1]) < 0.02


def _policy_and_dynamics(seed=0):
    """A random RBF policy on cart-pole observations and a smooth 'GP mean' dynamics."""
    g = torch.Generator().manual_seed(seed)
    obs_space = spaces.Box(-np.inf, np.inf, (5,), np.float32)
    act_space = spaces.Box(-10.0, 10.0, (1,), np.float32)
    policy = RBFPolicy(obs_space, act_space, n_basis=8)
    policy.initialise(
        torch.tensor([0.0, -0.5, 0.3, 0.0, 0.0], dtype=DT), torch.ones(5, dtype=DT), g
    )
    with torch.no_grad():
        policy.weights.mul_(10.0)  # make the policy matter
    n = 12
    X = torch.randn(n, 6, generator=g, dtype=DT) * torch.tensor([0.5, 0.7, 0.7, 1, 2, 5])
    params = GPMomentParams(
        X=X,
        beta=0.3 * torch.randn(4, n, generator=g, dtype=DT),
        iK=None,  # deterministic: its moments are exact, so only the chaining is approximate
        lengthscales=torch.tensor([1.0, 1.5, 1.5, 2.0, 4.0, 8.0], dtype=DT).expand(4, 6),
        signal_variance=torch.ones(4, dtype=DT),
    )

    def f(x):  # the network's value at a batch of inputs
        d = (x[:, None, :] - X) / params.lengthscales[0]
        return torch.exp(-0.5 * (d * d).sum(-1)) @ params.beta.T

    return policy, params, f


def test_angle_propagation_step_matches_monte_carlo_at_small_covariance():
    policy, params, f = _policy_and_dynamics()
    m = torch.tensor([0.1, 2.8, -0.3, 1.5], dtype=DT)
    _, S, g = _gaussian(4, 1e-3, seed=3)
    with torch.no_grad():
        m1, S1 = propagate_step(
            m, S, policy.moment_match, lambda a, b: gp_moment_match(params, a, b), CARTPOLE
        )
        z = _samples(m, S, N_MC, g)
        o = torch.cat([z[:, :1], torch.cos(z[:, 1:2]), torch.sin(z[:, 1:2]), z[:, 2:]], 1)
        u = policy(o)
        z1 = z + f(torch.cat([o, u], 1))
    mc_m, mc_S, _ = _mc_moments(z, z1)
    scale = float(mc_S.diagonal().max())
    assert float((mc_S - S).abs().max()) > 0.1 * scale  # the step changes the distribution
    torch.testing.assert_close(m1, mc_m, atol=0.01 * math.sqrt(scale), rtol=0)
    torch.testing.assert_close(S1, mc_S, atol=0.01 * scale, rtol=0)


def test_angle_rollout_runs_and_differentiates():
    policy, params, _ = _policy_and_dynamics(seed=1)
    m0 = torch.tensor([0.0, math.pi, 0.0, 0.0], dtype=DT)
    S0 = 0.01 * torch.eye(4, dtype=DT)
    target = torch.tensor([0.0, 1.0, 0.0, 0.0, 0.0], dtype=DT)

    def cost(m, S):
        return saturating_cost(m, S, target, torch.eye(5, dtype=DT))

    def run(ckpt):
        policy.zero_grad()
        means, covs, costs = rollout(
            m0,
            S0,
            policy.moment_match,
            lambda a, b: gp_moment_match(params, a, b),
            6,
            cost=cost,
            checkpoint=ckpt,
            layout=CARTPOLE,
        )
        costs.sum().backward()
        return means, covs, costs, policy.weights.grad.clone()

    a, b = run(False), run(True)
    assert a[0].shape == (7, 4) and a[1].shape == (7, 4, 4) and a[2].shape == (6,)
    assert torch.isfinite(a[3]).all() and float(a[3].abs().sum()) > 0
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y)
    for S in a[1]:
        assert float(torch.linalg.eigvalsh(S.detach()).min()) > -1e-10
