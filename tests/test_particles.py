"""Particle propagation (MC-PILCO's estimator): exact one-step moments, fixed-noise determinism,
gradients, the angle layout, and PiPILCO(propagation="particles")."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import pi_mdp
from pi_pilco import PiPILCO
from pi_pilco.angles import AngleLayout
from pi_pilco.gp import GPDynamicsModel
from pi_pilco.moments import gp_moment_match, propagate_step
from pi_pilco.particles import ParticleNoise, observations_of_states, particle_rollout

DT = torch.float64
FAST = dict(
    horizon=5, action_repeat=2, policy_iterations=3, gp_iterations=5, initial_state_samples=20
)


def _fitted_gp(seed=0, n=40, noise=0.01):
    """A GP on (x1, x2, u) -> Δ(x1, x2) of a smooth nonlinear map, fitted on n points."""
    g = np.random.default_rng(seed)
    x = g.normal(size=(n, 3))
    y = np.stack([0.3 * np.sin(x[:, 0]) + 0.2 * x[:, 2], 0.4 * np.cos(x[:, 1]) * x[:, 0]], 1)
    gp = GPDynamicsModel(3, 2, seed=seed)
    gp.fit(x, y + noise * g.normal(size=y.shape), iterations=30)
    return gp.moment_params()


def test_one_particle_step_has_the_exact_moments_of_the_gp_at_a_gaussian_input():
    # at a Gaussian state and a constant action, one step's mean and covariance are exact
    # under moment matching (gp0), so the particles must agree within Monte Carlo error
    params = _fitted_gp()
    m = torch.tensor([0.3, -0.2], dtype=DT)
    S = torch.tensor([[0.4, 0.1], [0.1, 0.3]], dtype=DT)
    u = 0.7

    def const_policy(o):
        return torch.full((o.shape[0], 1), u, dtype=DT)

    def const_moments(m_o, S_o):
        return torch.tensor([u], dtype=DT), torch.zeros(1, 1, dtype=DT), torch.zeros(2, 1, dtype=DT)

    with torch.no_grad():
        m1, S1 = propagate_step(m, S, const_moments, lambda a, b: gp_moment_match(params, a, b))
        n = 200_000
        states, _ = particle_rollout(m, S, const_policy, params, 1, ParticleNoise(5, n, 2))
    z1 = states[1]
    tol = 4.0 / math.sqrt(n)
    torch.testing.assert_close(z1.mean(0), m1, atol=tol, rtol=0)
    torch.testing.assert_close(torch.cov(z1.T), S1, atol=3 * tol, rtol=0)
    # the step moved the distribution more than the tolerance
    assert float((S1 - S).abs().max()) > 20 * tol


def test_the_initial_particles_are_drawn_from_the_initial_distribution():
    params = _fitted_gp()
    m = torch.tensor([1.0, -2.0], dtype=DT)
    S = torch.tensor([[0.5, 0.2], [0.2, 0.3]], dtype=DT)
    n = 100_000
    zero = torch.zeros((1, 1), dtype=DT)

    def policy(o):
        return zero.expand(o.shape[0], 1)

    states, _ = particle_rollout(m, S, policy, params, 0, ParticleNoise(1, n, 2))
    torch.testing.assert_close(states[0].mean(0), m, atol=4 / math.sqrt(n), rtol=0)
    torch.testing.assert_close(torch.cov(states[0].T), S, atol=0.01, rtol=0)
    # a singular covariance (one entry known exactly) is sampled too
    singular = torch.tensor([[0.5, 0.0], [0.0, 0.0]], dtype=DT)
    states, _ = particle_rollout(m, singular, policy, params, 0, ParticleNoise(1, 1000, 2))
    assert torch.equal(states[0][:, 1], torch.full((1000,), -2.0, dtype=DT))


def test_fixed_noise_gives_a_deterministic_differentiable_rollout():
    # noisy data: a well-conditioned (K + σ²I)⁻¹, so that finite differences are accurate
    # (at σ = 0.01 the variance k K⁻¹ k cancels to 1e-10, which swamps a difference at h=1e-6)
    params = _fitted_gp(seed=1, noise=0.3)
    w = torch.tensor([[0.5, -0.3]], dtype=DT, requires_grad=True)
    target = torch.tensor([0.5, 0.5], dtype=DT)

    def policy(o):
        return torch.tanh(o @ w.T)

    def cost(o):
        return 1 - torch.exp(-0.5 * ((o - target) ** 2).sum(-1))

    m, S = torch.zeros(2, dtype=DT), 0.1 * torch.eye(2, dtype=DT)

    def objective(seed=3):
        _, costs = particle_rollout(m, S, policy, params, 8, ParticleNoise(seed, 64, 2), cost)
        return costs.mean(1).sum()

    a, b = objective(), objective()
    assert torch.equal(a, b) and not torch.equal(a, objective(seed=4))
    (grad,) = torch.autograd.grad(objective(), w)
    direction = torch.tensor([[1.0, 2.0]], dtype=DT)
    h = 1e-6
    with torch.no_grad():
        w += h * direction
        up = objective()
        w -= 2 * h * direction
        down = objective()
        w += h * direction
    fd = (up - down) / (2 * h)
    assert float(grad.abs().sum()) > 0
    torch.testing.assert_close((grad * direction).sum(), fd, rtol=1e-5, atol=1e-9)
    # a longer horizon shares the noise of the shorter one's steps
    short = particle_rollout(m, S, policy, params, 3, ParticleNoise(3, 64, 2))[0]
    long = particle_rollout(m, S, policy, params, 6, ParticleNoise(3, 64, 2))[0]
    assert torch.equal(short, long[:4])
    with pytest.raises(ValueError, match="state_dim=3"):
        particle_rollout(m, S, policy, params, 2, ParticleNoise(3, 64, 3))


def test_observations_of_states_put_cos_and_sin_where_the_env_has_them():
    layout = AngleLayout.make(5, [(1, 2)])  # cart-pole: [x, cos θ, sin θ, ẋ, θ̇]
    z = torch.tensor([[0.3, 2.0, -1.0, 4.0], [0.0, -0.5, 0.2, 0.1]], dtype=DT)
    obs = observations_of_states(z, layout)
    expected = torch.stack([z[:, 0], torch.cos(z[:, 1]), torch.sin(z[:, 1]), z[:, 2], z[:, 3]], 1)
    assert torch.equal(obs, expected)
    np.testing.assert_allclose(layout.states_of(obs.numpy()), z.numpy(), atol=1e-15)
    assert observations_of_states(z, None) is z


def test_the_pointwise_cost_is_the_expected_cost_of_a_point():
    env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0", context={"m": 2.0, "l": 0.5}))
    model = PiPILCO("RBFPolicy", env, seed=0, **FAST)
    obs = torch.tensor([[0.8, 0.3, 0.5], [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=DT)
    zero = torch.zeros(3, 3, dtype=DT)
    expected = torch.stack([model.cost.expected_cost(o, zero) for o in obs])
    torch.testing.assert_close(model.cost.pointwise_cost(obs), expected, rtol=1e-12, atol=1e-14)
    assert float(model.cost.pointwise_cost(obs[2:])) < 1e-12  # upright at rest: no cost


def trained_particle_model(env, seed, n_particles, **kwargs):
    """A small PiPILCO with particles after 1 random and 2 learned episodes."""
    model = PiPILCO(
        "RBFPolicy",
        env,
        seed=seed,
        propagation="particles",
        n_particles=n_particles,
        policy_kwargs={"n_basis": 5},
        **FAST,
        **kwargs,
    )
    return model.learn(30)


@pytest.mark.parametrize("pi", [True, False])
def test_pilco_trains_with_particles_and_round_trips(tmp_path, pi):
    env = gym.make("pi_mdp/Pendulum-v0")
    env = pi_mdp.PiMDPWrapper(env) if pi else env
    model = trained_particle_model(env, seed=2, n_particles=16)
    assert [h["episodes"] for h in model.history] == [1, 2, 3]
    assert model.particle_seed is not None
    seed_after_first = model.history[1]["predicted_return"]
    assert math.isfinite(seed_after_first)
    with torch.no_grad():
        means, covs, costs = model.predict_trajectory()
    assert means.shape == (6, 3) and covs.shape == (6, 3, 3) and costs.shape == (5,)
    # the logged prediction is the objective's: the same fixed noise
    model.save(tmp_path / "m.zip")
    loaded = PiPILCO.load(tmp_path / "m.zip", env=env)
    assert loaded.particle_seed == model.particle_seed
    assert loaded.propagation == "particles" and loaded.n_particles == 16
    with torch.no_grad():
        again = loaded.predict_trajectory()
    for x, y in zip((means, covs, costs), again, strict=True):
        assert torch.equal(x, y)


def test_particle_training_is_deterministic_under_a_seed():
    def run():
        env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))
        return trained_particle_model(env, seed=7, n_particles=8)

    a, b = run(), run()
    assert a.particle_seed == b.particle_seed
    for x, y in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(x, y)


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"propagation": "sampling"}, "propagation"),
        ({"propagation": None}, "propagation"),
        ({"propagation": "particles", "n_particles": 1}, "n_particles"),
        ({"n_particles": 2.5}, "n_particles"),
    ],
)
def test_bad_propagation_settings_are_named(kwargs, named):
    env = gym.make("pi_mdp/Pendulum-v0")
    with pytest.raises(ValueError, match=named) as err:
        PiPILCO("RBFPolicy", env, **kwargs)
    assert repr(next(iter(v for k, v in kwargs.items() if k == named))) in str(err.value)


def test_particle_exploration_term_is_b_times_the_particles_cost_std():
    env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))
    model = trained_particle_model(env, seed=4, n_particles=32, cost_exploration=-0.2)
    with torch.no_grad():
        plain = model.predict_trajectory()[2]
        exploring = model.predict_trajectory(exploration=True)[2]
        noise = ParticleNoise(model.particle_seed, 32, model.state_dim)
        _, costs = particle_rollout(
            model.init_mean,
            model.init_cov,
            model.policy,
            model.dynamics.moment_params(),
            model.horizon,
            noise,
            model.cost.pointwise_cost,
        )
    torch.testing.assert_close(plain, costs.mean(1), rtol=1e-12, atol=0)
    torch.testing.assert_close(exploring, costs.mean(1) - 0.2 * costs.std(1), rtol=1e-12, atol=0)
    assert float((exploring - plain).abs().max()) > 0
