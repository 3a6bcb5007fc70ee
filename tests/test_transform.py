"""Φ_Π and Φ_Π⁻¹: values, round trips, batching, torch gradients, bad contexts."""

import re

import numpy as np
import pytest
import torch

from pi_mdp import PiTransform, UnitSpec

SPEC = UnitSpec(
    observation={"cos_theta": "1", "sin_theta": "1", "theta_dot": "rad/s"},
    action={"torque": "N*m"},
    context={"m": "kg", "l": "m", "g": "m/s^2"},
)
CTX = {"m": 2.0, "l": 0.5, "g": 9.0}


def test_scale_vectors_match_the_physics():
    t = PiTransform(SPEC)
    np.testing.assert_allclose(t.observation_scale(CTX), [1.0, 1.0, np.sqrt(0.5 / 9.0)])
    np.testing.assert_allclose(t.action_scale(CTX), [1.0 / (2.0 * 0.5 * 9.0)])


def test_round_trips_numpy_and_torch():
    t = PiTransform(SPEC)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(7, 3))
    act = rng.normal(size=(7, 1))
    np.testing.assert_allclose(t.observation_from_pi(t.observation_to_pi(obs, CTX), CTX), obs)
    np.testing.assert_allclose(t.action_from_pi(t.action_to_pi(act, CTX), CTX), act)
    obs_t = torch.as_tensor(obs)
    back = t.observation_from_pi(t.observation_to_pi(obs_t, CTX), CTX)
    assert isinstance(back, torch.Tensor)
    torch.testing.assert_close(back, obs_t)


def test_batch_of_contexts_per_row_equals_one_at_a_time():
    t = PiTransform(SPEC)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(50, 3))
    ctx = rng.uniform(0.5, 1.5, size=(50, 3)) * np.array([1.0, 1.0, 10.0])
    batched = t.observation_to_pi(obs, ctx)
    for i in range(50):
        one = t.observation_to_pi(obs[i], dict(zip(t.context_names, ctx[i], strict=True)))
        np.testing.assert_allclose(batched[i], one, rtol=1e-12)
    as_mapping = t.observation_to_pi(obs, {"m": ctx[:, 0], "l": ctx[:, 1], "g": ctx[:, 2]})
    np.testing.assert_allclose(as_mapping, batched, rtol=1e-12)


def test_leading_dimensions_broadcast():
    t = PiTransform(SPEC)
    obs = np.ones((4, 5, 3))
    assert t.observation_to_pi(obs, CTX).shape == (4, 5, 3)
    ctx = np.tile([1.0, 1.0, 10.0], (5, 1))  # one context per column of the batch
    assert t.observation_to_pi(obs, ctx).shape == (4, 5, 3)


def test_gaussian_moments_map_exactly():
    """Φ_Π is diagonal linear: μ_Π = k μ, Σ_Π = diag(k) Σ diag(k) (checked by sampling), with
    the k the physics fixes: cos and sin are pure numbers, θ̇ is measured in units of √(g/l)."""
    t = PiTransform(SPEC)
    k = np.array([1.0, 1.0, np.sqrt(CTX["l"] / CTX["g"])])
    rng = np.random.default_rng(2)
    a = rng.normal(size=(3, 3))
    x = rng.multivariate_normal(rng.normal(size=3), a @ a.T, size=2000)
    x_pi = t.observation_to_pi(x, CTX)
    np.testing.assert_allclose(x_pi, x * k, rtol=1e-15, atol=0)  # diagonal linear
    # so the moments of any sample map exactly, not only in expectation
    np.testing.assert_allclose(x_pi.mean(0), k * x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(np.cov(x_pi.T), np.diag(k) @ np.cov(x.T) @ np.diag(k), rtol=1e-12)


def test_gradients_flow_through_observation_and_context():
    t = PiTransform(SPEC)
    obs = torch.tensor([[0.5, -0.3, 2.0]], dtype=torch.float64, requires_grad=True)
    ctx = torch.tensor([2.0, 0.5, 9.0], dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda o, c: t.observation_to_pi(o, c), (obs, ctx))
    torch.autograd.gradcheck(
        lambda a, c: t.action_from_pi(a, c), (obs[:, :1].detach().requires_grad_(), ctx)
    )


def test_context_groups_values():
    spec = UnitSpec(
        observation={"x": "m"},
        action={"force": "N"},
        context={"pole_mass": "kg", "pole_length": "m", "cart_mass": "kg", "g": "m/s^2"},
        repeating=["pole_mass", "pole_length", "g"],
    )
    t = PiTransform(spec)
    ctx = {"pole_mass": 0.1, "pole_length": 1.0, "cart_mass": 1.0, "g": 9.81}
    np.testing.assert_allclose(t.context_groups(ctx), [10.0])
    np.testing.assert_allclose(t.action_scale(ctx), [1.0 / (0.1 * 9.81)])


@pytest.mark.parametrize("value", [0.0, -2.0, np.nan, np.inf])
def test_bad_context_values_name_the_variable(value):
    t = PiTransform(SPEC)
    with pytest.raises(ValueError, match=r"context value l="):
        t.observation_to_pi(np.ones(3), {"m": 1.0, "l": value, "g": 10.0})
    ctx = np.array([[1.0, 1.0, 10.0], [1.0, value, 10.0]])
    with pytest.raises(ValueError, match=r"context value l="):
        t.observation_to_pi(np.ones((2, 3)), ctx)


def test_unknown_and_missing_context_names():
    t = PiTransform(SPEC)
    with pytest.raises(KeyError, match=r"unknown \['mass'\].*missing \['m'\]"):
        t.observation_to_pi(np.ones(3), {"mass": 1.0, "l": 1.0, "g": 10.0})


def test_wrong_shapes_are_named():
    t = PiTransform(SPEC)
    with pytest.raises(ValueError, match="observation must have last dimension 3"):
        t.observation_to_pi(np.ones(4), CTX)
    with pytest.raises(ValueError, match="context must have last dimension 3"):
        t.observation_to_pi(np.ones(3), np.ones(2))


def test_spec_round_trip_and_bad_dicts():
    assert UnitSpec.from_dict(SPEC.to_dict()) == SPEC
    with pytest.raises(ValueError, match=r"missing \['context'\]"):
        UnitSpec.from_dict({"observation": {}, "action": {}})
    with pytest.raises(ValueError, match=r"unknown \['contxt'\]"):
        UnitSpec.from_dict({"observation": {}, "action": {}, "context": {}, "contxt": {}})


def test_non_positive_context_is_refused_even_under_positive_integer_powers():
    """k·L² at L = 0 has no inverse and k/L at L < 0 flips signs: Φ_Π must be invertible and
    sign-preserving (DESIGN §3), so every context value that Φ_Π uses must be positive."""
    t = PiTransform(UnitSpec(observation={"k": "1/m^2"}, action={"u": "1"}, context={"L": "m"}))
    np.testing.assert_allclose(t.observation_scale({"L": 2.0}), [4.0])
    for value in (0.0, -2.0):
        with pytest.raises(ValueError, match=re.escape(f"L={value!r} must be positive")):
            t.observation_scale({"L": value})
    k = PiTransform(UnitSpec(observation={"k": "1/m"}, action={"u": "1"}, context={"L": "m"}))
    with pytest.raises(ValueError, match=r"L=-2\.0 must be positive"):
        k.observation_from_pi(np.array([1.0]), {"L": -2.0})
