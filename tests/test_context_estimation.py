"""Online context estimation: pi_mdp.ContextEstimator, the wrapper's use of it, and
pi_pilco.GPContextEstimator (recovery of the pendulum's identifiable scales, identifiability,
bad input)."""

from __future__ import annotations

from collections.abc import Mapping

import gymnasium as gym
import numpy as np
import pytest
import torch

import pi_mdp
from pi_pilco import GPContextEstimator, PiPILCO, collect_pi_transitions, fit_pi_dynamics

NOMINAL = {"m": 1.0, "l": 1.0, "g": 10.0}


@pytest.fixture(scope="module")
def pendulum_gp() -> tuple[object, pi_mdp.PiTransform]:
    """A Π-GP of the pendulum fitted on random-torque episodes at the nominal context."""
    env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0", context=NOMINAL))
    inputs, targets = collect_pi_transitions(env, n_episodes=3, steps=100, seed=0)
    return fit_pi_dynamics(inputs, targets, iterations=60), env.transform


def natural_transitions(context: Mapping[str, float], steps: int, seed: int) -> list[tuple]:
    """Natural (obs, action, next obs) under uniformly random torques at ``context``."""
    env = gym.make("pi_mdp/Pendulum-v0", context=dict(context))
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        action = rng.uniform(-2.0, 2.0, size=1).astype(np.float32)
        nxt, *_ = env.step(action)
        out.append((obs, action, nxt))
        obs = nxt
    return out


def scales(context: Mapping[str, float]) -> tuple[float, float]:
    """The pendulum's identifiable scales: time √(l/g) and torque m·g·l."""
    return float(np.sqrt(context["l"] / context["g"])), context["m"] * context["g"] * context["l"]


def estimate_after(pendulum_gp, context, steps: int, **kwargs) -> GPContextEstimator:
    """The (m, l) estimator with g fixed after ``steps`` random-torque transitions; with the
    linear time scaling: the pendulum advances by one semi-implicit Euler step per control
    step, whose velocity increment is exactly linear in the step."""
    gp, transform = pendulum_gp
    kwargs = {"window": 60, "time_scaling": "linear", **kwargs}
    est = GPContextEstimator(
        gp,
        estimate=("m", "l"),
        fixed={"g": 10.0},
        transform=transform,
        training_context=NOMINAL,
        **kwargs,
    )
    est.reset(NOMINAL)
    for obs, action, nxt in natural_transitions(context, steps, seed=7):
        est.update(obs, action, nxt)
    return est


@pytest.mark.parametrize("truth", [(0.7, 1.3), (1.4, 0.6), (1.25, 1.25)])
def test_recovers_time_and_torque_scale_within_5_percent(pendulum_gp, truth):
    context = {"m": truth[0], "l": truth[1], "g": 10.0}
    est = estimate_after(pendulum_gp, context, 120)
    (t_hat, m_hat), (t_true, m_true) = scales(est.context), scales(context)
    assert abs(t_hat / t_true - 1) < 0.05
    assert abs(m_hat / m_true - 1) < 0.05
    assert est.context["g"] == 10.0  # fixed


def test_time_scaling_is_what_makes_the_estimate_right(pendulum_gp):
    """Without scaling the increments to the candidate's Π-step (dt·√(g/l) changes with l),
    the estimate of a long pendulum is off by far more than 5 %."""
    context = {"m": 1.4, "l": 0.6, "g": 10.0}
    est = estimate_after(pendulum_gp, context, 60, time_scaling="none")
    assert abs(scales(est.context)[1] / scales(context)[1] - 1) > 0.2


@pytest.mark.parametrize("time_scaling", ["midpoint", "linear"])
def test_both_time_scalings_recover_the_scales(pendulum_gp, time_scaling):
    context = {"m": 0.7, "l": 1.3, "g": 10.0}
    est = estimate_after(pendulum_gp, context, 120, time_scaling=time_scaling)
    for got, true in zip(scales(est.context), scales(context), strict=True):
        assert abs(got / true - 1) < 0.05


