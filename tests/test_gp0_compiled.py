"""Tests of the compiled gp0 (``moments_backend="cpp"``): the same moments and gradients as the
torch path to rounding, finite differences, the calls it leaves to torch, and its errors."""

from __future__ import annotations

import pytest
import torch
from test_moment_matching import (
    DT,
    _gen,
    _make_gp,
    _moments_and_grads,
    _rand_cov,
    _rollout_problem,
)

from pi_pilco import PILCOSettings
from pi_pilco.moments import GPMomentParams, gp0, gp_moment_match
from pi_pilco.moments import gp0_compiled as compiled
from pi_pilco.moments.gp0_compiled import moments_backend

GP_INPUTS = ["m", "S", "X", "lengthscales", "signal_variance"]
ALL_INPUTS = [*GP_INPUTS, "beta"]


@pytest.fixture(scope="module")
def kernel() -> object:
    try:
        return compiled.kernel()
    except RuntimeError as why:  # no compiler or ninja here: the torch path is the fallback
        pytest.skip(str(why))


@pytest.fixture
def calls(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts the calls that reach the kernel."""
    seen: list[int] = []
    original = gp0.gp0_compiled

    def counted(*args: object) -> object:
        seen.append(1)
        return original(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(gp0, "gp0_compiled", counted)
    return seen


@pytest.mark.parametrize(
    ("n", "D", "E", "with_iK"),
    [(25, 3, 3, True), (30, 5, 1, True), (23, 6, 4, True), (21, 3, 1, False), (16, 4, 2, False)],
    ids=["gp-E3", "gp-E1", "gp-E4-odd-n", "rbf-E1-odd-n", "rbf-E2"],
)
def test_moments_and_gradients_match_the_torch_path(
    kernel: object, calls: list[int], n: int, D: int, E: int, with_iK: bool
) -> None:
    """Every moment and every gradient the kernel makes (a GP's but beta's and iK's, all of an
    RBF network's) equals the torch path's to rounding; ``n`` not a multiple of 4 and ``D``
    above and below ``E + 2P`` included."""
    p = _make_gp(n=n, D=D, E=E, seed=90 + n, with_iK=with_iK)
    g = _gen(91)
    m = 0.3 * torch.randn(D, generator=g, dtype=DT)
    S = _rand_cov(D, 0.6, g)
    which = GP_INPUTS if with_iK else ALL_INPUTS
    ref_out, ref_grads = _moments_and_grads(p, m, S, analytic_grad=True, which=which)
    assert not calls
    with moments_backend("cpp"):
        out, grads = _moments_and_grads(p, m, S, analytic_grad=True, which=which)
        with torch.no_grad():
            plain = gp_moment_match(p, m, S)
    assert len(calls) == 2
    for a, b in zip([*out, *plain, *grads], [*ref_out, *ref_out, *ref_grads], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_gradients_match_finite_differences(kernel: object) -> None:
    """The kernel's backward against finite differences of its own forward (``gradcheck``),
    for the RBF network (every input) and the GP (all but ``beta`` and ``iK``)."""
    g = _gen(92)
    m = 0.3 * torch.randn(3, generator=g, dtype=DT)
    S = _rand_cov(3, 0.6, g)
    rbf = _make_gp(n=7, D=3, E=2, seed=93, with_iK=False)
    gp = _make_gp(n=9, D=3, E=2, seed=94)

    def rbf_moments(*t: torch.Tensor) -> tuple[torch.Tensor, ...]:
        params = GPMomentParams(t[2], t[3], None, t[4], rbf.signal_variance)
        return compiled.gp0_compiled(params, t[0], t[1])

    def gp_moments(*t: torch.Tensor) -> tuple[torch.Tensor, ...]:
        params = GPMomentParams(t[2], gp.beta, gp.iK, t[3], t[4])
        return compiled.gp0_compiled(params, t[0], t[1])

    leaves = (m, S, rbf.X, rbf.beta, rbf.lengthscales)
    assert torch.autograd.gradcheck(rbf_moments, [t.clone().requires_grad_() for t in leaves])
    leaves = (m, S, gp.X, gp.lengthscales, gp.signal_variance)
    assert torch.autograd.gradcheck(gp_moments, [t.clone().requires_grad_() for t in leaves])


def test_calls_it_cannot_make_stay_on_the_torch_path(kernel: object, calls: list[int]) -> None:
    """A gradient of a GP's ``iK`` or ``beta``, float32, or ``analytic_grad=False``: the torch
    path runs, bit for bit as outside the backend."""
    p = _make_gp(n=12, D=3, E=2, seed=95)
    g = _gen(96)
    m = 0.3 * torch.randn(3, generator=g, dtype=DT)
    S = _rand_cov(3, 0.6, g)
    cases = [(["iK", "S"], True), (["beta"], True), (["m", "S"], False)]
    for which, analytic in cases:
        ref = _moments_and_grads(p, m, S, analytic_grad=analytic, which=which)
        with moments_backend("cpp"):
            got = _moments_and_grads(p, m, S, analytic_grad=analytic, which=which)
        for a, b in zip([*ref[0], *ref[1]], [*got[0], *got[1]], strict=True):
            assert torch.equal(a, b)
    assert p.iK is not None
    p32 = GPMomentParams(
        *(t.float() for t in (p.X, p.beta, p.iK, p.lengthscales, p.signal_variance))
    )
    with moments_backend("cpp"):
        gp_moment_match(p32, m.float(), S.float())
    assert not calls


def test_a_rollout_and_its_gradient_match_the_torch_path(kernel: object, calls: list[int]) -> None:
    """A closed-loop rollout with costs (policy and dynamics both on the kernel)."""
    total_cost, params = _rollout_problem()
    ref = total_cost(*params, False)
    ref_grads = torch.autograd.grad(ref, params)
    with moments_backend("cpp"):
        value = total_cost(*params, False)
        grads = torch.autograd.grad(value, params)
    assert calls
    for a, b in zip([value, *grads], [ref, *ref_grads], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_the_backend_is_restored_after_its_block(kernel: object) -> None:
    assert compiled.current_backend() == "torch"
    with pytest.raises(KeyError), moments_backend("cpp"):
        assert compiled.current_backend() == "cpp"
        raise KeyError
    assert compiled.current_backend() == "torch"


def test_bad_backend_names_are_named() -> None:
    named = r"moments_backend must be one of \['torch', 'cpp'\], got "
    with pytest.raises(ValueError, match=named + "'gpu'"), moments_backend("gpu"):
        pass
    with pytest.raises(ValueError, match=named + "'CPP'"):
        PILCOSettings(moments_backend="CPP")


def test_a_machine_without_ninja_gets_the_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    from torch.utils import cpp_extension

    def missing() -> None:
        raise RuntimeError("Ninja is required to load C++ extensions")

    monkeypatch.setattr(cpp_extension, "verify_ninja_availability", missing)
    compiled.kernel.cache_clear()
    try:
        ninja = r"needs ninja \(pip install ninja\)"
        with pytest.raises(RuntimeError, match=ninja), moments_backend("cpp"):
            pass
    finally:
        compiled.kernel.cache_clear()  # the next test loads the built kernel again


def test_pilco_on_the_kernel_predicts_as_on_torch_and_keeps_the_setting(
    kernel: object, calls: list[int], tmp_path
) -> None:
    """A cart-pole PiPILCO (angles in the state, sparse GP past 10 points): the predicted
    trajectory and the policy gradient agree with the torch path's; training runs on the
    kernel, and save/load keeps the setting."""
    from test_pilco import STEPS, cartpole, small_model

    from pi_pilco import PiPILCO

    model = small_model(
        cartpole(), angle_observations=[(1, 2)], sparse_threshold=10, num_inducing=8
    )
    model.learn(STEPS)
    assert not calls

    def predicted() -> list[torch.Tensor]:
        model.policy.zero_grad()
        means, covs, costs = model.predict_trajectory()
        costs.sum().backward()
        grads = [p.grad.clone() for p in model.policy.parameters()]
        return [means.detach(), covs.detach(), costs.detach(), *grads]

    ref = predicted()
    model.moments_backend = "cpp"
    got = predicted()
    assert calls
    for a, b in zip(got, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)
    model.learn(10, reset_num_timesteps=False)
    assert model.num_timesteps == STEPS + 10
    model.save(tmp_path / "cart")
    assert PiPILCO.load(tmp_path / "cart.zip").moments_backend == "cpp"


def test_inconsistent_shapes_are_refused_not_read_out_of_bounds(kernel: object) -> None:
    p = _make_gp(n=6, D=3, E=2, seed=97, with_iK=False)
    m, S = torch.zeros(3, dtype=DT), torch.eye(3, dtype=DT)
    bad = GPMomentParams(p.X, p.beta[:, :4], None, p.lengthscales, p.signal_variance)
    with pytest.raises(RuntimeError, match=r"beta must be \(E, n\)"):
        compiled.gp0_compiled(bad, m, S)
    with pytest.raises(RuntimeError, match="disagree on D"):
        compiled.gp0_compiled(p, torch.zeros(4, dtype=DT), torch.eye(4, dtype=DT))
