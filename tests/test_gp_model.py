"""Tests for :mod:`pi_pilco.gp`."""

from __future__ import annotations

import math
import time

import pytest
import torch

from pi_pilco.gp import GPDynamicsModel, GPFitError

torch.set_num_threads(1)
DT = torch.float64


def _data(n: int, d: int = 2, e: int = 2, seed: int = 0, noise: float = 0.05):
    """Smooth multi-output test function plus Gaussian noise."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, d, generator=g, dtype=DT) * 4 - 2
    f = torch.stack([torch.sin(x.sum(1) + k) * (k + 1) for k in range(e)], 1)
    return x, f + noise * torch.randn(n, e, generator=g, dtype=DT), f


def _rbf(a: torch.Tensor, b: torch.Tensor, ls: torch.Tensor, sv: torch.Tensor) -> torch.Tensor:
    """Reference kernel from explicit differences (independent of the module's helper)."""
    diff = (a[:, None, :] - b[None, :, :]) / ls
    return sv * torch.exp(-0.5 * diff.pow(2).sum(-1))


@pytest.fixture(scope="module")
def sine_model() -> tuple[GPDynamicsModel, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    x = torch.rand(50, 1, generator=g, dtype=DT) * 6 - 3
    y = torch.sin(x) + 0.1 * torch.randn(50, 1, generator=g, dtype=DT)
    model = GPDynamicsModel(1, 1)
    model.fit(x, y)
    return model, x, y


def test_sine_fit(sine_model: tuple[GPDynamicsModel, torch.Tensor, torch.Tensor]) -> None:
    model, _, _ = sine_model
    xs = torch.linspace(-2.5, 2.5, 101, dtype=DT)[:, None]
    mean, var = model.predict(xs)
    rmse = (mean[0] - torch.sin(xs[:, 0])).pow(2).mean().sqrt()
    assert rmse < 0.06
    assert bool((var > 0).all()) and float(var.max()) < 0.01
    mp = model.moment_params()
    assert 0.01 / 3 < float(mp.noise_variance[0]) < 0.01 * 3
    assert 0.4 < float(mp.lengthscales[0, 0]) < 3.0
    assert 0.1 < float(mp.signal_variance[0]) < 3.0
    assert len(model.training_losses) > 1
    assert model.training_losses[-1] < model.training_losses[0]


def test_zero_mean_far_from_data(
    sine_model: tuple[GPDynamicsModel, torch.Tensor, torch.Tensor],
) -> None:
    model, _, _ = sine_model
    far = torch.tensor([[100.0], [-1e3]], dtype=DT)
    mean, var = model.predict(far)
    assert float(mean.abs().max()) < 1e-12
    torch.testing.assert_close(var[0], model.moment_params().signal_variance.expand(2))
    g_mean, _ = model.gpytorch_predict(far)
    assert float(g_mean.abs().max()) < 1e-12


def test_predict_matches_gpytorch_exact() -> None:
    x, y, _ = _data(120, d=3, e=3)
    model = GPDynamicsModel(3, 3)
    model.fit(x, y, iterations=30)
    xs, _, _ = _data(40, d=3, e=3, seed=5)
    mean, var = model.predict(xs)
    g_mean, g_var = model.gpytorch_predict(xs)
    assert mean.shape == var.shape == (3, 40)
    torch.testing.assert_close(mean, g_mean, rtol=0, atol=1e-8)
    torch.testing.assert_close(var, g_var, rtol=0, atol=1e-6)
    _, n_var = model.predict(xs, include_noise=True)
    _, gn_var = model.gpytorch_predict(xs, include_noise=True)
    torch.testing.assert_close(n_var, gn_var, rtol=0, atol=1e-6)
    # Moment-matching quantities agree with a direct textbook computation.
    mp = model.moment_params()
    assert mp.X.shape == (120, 3) and mp.beta.shape == (3, 120) and mp.iK.shape == (3, 120, 120)
    for i in range(3):
        k = _rbf(x, x, mp.lengthscales[i], mp.signal_variance[i])
        k = k + mp.noise_variance[i] * torch.eye(120, dtype=DT)
        torch.testing.assert_close(mp.iK[i], torch.linalg.inv(k), rtol=1e-6, atol=1e-8)
        torch.testing.assert_close(mp.beta[i], torch.linalg.solve(k, y[:, i]), rtol=1e-6, atol=1e-8)


def test_forced_cholesky_large_n() -> None:
    x, y, _ = _data(1000, d=2, e=2, seed=3)
    model = GPDynamicsModel(2, 2, sparse_threshold=10**6)
    report = model.fit(x, y, iterations=2)
    assert not report.sparse
    mp = model.moment_params()
    for i in range(2):
        k = _rbf(x, x, mp.lengthscales[i], mp.signal_variance[i])
        chol = torch.linalg.cholesky(k + mp.noise_variance[i] * torch.eye(1000, dtype=DT))
        alpha = torch.cholesky_solve(y[:, i : i + 1], chol)[:, 0]
        mll = -0.5 * y[:, i] @ alpha - chol.diagonal().log().sum() - 500 * math.log(2 * math.pi)
        # CG/Lanczos (GPyTorch's default above 800 points) would be off by far more than 1e-6.
        assert abs(float(report.mll_per_point[i]) - float(mll) / 1000) < 1e-6


def test_jitter_escalation_and_failure() -> None:
    x, y, _ = _data(30, d=2, e=2, seed=4)
    x2, y2 = torch.cat([x, x]), torch.cat([y, y])  # every input duplicated
    model = GPDynamicsModel(2, 2)
    model.fit(x2, y2, iterations=10)
    state = model.get_state()
    state["noise_variance"] = torch.zeros(2, dtype=DT)
    model.set_state(state)
    mp = model.moment_params()
    assert bool((mp.jitter > 0).all()) and bool(torch.isfinite(mp.iK).all())
    mean, _ = model.predict(x[:5])
    assert bool(torch.isfinite(mean).all())

    for key, value in [
        ("noise_variance", torch.tensor([0.1, -1e3])),
        ("lengthscales", torch.tensor([[float("nan"), 1.0], [1.0, 1.0]])),
    ]:
        bad = dict(state)
        bad[key] = value.to(DT)
        model.set_state(bad)
        start = time.perf_counter()
        with pytest.raises(GPFitError, match=r"output \d \(n=60\)") as info:
            model.moment_params()
        assert time.perf_counter() - start < 5.0
        assert "jitter" in str(info.value)
    assert issubclass(GPFitError, RuntimeError)


def test_fit_restarts_from_its_best_iterate_after_a_failed_evaluation(monkeypatch, caplog):
    x, y, _ = _data(60, d=2, e=2, seed=3)
    clean = GPDynamicsModel(2, 2).fit(x, y, iterations=50)
    calls = {"n": 0}
    loss = GPDynamicsModel._loss

    def overshooting_loss(self, model, mll):  # the 3rd evaluation: a line search into NaNs
        calls["n"] += 1
        return loss(self, model, mll) * (math.nan if calls["n"] == 3 else 1.0)

    monkeypatch.setattr(GPDynamicsModel, "_loss", overshooting_loss)
    faulty = GPDynamicsModel(2, 2)
    with caplog.at_level("INFO", logger="pi_pilco.gp"):
        report = faulty.fit(x, y, iterations=50)
    assert "restarted from its best iterate" in caplog.text
    assert len(faulty.training_losses) > 10  # it went on after the failure
    # and reached the optimum of the fit that never failed
    assert torch.allclose(report.mll_per_point, clean.mll_per_point, atol=1e-3)


def test_sparse_model() -> None:
    x, y, _ = _data(1500, d=2, e=2, seed=6, noise=0.1)
    xs, _, fs = _data(200, d=2, e=2, seed=7)
    model = GPDynamicsModel(2, 2, sparse_threshold=600, num_inducing=100)
    report = model.fit(x, y, iterations=40)
    assert report.sparse and model.is_sparse
    mp = model.moment_params()
    assert mp.sparse and mp.X.shape == (100, 2)
    assert mp.beta.shape == (2, 100) and mp.iK.shape == (2, 100, 100)
    mean, var = model.predict(xs)
    g_mean, g_var = model.gpytorch_predict(xs)  # DTC flavour: diagonal correction off
    torch.testing.assert_close(mean, g_mean, rtol=0, atol=1e-8)
    # GPyTorch's SGPR variance forms an explicit inverse Cholesky root of K_ZZ and loses ~1e-6
    # relative accuracy (checked against 40-digit mpmath: ours is within 1e-10).
    tol = 1e-5 * float(mp.signal_variance.max())
    torch.testing.assert_close(var, g_var, rtol=0, atol=tol)
    # Direct DTC formulas: mean = k_xZ (σ²K_ZZ + K_ZX K_XZ)⁻¹ K_ZX y.
    z = mp.X
    for i in range(2):
        ls, sv, sn = mp.lengthscales[i], mp.signal_variance[i], mp.noise_variance[i]
        kzz, kzx, ksz = _rbf(z, z, ls, sv), _rbf(z, x, ls, sv), _rbf(xs, z, ls, sv)
        kzz = kzz + mp.jitter[i] * torch.eye(100, dtype=DT)  # the model's fixed K_ZZ jitter
        beta = torch.linalg.solve(sn * kzz + kzx @ kzx.T, kzx @ y[:, i])
        ik = torch.linalg.inv(kzz) - torch.linalg.inv(kzz + kzx @ kzx.T / sn)
        # Explicit inverses of K_ZZ (condition ~1e7) are the less accurate side here.
        torch.testing.assert_close(mean[i], ksz @ beta, rtol=0, atol=1e-6)
        torch.testing.assert_close(var[i], sv - ((ksz @ ik) * ksz).sum(1), rtol=0, atol=1e-6)
    # Exact GP with the same hyperparameters on all 1500 points: similar predictive mean.
    state = model.get_state()
    del state["inducing_points"]
    exact = GPDynamicsModel(2, 2, sparse_threshold=10**6)
    exact.set_state(state)
    e_mean, _ = exact.predict(xs)
    scale = y.std(0)[:, None]
    assert float(((mean - e_mean).abs() / scale).max()) < 0.05
    assert float(((mean - fs.T).pow(2).mean(1).sqrt() / scale[:, 0]).max()) < 0.1

    fitc = GPDynamicsModel(2, 2, sparse_method="fitc", num_inducing=100)
    fitc.set_state(model.get_state())
    f_mean, f_var = fitc.predict(xs)
    gf_mean, gf_var = fitc.gpytorch_predict(xs)  # GPyTorch's default eval-mode SGPR = FITC
    torch.testing.assert_close(f_mean, gf_mean, rtol=0, atol=1e-8)
    torch.testing.assert_close(f_var, gf_var, rtol=0, atol=tol)
    assert float((f_mean - mean).abs().max()) > 1e-9  # FITC really differs from DTC


def test_determinism_state_round_trip_and_warm_start() -> None:
    x, y, _ = _data(700, d=2, e=2, seed=8)
    a, b = (GPDynamicsModel(2, 2, sparse_threshold=600, num_inducing=50, seed=3) for _ in "ab")
    a.fit(x, y, iterations=15)
    b.fit(x, y, iterations=15)
    sa, sb = a.get_state(), b.get_state()
    assert sa.keys() == sb.keys()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)

    c = GPDynamicsModel(2, 2)
    c.set_state(sa)
    assert c.is_sparse
    ma, mc = a.moment_params(), c.moment_params()
    for field in ("X", "beta", "iK", "lengthscales", "signal_variance", "noise_variance"):
        assert torch.equal(getattr(ma, field), getattr(mc, field))
    sa["X"].zero_()  # get_state returns copies
    assert not torch.equal(a.get_state()["X"], sa["X"])

    # Warm start: refitting on more data with zero iterations keeps the hyperparameters.
    small = GPDynamicsModel(2, 2)
    small.fit(x[:100], y[:100], iterations=20)
    before = small.get_state()
    small.fit(x[:200], y[:200], iterations=0)
    after = small.get_state()
    for key in ("lengthscales", "signal_variance", "noise_variance"):
        torch.testing.assert_close(after[key], before[key], rtol=1e-10, atol=0)


def test_snr_curb_limits_noise_collapse() -> None:
    x = torch.linspace(-3, 3, 40, dtype=DT)[:, None]
    model = GPDynamicsModel(1, 1, noise_floor=1e-12)  # so only the hypCurb penalty acts
    report = model.fit(x, torch.sin(x))  # noise-free targets
    snr = (report.signal_variance / report.noise_variance).sqrt()
    assert 100 < float(snr.max()) < 2000


def test_bad_inputs() -> None:
    model = GPDynamicsModel(2, 1)
    x, y, _ = _data(10, d=2, e=1)
    assert not model.is_fitted
    with pytest.raises(RuntimeError, match="not fitted"):
        model.moment_params()
    with pytest.raises(ValueError, match=r"X \(10, 2\).*Y \(9, 1\)"):
        model.fit(x, y[:9])
    with pytest.raises(ValueError, match=r"X must have shape \(n, 2\), got \(10, 3\)"):
        model.fit(torch.ones(10, 3, dtype=DT), y)
    with pytest.raises(ValueError, match=r"Y must have shape \(n, 1\), got \(10,\)"):
        model.fit(x, y[:, 0])
    bad_y = y.clone()
    bad_y[:3, 0] = float("nan")
    with pytest.raises(ValueError, match="Y contains 3 NaN/inf"):
        model.fit(x, bad_y)
    bad_x = x.clone()
    bad_x[0, 1] = float("inf")
    with pytest.raises(ValueError, match="X contains 1 NaN/inf"):
        model.fit(bad_x, y)
    with pytest.raises(ValueError, match="X needs at least 2 rows, got 1"):
        model.fit(x[:1], y[:1])
    with pytest.raises(ValueError, match="optimizer"):
        model.fit(x, y, optimizer="sgd")  # type: ignore[arg-type]
    model.fit(x, y, iterations=3)
    assert model.is_fitted and not model.is_sparse
    with pytest.raises(ValueError, match=r"Xstar must have shape \(n, 2\)"):
        model.predict(torch.ones(4, 1, dtype=DT))
    with pytest.raises(ValueError, match=r"state\['lengthscales'\] must have shape"):
        state = model.get_state()
        state["lengthscales"] = torch.ones(2, dtype=DT)
        model.set_state(state)
    with pytest.raises(ValueError, match="missing"):
        model.set_state({"X": x})


def test_a_failed_fit_leaves_the_previous_model_in_place(monkeypatch) -> None:
    x, y, _ = _data(40, d=2, e=2, seed=5)
    model = GPDynamicsModel(2, 2)
    model.fit(x, y, iterations=20)
    before = model.get_state()
    mean_before, _ = model.predict(x[:3])

    def failing_loss(self, model, mll):  # every evaluation fails: nothing to fall back on
        return mll(model(*model.train_inputs), model.train_targets).sum() * math.nan

    monkeypatch.setattr(GPDynamicsModel, "_loss", failing_loss)
    x_new, y_new, _ = _data(50, d=2, e=2, seed=6)
    with pytest.raises(GPFitError, match="n=50"):
        model.fit(x_new, y_new, iterations=20)
    monkeypatch.undo()
    assert model.is_fitted
    after = model.get_state()
    assert set(after) == set(before)
    assert all(torch.equal(after[k], before[k]) for k in before)
    mean_after, _ = model.predict(x[:3])
    assert torch.equal(mean_after, mean_before)
    model.fit(x_new, y_new, iterations=5)  # and it can be fitted again, warm-started
    assert model.get_state()["X"].shape == (50, 2)


@pytest.mark.parametrize("sparse", [False, True])
def test_predictive_input_gradients_match_autograd(sparse: bool) -> None:
    """The closed-form Jacobians of the posterior mean and variance in the test inputs (the
    context estimator's Fisher scoring uses them) equal autograd's, exact and sparse."""
    from pi_pilco.gp.posterior import predictive, predictive_with_input_gradients

    x, y, _ = _data(300 if sparse else 60, d=3, e=2, seed=8)
    model = GPDynamicsModel(3, 2, sparse_threshold=200, num_inducing=40)
    model.fit(x, y, iterations=20)
    mp = model.moment_params()
    assert mp.sparse is sparse
    xs = _data(7, d=3, e=2, seed=9)[0]
    mean, var, d_mean, d_var = predictive_with_input_gradients(mp, xs)
    ref_mean, ref_var = predictive(mp, xs)
    assert torch.equal(mean, ref_mean) and torch.equal(var, ref_var)
    for got, which in ((d_mean, 0), (d_var, 1)):
        jac = torch.autograd.functional.jacobian(lambda z, w=which: predictive(mp, z)[w], xs)
        # (E, m, m, D): each output depends on its own input row only
        diagonal = torch.einsum("eiid->eid", jac)
        assert float((jac.abs().sum(2) - diagonal.abs()).max()) < 1e-12
        # autograd also differentiates the kernel's data-dependent centre: rounding apart
        torch.testing.assert_close(got, diagonal, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("sparse", [False, True])
def test_predictive_mean_with_input_gradients_is_the_full_predictions_mean(sparse: bool) -> None:
    """The estimator's fused mean-and-Jacobian kernel (one product for the log kernel, one for
    the mean and the Jacobian's sum) gives the mean and mean Jacobian of
    :func:`predictive_with_input_gradients` to rounding, at a fixed kernel centre."""
    from pi_pilco.gp.posterior import (
        predictive_mean_with_input_gradients,
        predictive_with_input_gradients,
    )

    x, y, _ = _data(300 if sparse else 60, d=3, e=2, seed=8)
    model = GPDynamicsModel(3, 2, sparse_threshold=200, num_inducing=40)
    model.fit(x, y, iterations=20)
    mp = model.moment_params()
    xs = _data(50, d=3, e=2, seed=9)[0] * 1.5
    centre = mp.X.mean(0)
    mean, _, d_mean, _ = predictive_with_input_gradients(mp, xs, centre)
    got_mean, got_d_mean = predictive_mean_with_input_gradients(mp, xs, centre)
    scale = float(mp.beta.abs().sum(-1).max())  # the size of the cancelling sum k·β
    torch.testing.assert_close(got_mean, mean, rtol=0, atol=1e-12 * scale)
    torch.testing.assert_close(got_d_mean, d_mean, rtol=0, atol=1e-11 * scale)
    assert float(mean.abs().max()) > 1e-3  # not a comparison of zeros