@pytest.mark.parametrize("dof", [None, 10.0, 3.0])
def test_transition_density_is_the_gaussian_or_student_t(pendulum_gp, dof):
    """Each transition's density is the product of its increments' Gaussian or Student-t
    densities (scipy's), and a misfit increment's weight in the score is
    ``(ν + 1)/(ν + z²)``."""
    from scipy import stats

    from pi_pilco.pi_likelihood import PiTransitionLikelihood

    est = _estimator_with_data(pendulum_gp)
    _, transform = pendulum_gp
    lik = PiTransitionLikelihood(
        est.likelihood.posterior, transform, est._est_idx, est._state_obs, NOMINAL, dof=dof
    )
    rng = np.random.default_rng(0)
    res = torch.as_tensor(rng.normal(size=(2, 5, 3)) * 0.3)
    var = torch.as_tensor(rng.uniform(0.01, 0.2, size=(2, 5, 3)))
    got = lik.transition_log_density(res, var).numpy()
    for b in range(2):
        for w in range(5):
            scale = np.sqrt(var[b, w].numpy())
            if dof is None:
                ref = stats.norm(0.0, scale).logpdf(res[b, w].numpy()).sum()
            else:
                ref = stats.t(dof, 0.0, scale).logpdf(res[b, w].numpy()).sum()
            assert got[b, w] == pytest.approx(ref, rel=1e-10)
    weights = lik.robust_weights(res, var)
    z2 = res**2 / var
    expected = torch.ones_like(z2) if dof is None else (dof + 1) / (dof + z2)
    torch.testing.assert_close(weights, expected)


def test_contexts_with_equal_phi_have_equal_likelihood(pendulum_gp):
    """√(l/g) and m·g·l decide Φ_Π: (1, 1, 10) and (0.25, 2, 20) are one Π-system."""
    gp, transform = pendulum_gp
    est = GPContextEstimator(
        gp, estimate=("m", "l", "g"), transform=transform, training_context=NOMINAL
    )
    for obs, action, nxt in natural_transitions({"m": 0.8, "l": 1.2, "g": 10.0}, 20, seed=3):
        est.update(obs, action, nxt)
    # a model-error variance well above the rounding of the GP's latent variance near its
    # data (α² − kᵀK⁻¹k, ~1e-10 of α² there), so that equality is tested, not rounding
    error = torch.log(torch.full((3,), 1e-4, dtype=torch.float64))

    def log_likelihood(context: list[float]) -> torch.Tensor:
        return est.log_likelihood(torch.log(torch.tensor(context, dtype=torch.float64)), error)

    one = log_likelihood([1.0, 1.0, 10.0])
    same = log_likelihood([0.25, 2.0, 20.0])
    other = log_likelihood([1.0, 2.0, 10.0])
    assert float(same) == pytest.approx(float(one), rel=1e-7)
    assert abs(float(other) - float(one)) > 1.0  # a different Π-system is distinguishable


class HoldPrior:
    """An estimator that never moves from its prior."""

    def __init__(self, prior: Mapping[str, float]) -> None:
        self._context = dict(prior)
        self.updates = 0

    def reset(self, prior: Mapping[str, float]) -> None:
        self._context = dict(prior)

    def update(self, observation, action, next_observation) -> dict[str, float]:
        self.updates += 1
        return dict(self._context)

    @property
    def context(self) -> dict[str, float]:
        return dict(self._context)


def test_wrapper_with_true_prior_and_no_update_acts_as_measured():
    context = {"m": 1.3, "l": 0.7, "g": 10.0}
    measured = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0", context=context))
    estimator = HoldPrior(context)
    estimated = pi_mdp.PiMDPWrapper(
        gym.make("pi_mdp/Pendulum-v0", context=context), context_estimator=estimator
    )
    a, info_a = measured.reset(seed=5)
    b, info_b = estimated.reset(seed=5)
    np.testing.assert_array_equal(a, b)
    assert info_b["context"] == info_a["context"]
    rng = np.random.default_rng(0)
    for _ in range(30):
        action = rng.uniform(-1.0, 1.0, size=1)
        a, ra, *_, ia = measured.step(action)
        b, rb, *_, ib = estimated.step(action)
        np.testing.assert_array_equal(a, b)
        assert ra == rb and ib["context"] == context
        np.testing.assert_array_equal(ia["natural_action"], ib["natural_action"])
    assert estimator.updates == 30


def test_wrapper_never_reads_the_env_context_with_an_estimator():
    """The prior, not the env's (unmeasured) context, maps the first observation."""
    env = gym.make("pi_mdp/Pendulum-v0", context={"m": 1.0, "l": 2.0, "g": 10.0})
    wrapped = pi_mdp.PiMDPWrapper(env, context_estimator=HoldPrior(NOMINAL))
    obs, info = wrapped.reset(seed=0)
    assert info["context"] == NOMINAL
    np.testing.assert_allclose(obs, info["natural_observation"] * [1.0, 1.0, np.sqrt(0.1)])


def test_wrapper_refuses_estimator_with_context_or_wrong_object():
    env = gym.make("pi_mdp/Pendulum-v0")
    with pytest.raises(ValueError, match="context_estimator replaces context="):
        pi_mdp.PiMDPWrapper(env, context=NOMINAL, context_estimator=HoldPrior(NOMINAL))
    with pytest.raises(TypeError, match="context_estimator must have reset"):
        pi_mdp.PiMDPWrapper(env, context_estimator=object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="context_prior is the prior of a context_estimator"):
        pi_mdp.PiMDPWrapper(env, context_prior=NOMINAL)
    with pytest.raises(ValueError, match=r"context_prior must name .* missing \['g'\]"):
        pi_mdp.PiMDPWrapper(
            env, context_estimator=HoldPrior(NOMINAL), context_prior={"m": 1.0, "l": 1.0}
        )


def test_estimator_refuses_a_natural_model():
    model = PiPILCO("RBFPolicy", gym.make("pi_mdp/Pendulum-v0"), seed=0)
    with pytest.raises(ValueError, match="trained on a natural env"):
        GPContextEstimator(model, estimate=("m",))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"estimate": ("mass",)}, r"\['mass'\] are not context variables"),
        ({"estimate": ("m",), "fixed": {"pole": 1.0}}, r"\['pole'\] are not context variables"),
        ({"estimate": ("m", "l"), "fixed": {"l": 1.0}}, r"\['l'\] are both estimated and fixed"),
        ({"estimate": ("m",), "window": 0}, "window must be an integer >= 1, got 0"),
        ({"estimate": ("m",), "window": 2.5}, "window must be an integer >= 1, got 2.5"),
        ({"estimate": ("m",), "window": True}, "window must be an integer >= 1, got True"),
        ({"estimate": ()}, "names no context variable"),
        ({"estimate": ("m",), "prior_std": 0.0}, "prior_std must be a positive number"),
        ({"estimate": ("m",), "max_step": -1.0}, "max_step must be a positive number, got -1.0"),
        ({"estimate": ("m",), "bounds": {"l": (0.5, 2.0)}}, "bounds for 'l', which is not"),
        ({"estimate": ("m",), "bounds": {"m": (2.0, 1.0)}}, r"bounds\['m'\] must be 0 < low"),
        ({"estimate": ("m",), "time_scaling": True}, "time_scaling must be one of .* got True"),
        ({"estimate": ("m",), "time_scaling": "cubic"}, "time_scaling must be one of"),
        ({"estimate": ("m",), "dof": 0.0}, "dof must be a positive number or None, got 0.0"),
        ({"estimate": ("m",), "dof": "t"}, "dof must be a positive number or None, got 't'"),
        ({"estimate": ("m",), "model_error": -1.0}, "model_error must be a positive number"),
    ],
)
def test_estimator_bad_input(pendulum_gp, kwargs, message):
    gp, transform = pendulum_gp
    with pytest.raises(ValueError, match=message):
        GPContextEstimator(gp, transform=transform, training_context=NOMINAL, **kwargs)


def test_likelihood_refuses_a_dimensional_angle_and_a_bad_model_error(pendulum_gp):
    """The midpoint's rotation of (cos, sin) inputs holds only for dimensionless inputs."""
    from pi_pilco.pi_likelihood import PiTransitionLikelihood

    est = _estimator_with_data(pendulum_gp)
    _, transform = pendulum_gp
    args = (est.likelihood.posterior, transform, est._est_idx, est._state_obs, NOMINAL)
    with pytest.raises(ValueError, match=r"angle_pairs \(0, 2\): the inputs are not dimensionless"):
        PiTransitionLikelihood(*args, angle_pairs=[(0, 2)])  # θ̇ scales with √(l/g)
    with pytest.raises(ValueError, match=r"model_error must be a positive number, got 0\.0"):
        PiTransitionLikelihood(*args, model_error=0.0)
    PiTransitionLikelihood(*args, angle_pairs=[(0, 1)])  # (cos θ, sin θ): accepted


def test_bare_gp_needs_transform_and_training_context(pendulum_gp):
    gp, _ = pendulum_gp
    with pytest.raises(ValueError, match="needs transform="):
        GPContextEstimator(gp, estimate=("m",))


def test_nonfinite_transitions_are_skipped_and_counted(pendulum_gp):
    gp, transform = pendulum_gp
    est = GPContextEstimator(gp, estimate=("m",), transform=transform, training_context=NOMINAL)
    obs = np.array([1.0, 0.0, 0.0])
    est.update(obs, np.array([np.nan]), obs)
    est.update(obs, np.array([0.5]), np.array([1.0, 0.0, np.inf]))
    assert est.diagnostics["skipped_nonfinite"] == 2
    assert est.diagnostics["transitions"] == 0
    assert est.context == NOMINAL


def test_estimate_outside_bounds_is_clipped_and_flagged(pendulum_gp):
    context = {"m": 1.6, "l": 1.0, "g": 10.0}
    est = estimate_after(pendulum_gp, context, 30, bounds={"m": (0.9, 1.1)})
    assert est.context["m"] == pytest.approx(1.1)
    assert est.diagnostics["clipped"] is True


def test_held_actions_make_one_transition(pendulum_gp):
    """With transition_steps=2 two env steps with one action make one GP transition; a new
    action inside the pair starts a new one."""
    gp, transform = pendulum_gp
    est = GPContextEstimator(
        gp, estimate=("m",), transform=transform, training_context=NOMINAL, transition_steps=2
    )
    env = gym.make("pi_mdp/Pendulum-v0")
    obs, _ = env.reset(seed=0)
    for action in (0.5, 0.5, -1.0, 0.3, 0.3, 0.3):
        nxt, *_ = env.step(np.array([action], dtype=np.float32))
        est.update(obs, np.array([action]), nxt)
        obs = nxt
    # pairs: (0.5, 0.5) -> 1; -1.0 alone is dropped when 0.3 starts; (0.3, 0.3) -> 2; a lone
    # 0.3 pends
    assert est.diagnostics["transitions"] == 2


def _estimator_with_data(pendulum_gp, steps: int = 12, **kwargs) -> GPContextEstimator:
    return estimate_after(pendulum_gp, {"m": 0.8, "l": 1.3, "g": 10.0}, steps, **kwargs)


@pytest.mark.parametrize(
    ("time_scaling", "dof", "frozen", "angles"),
    [
        ("midpoint", 10.0, False, False),
        ("midpoint", 10.0, True, False),
        ("midpoint", None, True, True),
        ("midpoint", 4.0, False, True),
        ("linear", None, False, False),
        ("linear", 10.0, True, False),
        ("none", 10.0, False, False),
    ],
)
def test_fisher_scoring_gradient_is_the_exact_gradient(
    pendulum_gp, time_scaling, dof, frozen, angles
):
    """The Fisher-scoring step's gradient equals autograd's gradient of the log posterior, and
    its curvature is symmetric positive definite, for every time scaling, the Gaussian and
    Student-t likelihoods, frozen and exact variances, and with an angle's (cos, sin) inputs
    rotated by the midpoint's advance. (A model error well above the rounding of the GP's
    latent variance near its data, whose derivatives differ by rounding between the two.)"""
    from pi_pilco.pi_likelihood import PiTransitionLikelihood

    est = _estimator_with_data(pendulum_gp)
    _, transform = pendulum_gp
    lik = PiTransitionLikelihood(
        est.likelihood.posterior,
        transform,
        est._est_idx,
        est._state_obs,
        NOMINAL,
        time_scaling=time_scaling,
        angle_pairs=[(0, 1)] if angles else (),
        dof=dof,
    )
    x, delta = est._data()
    x, delta = x[None], delta[None]
    mask = torch.ones(1, x.shape[1], dtype=torch.float64)
    log_prior = est._log_prior[None]
    error = torch.log(torch.full_like(est._log_error, 1e-3))
    params = torch.cat([est._theta + 0.1, error])[None]
    variance = lik.gp_variance(params, x, log_prior) if frozen else None
    value, grad, curvature, _ = lik.score(params, x, delta, mask, log_prior, variance)
    leaf = params.clone().requires_grad_(True)
    res, var, log_jac, _ = lik.terms(leaf, x, delta, log_prior, frozen=variance)
    ref = lik.log_posterior(leaf, res, var, log_jac, mask, log_prior)
    ref.sum().backward()
    assert float(value) == pytest.approx(float(ref.detach()), rel=1e-12)
    torch.testing.assert_close(grad, leaf.grad, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(curvature, curvature.mT)
    assert bool((torch.linalg.eigvalsh(curvature) > 0).all())


def test_midpoint_advances_the_inputs_along_the_prediction(pendulum_gp):
    """At the training context r = 1 and the midpoint is the GP's own prediction; elsewhere
    it is ``r·μ(x + ½(r-1)·μ(x))`` in Π units, evaluated here by hand."""
    from pi_pilco.gp.posterior import predictive

    est = _estimator_with_data(pendulum_gp, time_scaling="midpoint")
    lik = est.likelihood
    x, delta = est._data()
    log_prior = est._log_prior[None]
    error = torch.log(torch.full_like(est._log_error, 1e-3))[None]
    for m, l in ((1.0, 1.0), (0.8, 0.5), (1.3, 1.6)):
        log_context = torch.log(torch.tensor([m, l, 10.0], dtype=torch.float64))
        theta = log_context[None, :2]
        res, *_ = lik.terms(torch.cat([theta, error], 1), x[None], delta[None], log_prior)
        k = torch.exp(log_context @ lik.input_exp.mT)
        x_pi = x * k
        r = float(np.sqrt(1.0 / l))  # the Π-step dt·√(g/l) against the nominal one
        mean, _ = predictive(lik.posterior, x_pi, lik._centre)
        advance = torch.cat([mean.mT, torch.zeros(x.shape[0], 1, dtype=x.dtype)], 1)  # held action
        mid, _ = predictive(lik.posterior, x_pi + 0.5 * (r - 1.0) * advance, lik._centre)
        expected = delta * k[:3] - r * mid.mT
        torch.testing.assert_close(res[0], expected, rtol=1e-9, atol=1e-10)


def test_fisher_steps_are_independent_across_a_batch(pendulum_gp):
    """Batched episodes (the batched evaluation's use) give each episode's own result; masked
    rows are ignored."""
    est = _estimator_with_data(pendulum_gp)
    x, delta = est._data()
    w = x.shape[0]
    log_prior = est._log_prior[None]
    start = torch.cat([est._theta, est._log_error])[None]
    one, _ = est.likelihood.fisher_steps(
        start, x[None], delta[None], torch.ones(1, w), log_prior, 3
    )
    half, _ = est.likelihood.fisher_steps(
        start, x[None, : w // 2], delta[None, : w // 2], torch.ones(1, w // 2), log_prior, 3
    )
    mask = torch.ones(2, w, dtype=torch.float64)
    mask[1, w // 2 :] = 0.0
    x2 = torch.stack([x, torch.cat([x[: w // 2], torch.zeros_like(x[w // 2 :])])])
    d2 = torch.stack([delta, torch.cat([delta[: w // 2], torch.zeros_like(delta[w // 2 :])])])
    both, _ = est.likelihood.fisher_steps(
        start.expand(2, -1), x2, d2, mask, log_prior.expand(2, -1), 3
    )
    # equal up to the batched linear solve's rounding
    torch.testing.assert_close(both[0], one[0], rtol=1e-7, atol=1e-9)
    torch.testing.assert_close(both[1], half[0], rtol=1e-7, atol=1e-9)
    assert not torch.allclose(one, half)


def test_fisher_steps_never_return_a_worse_point(pendulum_gp):
    est = _estimator_with_data(pendulum_gp)
    x, delta = est._data()
    x, delta = x[None], delta[None]
    mask = torch.ones(1, x.shape[1], dtype=torch.float64)
    log_prior = est._log_prior[None]
    start = torch.cat([est._theta - 0.6, est._log_error])[None]

    def value(p: torch.Tensor) -> float:
        res, var, log_jac, _ = est.likelihood.terms(p, x, delta, log_prior)
        return float(est.likelihood.log_posterior(p, res, var, log_jac, mask, log_prior))

    previous = value(start)
    for iterations in (1, 2, 4):
        got = value(est.likelihood.fisher_steps(start, x, delta, mask, log_prior, iterations)[0])
        assert got >= previous
        previous = got


@pytest.mark.parametrize("keep", ["informative", "recent"])
def test_the_window_keeps_the_informative_transitions(pendulum_gp, keep):
    """Random torques identify the torque scale; transitions at rest with no torque do not.
    With a window of 20, keeping the informative transitions holds the estimate; keeping the
    recent ones leaves only rest, where the estimate drifts (truth m·g·l = 14 x 0.6)."""
    context = {"m": 1.4, "l": 0.6, "g": 10.0}
    est = estimate_after(pendulum_gp, context, 60, window=20, keep=keep)
    rest = np.array([-1.0, 0.0, 0.0])  # hanging down, at rest
    for _ in range(60):
        est.update(rest, np.zeros(1), rest)
    error = abs(scales(est.context)[1] / scales(context)[1] - 1)
    if keep == "informative":
        assert error < 0.05
    else:
        assert error > 0.1


def test_a_batch_of_episodes_estimates_each_as_alone(pendulum_gp):
    """start/step on two episodes give each the estimate the single-episode path gives."""
    gp, transform = pendulum_gp
    kwargs = {"estimate": ("m", "l"), "fixed": {"g": 10.0}, "window": 8, "iterations": 3}
    est = GPContextEstimator(gp, transform=transform, training_context=NOMINAL, **kwargs)
    contexts = [{"m": 0.7, "l": 1.3, "g": 10.0}, {"m": 1.4, "l": 0.6, "g": 10.0}]
    singles = []
    for c in contexts:
        est.reset(NOMINAL)
        for obs, action, nxt in natural_transitions(c, 20, seed=5):
            est.update(obs, action, nxt)
        singles.append(est.context)
    batch = est.start([NOMINAL, NOMINAL])
    runs = [natural_transitions(c, 20, seed=5) for c in contexts]
    for t in range(20):
        obs, act, nxt = (
            np.stack([np.asarray(r[t][k], dtype=np.float64) for r in runs]) for k in range(3)
        )
        if t == 7:
            obs[1, 0] = np.nan  # skipped and counted in that row only
        out = est.step(batch, obs, act, nxt)
    assert batch.skipped.tolist() == [0, 1]
    for k in ("m", "l"):
        assert out[0][k] == pytest.approx(singles[0][k], rel=1e-6)
        assert out[1][k] == pytest.approx(singles[1][k], rel=0.05)  # one transition fewer
    assert out[0]["g"] == 10.0


def test_uninformative_transitions_skip_the_refit_and_change_nothing(pendulum_gp):
    """Once the estimate has converged, a transition at rest (less informative than every kept
    one) is dropped without a refit: window and estimate stay bit for bit, and after 60
    random torques and 40 transitions at rest the estimate is the one that refits every
    update gives, with fewer refits."""
    context = {"m": 1.4, "l": 0.6, "g": 10.0}
    rest = np.array([-1.0, 0.0, 0.0])
    runs = {}
    for skip in (True, False):
        est = estimate_after(pendulum_gp, context, 60, window=10, skip_uninformative=skip)
        for _ in range(40):
            batch = est._batch
            before = (
                batch.params.clone(),
                batch.x.clone(),
                batch.mask.clone(),
                int(batch.refits[0]),
            )
            est.update(rest, np.zeros(1), rest)
            if skip and int(batch.refits[0]) == before[3]:  # skipped
                assert torch.equal(batch.params, before[0])
                assert torch.equal(batch.x, before[1]) and torch.equal(batch.mask, before[2])
        runs[skip] = (est.context, est.diagnostics)
    assert runs[False][1]["refits"] == 100
    assert runs[True][1]["refits"] < 80  # the skips happened
    assert runs[True][1]["transitions"] == 100
    for k in ("m", "l"):
        assert runs[True][0][k] == pytest.approx(runs[False][0][k], rel=1e-3)


def test_an_unconverged_estimate_is_refitted_even_for_an_uninformative_transition(pendulum_gp):
    """Before the estimate settles every update refits: skipping there would freeze an early,
    wrong estimate (a window of 3 fills after 3 transitions)."""
    gp, transform = pendulum_gp
    est = GPContextEstimator(
        gp,
        estimate=("m", "l"),
        fixed={"g": 10.0},
        window=3,
        transform=transform,
        training_context=NOMINAL,
    )
    est.reset(NOMINAL)
    for i, (obs, action, nxt) in enumerate(
        natural_transitions({"m": 1.4, "l": 0.6, "g": 10.0}, 8, 7)
    ):
        est.update(obs, action, nxt)
        if float(est._batch.last_move[0]) > 1e-3:
            assert est.diagnostics["refits"] == i + 1


def test_information_bound_bounds_the_information(pendulum_gp):
    """The GP-mean bound the estimator uses to skip refits without variances is above each
    transition's information with its frozen variance, at contexts away from the truth, and
    at the converged estimate (the only place it is used) within a factor of a few of it
    (else it would decide nothing); away from it the Student-t weights of the misfit
    increments make it loose."""
    est = estimate_after(pendulum_gp, {"m": 1.4, "l": 0.6, "g": 10.0}, 30, window=30)
    lik, batch = est.likelihood, est._batch
    x, delta, log_prior = batch.x[:, :30], batch.delta[:, :30], batch.log_prior
    for shift in (-0.4, 0.0, 0.3):
        params = batch.params.clone()
        params[:, :2] += shift
        params[:, 2:] -= 2.0  # a small model error: the variance's share is largest
        frozen = lik.gp_variance(params, x, log_prior)
        info = lik.data_score(
            params, x, delta, torch.ones(1, 30, dtype=torch.float64), log_prior, frozen
        )[3]
        bound = lik.information_bound(params, x, delta, log_prior)
        assert bool((bound >= info).all())
        if shift == 0.0:
            assert float((bound / info).median()) < 5.0
