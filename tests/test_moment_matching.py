"""Tests of pi_pilco.moments against Monte Carlo, a naive loop reference and gradcheck.

Monte Carlo tolerances are ``Z_TOL`` standard errors of the MC estimate, where the standard error
is estimated from the same samples (each checked quantity is the mean of a per-sample statistic).
All random draws are seeded, so the tests are deterministic.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from pi_pilco.moments import (
    GPMomentParams,
    gp0_plan,
    gp_moment_match,
    propagate_step,
    rollout,
    saturating_cost,
    sin_moment_match,
    squashed_moments,
)
from pi_pilco.moments import cost as cost_module
from pi_pilco.moments import sines as sines_module

torch.set_num_threads(1)
DT = torch.float64
Z_TOL = 5.0  # standard errors; with ~30 checked entries per test a false alarm is ~1e-5
N_MC = 200_000


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _rand_cov(D: int, scale: float, g: torch.Generator) -> torch.Tensor:
    """A random correlated SPD matrix with entries of order ``scale**2``."""
    L = torch.randn(D, D, generator=g, dtype=DT) * scale / math.sqrt(D)
    return L @ L.T + 0.2 * scale**2 * torch.eye(D, dtype=DT)


def _kernel(Xa: torch.Tensor, Xb: torch.Tensor, ell: torch.Tensor, sf2: torch.Tensor):
    """SE kernel ``sf2 exp(-|(xa - xb)/ell|^2 / 2)`` for one output; ``(na, nb)``."""
    d = (Xa[:, None, :] - Xb[None, :, :]) / ell
    return sf2 * torch.exp(-0.5 * (d * d).sum(-1))


def _make_gp(n: int, D: int, E: int, seed: int, with_iK: bool = True) -> GPMomentParams:
    g = _gen(seed)
    X = torch.randn(n, D, generator=g, dtype=DT)
    ell = 0.6 + 0.8 * torch.rand(E, D, generator=g, dtype=DT)
    if not with_iK:  # RBF policy: unit signal variance, free weights
        beta = torch.randn(E, n, generator=g, dtype=DT)
        return GPMomentParams(X, beta, None, ell, torch.ones(E, dtype=DT))
    sf2 = 0.5 + 1.5 * torch.rand(E, generator=g, dtype=DT)
    noise = 0.01 + 0.05 * torch.rand(E, generator=g, dtype=DT)
    y = torch.sin(X @ torch.randn(D, E, generator=g, dtype=DT)) + 0.1 * torch.randn(
        n, E, generator=g, dtype=DT
    )
    iK = torch.stack(
        [
            torch.linalg.inv(_kernel(X, X, ell[a], sf2[a]) + noise[a] * torch.eye(n, dtype=DT))
            for a in range(E)
        ]
    )
    beta = torch.einsum("aij,ja->ai", iK, y)
    return GPMomentParams(X, beta, iK, ell, sf2)


def _posterior(p: GPMomentParams, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior mean and latent variance (zero for an RBF net) at points ``x``; ``(N, E)``."""
    means, variances = [], []
    for a in range(p.beta.shape[0]):
        k = _kernel(x, p.X, p.lengthscales[a], p.signal_variance[a])
        means.append(k @ p.beta[a])
        if p.iK is None:
            variances.append(torch.zeros_like(means[-1]))
        else:
            variances.append(p.signal_variance[a] - ((k @ p.iK[a]) * k).sum(-1))
    return torch.stack(means, -1), torch.stack(variances, -1)


def _assert_mc(analytic: torch.Tensor, stat: torch.Tensor, what: str, z: float = Z_TOL) -> None:
    """``analytic`` equals the mean over dim 0 of the per-sample statistic ``stat`` within z SE."""
    est = stat.mean(0)
    se = stat.std(0) / math.sqrt(stat.shape[0])
    err = (analytic - est).abs()
    ok = err <= z * se + 1e-12
    assert bool(ok.all()), f"{what}: analytic {analytic}\nMC {est}\nz-scores {err / se}"


def _cov_stats(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-sample statistic ``(a - mean a)(b - mean b)^T`` whose mean is ``Cov[a, b]``."""
    return (a - a.mean(0))[:, :, None] * (b - b.mean(0))[:, None, :]


def _sample(m: torch.Tensor, S: torch.Tensor, N: int, seed: int) -> torch.Tensor:
    L = torch.linalg.cholesky(S)
    return m + torch.randn(N, m.shape[0], generator=_gen(seed), dtype=DT) @ L.T


def squashed_policy_moments(rbf: GPMomentParams, u_max: torch.Tensor, m, S):
    """Moments of ``u = u_max sin(rbf(x))``, the PILCO policy with an RBF network."""
    return squashed_moments(lambda a, b: gp_moment_match(rbf, a, b), u_max, m, S)


def _policy(rbf: GPMomentParams, u_max: torch.Tensor):
    return lambda m, S: squashed_policy_moments(rbf, u_max, m, S)


def _dynamics(gp: GPMomentParams):
    return lambda m, S: gp_moment_match(gp, m, S)


# ----------------------------------------------------------------------------------------------
# 1-2. GP and RBF network at an uncertain input vs Monte Carlo
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("with_iK", [True, False], ids=["gp", "rbf"])
def test_gp_moments_vs_monte_carlo(with_iK: bool) -> None:
    p = _make_gp(n=30, D=3, E=2, seed=1, with_iK=with_iK)
    g = _gen(2)
    m = 0.3 * torch.randn(3, generator=g, dtype=DT)
    S = _rand_cov(3, 0.5, g)
    M, V, C = gp_moment_match(p, m, S)

    x = _sample(m, S, N_MC, seed=3)
    f, var = _posterior(p, x)
    _assert_mc(M, f, "mean")
    # law of total variance: Cov[f] = Cov_x[m(x)] + E_x[diag var(x)] (outputs are independent)
    _assert_mc(V, _cov_stats(f, f) + torch.diag_embed(var), "output covariance")
    _assert_mc(S @ C, _cov_stats(x, f), "Cov[x, f]")
    if with_iK:  # the variance term must matter here, or the test would not check it
        assert float(var.mean(0).min()) > 20 * float((V.diagonal() / math.sqrt(N_MC)).max())


def test_gp_moments_at_certain_input() -> None:
    """With S = 0 the moments are the posterior at m and C is the Jacobian of the mean."""
    p = _make_gp(n=12, D=3, E=2, seed=4)
    m = torch.tensor([0.2, -0.4, 0.1], dtype=DT)
    M, V, C = gp_moment_match(p, m, torch.zeros(3, 3, dtype=DT))
    f, var = _posterior(p, m[None])
    torch.testing.assert_close(M, f[0], rtol=0, atol=1e-12)
    torch.testing.assert_close(V, torch.diag(var[0]), rtol=0, atol=1e-12)
    J = torch.autograd.functional.jacobian(lambda x: _posterior(p, x[None])[0][0], m)
    torch.testing.assert_close(C, J.T, rtol=0, atol=1e-12)


@pytest.mark.parametrize("analytic_grad", [True, False])
def test_an_indefinite_input_covariance_gives_nan_not_finite_garbage(analytic_grad) -> None:
    """An S that drift made indefinite has no Gaussian: the moments must say so (NaN, from the
    failed Cholesky factor's non-positive pivot), never finite values, so that the policy
    optimiser's non-finite handling takes over."""
    p = _make_gp(n=12, D=3, E=2, seed=4)
    m = torch.tensor([0.2, -0.4, 0.1], dtype=DT)
    S = torch.diag(torch.tensor([0.5, -200.0, 0.2], dtype=DT))
    M, V, C = gp_moment_match(p, m, S, analytic_grad=analytic_grad)
    assert torch.isnan(M).all() and torch.isnan(V).all() and torch.isnan(C).all()
    M, V, C = gp_moment_match(p, m, S.abs(), analytic_grad=analytic_grad)
    assert torch.isfinite(M).all() and torch.isfinite(V).all() and torch.isfinite(C).all()


# ----------------------------------------------------------------------------------------------
# 3. sine squashing
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("F", [1, 2])
def test_sin_vs_monte_carlo(F: int) -> None:
    g = _gen(10 + F)
    m = torch.randn(F, generator=g, dtype=DT)
    S = torch.tensor([[0.8, 0.5], [0.5, 0.6]], dtype=DT)[:F, :F]  # correlated for F = 2
    u_max = torch.tensor([2.0, 0.7], dtype=DT)[:F]
    M, V, C = sin_moment_match(u_max, m, S)
    x = _sample(m, S, N_MC, seed=20 + F)
    u = u_max * torch.sin(x)
    _assert_mc(M, u, "mean")
    _assert_mc(V, _cov_stats(u, u), "covariance")
    _assert_mc(S @ C, _cov_stats(x, u), "Cov[x, u]")


@pytest.mark.parametrize("big", [60.0, 800.0])
def test_sin_at_huge_variance_is_finite_and_exact(big: float) -> None:
    """An angle whose predicted variance has grown past e^709's reach (800 rad², as after a
    few uncertain turns) beside a certain one: the moments stay finite and match Monte Carlo
    (the wrapped angle is then uniform: mean 0, Var[sin] = u²/2); 60 rad² takes the other
    branch of the covariance formula. Before, 0·inf made the whole covariance NaN."""
    m = torch.tensor([0.3, -1.1], dtype=DT)
    S = torch.tensor([[big, 0.9], [0.9, 0.05]], dtype=DT)
    u_max = torch.tensor([2.0, 0.7], dtype=DT)
    M, V, C = sin_moment_match(u_max, m, S)
    assert torch.isfinite(M).all() and torch.isfinite(V).all() and torch.isfinite(C).all()
    torch.testing.assert_close(V[0, 0], torch.tensor(2.0, dtype=DT), rtol=1e-12, atol=0)
    x = _sample(m, S, N_MC, seed=23)
    u = u_max * torch.sin(x)
    _assert_mc(M, u, "mean")
    _assert_mc(V, _cov_stats(u, u), "covariance")
    _assert_mc(S @ C, _cov_stats(x, u), "Cov[x, u]")


def test_sin_gradients_at_huge_variance() -> None:
    """Finite differences through both branches (mean variances above and below 50) and past
    the overflow of exp(S); the one-node backward agrees with autograd through the plain ops."""
    for big in (40.0, 70.0, 900.0):
        m = torch.tensor([0.4, 1.2], dtype=DT, requires_grad=True)
        L = torch.tensor([[math.sqrt(big), 0.0], [0.3, 0.4]], dtype=DT, requires_grad=True)
        u_max = torch.tensor([1.0, 2.0], dtype=DT, requires_grad=True)

        def out(u, m, L, plain: bool = False):
            return (sines_module._sin_plain if plain else sin_moment_match)(u, m, _S_from_L(L))

        assert torch.autograd.gradcheck(out, (u_max, m, L))
        ct = [torch.ones(2, dtype=DT), torch.ones(2, 2, dtype=DT), torch.ones(2, 2, dtype=DT)]
        for a, b in zip(
            torch.autograd.grad(out(u_max, m, L), (u_max, m, L), ct),
            torch.autograd.grad(out(u_max, m, L, plain=True), (u_max, m, L), ct),
            strict=True,
        ):
            assert torch.isfinite(a).all()
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-13)


# ----------------------------------------------------------------------------------------------
# 4. saturating cost
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("singular_W", [False, True])
def test_saturating_cost_vs_monte_carlo(singular_W: bool) -> None:
    g = _gen(30)
    D = 3
    m = 0.5 * torch.randn(D, generator=g, dtype=DT)
    S = _rand_cov(D, 0.7, g)
    z = torch.tensor([0.3, 0.0, -0.2], dtype=DT)
    A = torch.randn(D, 2 if singular_W else D, generator=g, dtype=DT)
    W = A @ A.T
    mean, var = saturating_cost(m, S, z, W, return_variance=True)
    assert torch.equal(mean, saturating_cost(m, S, z, W))
    x = _sample(m, S, N_MC, seed=31)
    d = x - z
    c = 1 - torch.exp(-0.5 * ((d @ W) * d).sum(-1))
    _assert_mc(mean, c, "E[c]")
    _assert_mc(var, (c - c.mean()) ** 2, "Var[c]")


# ----------------------------------------------------------------------------------------------
# 5. policy chain and one propagation step
# ----------------------------------------------------------------------------------------------
def _step_setup():
    rbf = _make_gp(n=10, D=2, E=1, seed=40, with_iK=False)
    u_max = torch.tensor([1.5], dtype=DT)
    dyn = _make_gp(n=25, D=3, E=2, seed=41)
    m = torch.tensor([0.2, -0.3], dtype=DT)
    return rbf, u_max, dyn, m


def _delta_samples(dyn: GPMomentParams, xt: torch.Tensor, seed: int) -> torch.Tensor:
    """Exact draws of the GP prediction: posterior mean plus latent posterior noise."""
    f, var = _posterior(dyn, xt)
    return f + var.clamp_min(0).sqrt() * torch.randn(f.shape, generator=_gen(seed), dtype=DT)


def test_propagate_step_vs_monte_carlo_of_gaussian_joint() -> None:
    """Given a Gaussian joint [x; u] (the moment-matching assumption) the step is exact.

    Draw [x; u] ~ N(m_joint, S_joint) with the policy's matched moments, then Delta from the GP,
    and x' = x + Delta: the mean and covariance of x' must match propagate_step within MC error.
    This checks the joint covariance, Cov[x, Delta] = S_joint[:D] C_d and the sum for S'.
    """
    rbf, u_max, dyn, m = _step_setup()
    S = _rand_cov(2, 0.4, _gen(42))
    Mu, Su, Cxu = squashed_policy_moments(rbf, u_max, m, S)
    Sxu = S @ Cxu
    m_j = torch.cat([m, Mu])
    S_j = torch.cat([torch.cat([S, Sxu], 1), torch.cat([Sxu.T, Su], 1)], 0)
    m1, S1 = propagate_step(m, S, _policy(rbf, u_max), _dynamics(dyn))

    xt = _sample(m_j, S_j, N_MC, seed=43)
    x1 = xt[:, :2] + _delta_samples(dyn, xt, seed=44)
    _assert_mc(m1, x1, "next mean")
    _assert_mc(S1, _cov_stats(x1, x1), "next covariance")


def test_closed_loop_step_small_uncertainty() -> None:
    """True closed loop x -> u = u_max sin(pi(x)) -> x + Delta(x, u) at a small S.

    The joint [x; u] is not Gaussian, so moment matching is only approximate; its error shrinks
    faster than S (the policy is nearly linear over the input spread), so at std ~0.05 we allow
    5 SE plus 1% of the scale of each moment (the observed gap is ~0.5%; at std ~0.3 it is ~3%).
    """
    rbf, u_max, dyn, m = _step_setup()
    S = _rand_cov(2, 0.05, _gen(45))
    m1, S1 = propagate_step(m, S, _policy(rbf, u_max), _dynamics(dyn))
    x = _sample(m, S, N_MC, seed=46)
    u = u_max * torch.sin(_posterior(rbf, x)[0])
    x1 = x + _delta_samples(dyn, torch.cat([x, u], 1), seed=47)
    mc_S1 = torch.cov(x1.T)
    scale = mc_S1.diagonal().sqrt()
    se_S = _cov_stats(x1, x1).std(0) / math.sqrt(N_MC)
    assert bool(((m1 - x1.mean(0)).abs() <= Z_TOL * scale / math.sqrt(N_MC) + 0.01 * scale).all())
    assert bool(((S1 - mc_S1).abs() <= Z_TOL * se_S + 0.01 * torch.outer(scale, scale)).all())


def test_squashed_policy_cross_covariance() -> None:
    """Cov[x, u] = S C_rbf C_sin holds in the linearised sense; exact as S -> 0.

    At std 0.05 the policy's moments match MC within noise; at std 0.3 the chained cross-covariance
    is off by ~6% and S_u by ~2% (u~ is not Gaussian), hence the two tolerances.
    """
    rbf, u_max, _, m = _step_setup()
    for scale, rtol in [(0.05, 0.01), (0.3, 0.1)]:
        S = _rand_cov(2, scale, _gen(50))
        Mu, Su, Cxu = squashed_policy_moments(rbf, u_max, m, S)
        x = _sample(m, S, N_MC, seed=51)
        u = u_max * torch.sin(_posterior(rbf, x)[0])
        cov_xu = _cov_stats(x, u)
        se = cov_xu.std(0) / math.sqrt(N_MC)
        ref = cov_xu.mean(0)
        assert bool(((S @ Cxu - ref).abs() <= Z_TOL * se + rtol * ref.abs().max()).all()), scale
        torch.testing.assert_close(Mu, u.mean(0), rtol=rtol, atol=Z_TOL * 1e-3)
        torch.testing.assert_close(Su, torch.cov(u.T).reshape(1, 1), rtol=rtol / 2, atol=0)


# ----------------------------------------------------------------------------------------------
# 6. gradients
# ----------------------------------------------------------------------------------------------
def _S_from_L(L: torch.Tensor) -> torch.Tensor:
    return L @ L.T + 1e-2 * torch.eye(L.shape[0], dtype=DT)


def _gp_grad_inputs(with_iK: bool, seed: int):
    p = _make_gp(n=6, D=2, E=2, seed=seed, with_iK=with_iK)
    g = _gen(seed + 1)
    m = 0.3 * torch.randn(2, generator=g, dtype=DT)
    L = 0.4 * torch.randn(2, 2, generator=g, dtype=DT)
    inputs = [m, L, p.beta, p.lengthscales, p.signal_variance + 0.1, p.X]
    if with_iK:
        inputs.append(p.iK)
    inputs = tuple(t.clone().requires_grad_() for t in inputs)

    def fn(m, L, beta, ell, sf2, X, iK=None, analytic_grad=True):
        return gp_moment_match(
            GPMomentParams(X, beta, iK, ell, sf2), m, _S_from_L(L), analytic_grad=analytic_grad
        )

    return fn, inputs


@pytest.mark.parametrize("analytic_grad", [True, False], ids=["analytic", "autograd"])
@pytest.mark.parametrize("with_iK", [True, False], ids=["gp", "rbf"])
def test_gradcheck_gp_moment_match(with_iK: bool, analytic_grad: bool) -> None:
    """All inputs (m, S = L L^T + eps I, beta, ell, alpha^2, X and iK) of both backward paths."""
    fn, inputs = _gp_grad_inputs(with_iK, seed=60)
    assert torch.autograd.gradcheck(lambda *a: fn(*a, analytic_grad=analytic_grad), inputs)


@pytest.mark.parametrize("with_iK", [True, False], ids=["gp", "rbf"])
def test_analytic_backward_matches_autograd(with_iK: bool) -> None:
    """The hand-written backward agrees with autograd through the forward, for a random
    cotangent of all three outputs, larger n and E = 3 (so off-diagonal pairs exist)."""
    p = _make_gp(n=25, D=3, E=3, seed=62, with_iK=with_iK)
    g = _gen(63)
    m = 0.3 * torch.randn(3, generator=g, dtype=DT)
    S = _rand_cov(3, 0.6, g)
    grads = []
    for analytic_grad in (True, False):
        inputs = [m, S, p.beta, p.lengthscales, p.signal_variance, p.X]
        inputs = [t.clone().requires_grad_() for t in inputs + ([p.iK] if with_iK else [])]
        iK = inputs[6] if with_iK else None
        params = GPMomentParams(inputs[5], inputs[2], iK, inputs[3], inputs[4])
        out = gp_moment_match(params, inputs[0], inputs[1], analytic_grad=analytic_grad)
        ct = _gen(64)
        loss = sum((o * torch.randn(o.shape, generator=ct, dtype=DT)).sum() for o in out)
        grads.append(torch.autograd.grad(loss, inputs))
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def _moments_and_grads(
    p: GPMomentParams,
    m: torch.Tensor,
    S: torch.Tensor,
    analytic_grad: bool,
    which: list[str] | None = None,
) -> tuple[list[torch.Tensor], tuple[torch.Tensor, ...]]:
    """Moments and the gradients of a random cotangent for the inputs named in ``which``."""
    base = {"m": m, "S": S, "beta": p.beta, "lengthscales": p.lengthscales}
    base |= {"signal_variance": p.signal_variance, "X": p.X}
    if p.iK is not None:
        base["iK"] = p.iK
    which = list(base) if which is None else which
    t = {k: (v.clone().requires_grad_() if k in which else v.clone()) for k, v in base.items()}
    params = GPMomentParams(t["X"], t["beta"], t.get("iK"), t["lengthscales"], t["signal_variance"])
    out = gp_moment_match(params, t["m"], t["S"], analytic_grad=analytic_grad)
    ct = _gen(64)
    loss = torch.stack([(o * torch.randn(o.shape, generator=ct, dtype=DT)).sum() for o in out])
    return [o.detach() for o in out], torch.autograd.grad(loss.sum(), [t[k] for k in which])


@pytest.mark.parametrize("block", [1, 600, None], ids=["rows1", "rows4", "default"])
@pytest.mark.parametrize("with_iK", [True, False], ids=["gp", "rbf"])
def test_blocked_pair_products(
    with_iK: bool, block: int | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The pair matrices are made in blocks of rows (one row, 4 rows with a remainder, all at
    once): moments and gradients agree with autograd through the unblocked forward."""
    if block is not None:
        monkeypatch.setattr(gp0_plan, "BLOCK", block)
    p = _make_gp(n=25, D=3, E=3, seed=66, with_iK=with_iK)
    g = _gen(67)
    m = 0.3 * torch.randn(3, generator=g, dtype=DT)
    S = _rand_cov(3, 0.6, g)
    out_a, grads_a = _moments_and_grads(p, m, S, analytic_grad=True)
    out_b, grads_b = _moments_and_grads(p, m, S, analytic_grad=False)
    for a, b in zip([*out_a, *grads_a], [*out_b, *grads_b], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    with torch.no_grad():  # the forward without the products for the backward
        for a, b in zip(gp_moment_match(p, m, S), out_b, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(("E", "D"), [(1, 3), (3, 3), (1, 5)])
@pytest.mark.parametrize("with_iK", [True, False], ids=["gp", "rbf"])
def test_backward_of_a_subset_of_inputs(with_iK: bool, E: int, D: int) -> None:
    """Only some inputs need gradients (the GP's m and S in policy optimisation; the policy's
    centres, weights and lengthscales): those gradients are unchanged. D = 5 > E + 2P uses the
    other form of the quadratic forms."""
    p = _make_gp(n=20, D=D, E=E, seed=68, with_iK=with_iK)
    g = _gen(69)
    m = 0.3 * torch.randn(D, generator=g, dtype=DT)
    S = _rand_cov(D, 0.6, g)
    subsets = [["m", "S"], ["X", "beta", "lengthscales"], ["beta"], ["signal_variance"]]
    if with_iK:
        subsets.append(["iK", "S"])
    for which in subsets:
        _, grads_a = _moments_and_grads(p, m, S, analytic_grad=True, which=which)
        _, grads_b = _moments_and_grads(p, m, S, analytic_grad=False, which=which)
        for a, b in zip(grads_a, grads_b, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_cached_weights_follow_in_place_changes() -> None:
    """beta beta^T - iK is cached on the parameters; changing beta or iK in place refreshes it."""
    p = _make_gp(n=15, D=3, E=2, seed=70)
    assert p.iK is not None
    m, S = torch.zeros(3, dtype=DT), _rand_cov(3, 0.5, _gen(71))
    gp_moment_match(p, m, S)
    with torch.no_grad():
        p.beta.mul_(1.5)
    fresh = GPMomentParams(p.X, p.beta.clone(), p.iK.clone(), p.lengthscales, p.signal_variance)
    for a, b in zip(gp_moment_match(p, m, S), gp_moment_match(fresh, m, S), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    with torch.no_grad():
        p.iK.mul_(0.5)
    fresh = GPMomentParams(p.X, p.beta.clone(), p.iK.clone(), p.lengthscales, p.signal_variance)
    for a, b in zip(gp_moment_match(p, m, S), gp_moment_match(fresh, m, S), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_far_from_data_gives_prior() -> None:
    """Far from the data Q and q underflow: the moments are the prior's, finite and fast."""
    p = _make_gp(n=30, D=3, E=2, seed=65)
    m = torch.full((3,), 1e3, dtype=DT, requires_grad=True)
    M, V, C = gp_moment_match(p, m, 0.1 * torch.eye(3, dtype=DT))
    torch.testing.assert_close(M, torch.zeros(2, dtype=DT), rtol=0, atol=1e-300)
    torch.testing.assert_close(V, torch.diag(p.signal_variance), rtol=0, atol=1e-300)
    torch.testing.assert_close(C, torch.zeros(3, 2, dtype=DT), rtol=0, atol=1e-300)
    (g,) = torch.autograd.grad(M.sum() + V.sum(), m)
    assert bool(torch.isfinite(g).all())


def test_gradcheck_sin_and_cost() -> None:
    g = _gen(62)
    m = torch.randn(2, generator=g, dtype=DT).requires_grad_()
    L = (0.5 * torch.randn(2, 2, generator=g, dtype=DT)).requires_grad_()
    u_max = torch.tensor([1.0, 2.0], dtype=DT, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda m, L, u: sin_moment_match(u, m, _S_from_L(L)), (m, L, u_max)
    )
    z = torch.tensor([0.1, -0.2], dtype=DT, requires_grad=True)
    W = torch.tensor([[1.0, 0.3], [0.3, 0.5]], dtype=DT)
    assert torch.autograd.gradcheck(
        lambda m, L, z: saturating_cost(m, _S_from_L(L), z, W, return_variance=True), (m, L, z)
    )


def test_sin_and_cost_backward_match_autograd_and_gradgradcheck() -> None:
    """The one-node sine and cost match autograd through their plain ops (all inputs, F = 1
    and correlated F = 2, both cost outputs) and stay twice differentiable."""
    g = _gen(63)
    for F in (1, 2):
        m = torch.randn(F, generator=g, dtype=DT).requires_grad_()
        L = (0.5 * torch.randn(F, F, generator=g, dtype=DT)).requires_grad_()
        u_max = (1.0 + torch.rand(F, generator=g, dtype=DT)).requires_grad_()
        inputs = (u_max, m, L)
        ct = [torch.randn(s, generator=g, dtype=DT) for s in [(F,), (F, F), (F, F)]]

        def sin_out(u, m, L, plain: bool = False):
            return (sines_module._sin_plain if plain else sin_moment_match)(u, m, _S_from_L(L))

        for a, b in zip(
            torch.autograd.grad(sin_out(*inputs), inputs, ct),
            torch.autograd.grad(sin_out(*inputs, plain=True), inputs, ct),
            strict=True,
        ):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)
        assert torch.autograd.gradgradcheck(sin_out, inputs)
    D = 3
    m = torch.randn(D, generator=g, dtype=DT).requires_grad_()
    L = (0.5 * torch.randn(D, D, generator=g, dtype=DT)).requires_grad_()
    z = torch.randn(D, generator=g, dtype=DT).requires_grad_()
    A = torch.randn(D, 2, generator=g, dtype=DT).requires_grad_()  # singular W = A A^T
    inputs = (m, L, z, A)

    def cost_out(m, L, z, A, plain: bool = False):
        if plain:
            return cost_module._saturating_cost_plain(m, _S_from_L(L), z, A @ A.T, True)
        return saturating_cost(m, _S_from_L(L), z, A @ A.T, return_variance=True)

    ct = [torch.tensor(0.7, dtype=DT), torch.tensor(-1.3, dtype=DT)]
    for a, b in zip(
        torch.autograd.grad(cost_out(*inputs), inputs, ct),
        torch.autograd.grad(cost_out(*inputs, plain=True), inputs, ct),
        strict=True,
    ):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-13)
    assert torch.autograd.gradcheck(cost_out, inputs)
    assert torch.autograd.gradgradcheck(cost_out, inputs)


def _rollout_problem():
    rbf = _make_gp(n=5, D=2, E=1, seed=70, with_iK=False)
    dyn = _make_gp(n=10, D=3, E=2, seed=71)
    u_max = torch.tensor([1.2], dtype=DT)
    m0 = torch.tensor([0.1, -0.2], dtype=DT)
    S0 = 0.05 * torch.eye(2, dtype=DT)
    W = torch.diag(torch.tensor([1.0, 0.5], dtype=DT))
    z = torch.zeros(2, dtype=DT)

    def total_cost(Xp, beta, ell, checkpoint: bool) -> torch.Tensor:
        pol = GPMomentParams(Xp, beta, None, ell, rbf.signal_variance)
        _, _, c = rollout(
            m0,
            S0,
            _policy(pol, u_max),
            _dynamics(dyn),
            3,
            cost=lambda m, S: saturating_cost(m, S, z, W),
            checkpoint=checkpoint,
        )
        assert c is not None
        return c.sum()

    params = tuple(t.clone().requires_grad_() for t in (rbf.X, rbf.beta, rbf.lengthscales))
    return total_cost, params


@pytest.mark.parametrize("checkpoint", [True, False])
def test_gradcheck_rollout(checkpoint: bool) -> None:
    total_cost, params = _rollout_problem()
    assert torch.autograd.gradcheck(lambda *p: total_cost(*p, checkpoint), params)


def test_checkpoint_gradients_agree() -> None:
    total_cost, params = _rollout_problem()
    grads = {}
    for ck in (True, False):
        value = total_cost(*params, ck)
        grads[ck] = (value.detach(), *torch.autograd.grad(value, params))
    for a, b in zip(grads[True], grads[False], strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


# ----------------------------------------------------------------------------------------------
# 7. shapes, symmetry, PSD, memory
# ----------------------------------------------------------------------------------------------
def test_rollout_shapes_symmetry_psd() -> None:
    rbf = _make_gp(n=8, D=3, E=2, seed=80, with_iK=False)
    dyn = _make_gp(n=20, D=5, E=3, seed=81)
    u_max = torch.tensor([1.0, 0.5], dtype=DT)
    m0 = torch.zeros(3, dtype=DT)
    S0 = 0.1 * torch.eye(3, dtype=DT)
    W, z = torch.eye(3, dtype=DT), torch.ones(3, dtype=DT)
    with torch.no_grad():
        means, covs, c = rollout(m0, S0, _policy(rbf, u_max), _dynamics(dyn), 6)
        _, _, costs = rollout(
            m0,
            S0,
            _policy(rbf, u_max),
            _dynamics(dyn),
            6,
            cost=lambda m, S: saturating_cost(m, S, z, W),
        )
    assert means.shape == (7, 3) and covs.shape == (7, 3, 3) and c is None
    assert costs is not None and costs.shape == (6,)
    for t in range(6):  # the cost of the state after each step
        assert torch.equal(costs[t], saturating_cost(means[t + 1], covs[t + 1], z, W))
    assert torch.equal(means[0], m0) and torch.equal(covs[0], S0)
    torch.testing.assert_close(covs, covs.transpose(-1, -2), rtol=0, atol=0)
    assert float(torch.linalg.eigvalsh(covs).min()) > 0
    for p, E, D in [(dyn, 3, 5), (rbf, 2, 3)]:
        M, V, C = gp_moment_match(p, torch.zeros(D, dtype=DT), _rand_cov(D, 0.5, _gen(82)))
        assert M.shape == (E,) and V.shape == (E, E) and C.shape == (D, E)
        assert torch.equal(V, V.T) and float(torch.linalg.eigvalsh(V).min()) > -1e-12
    _, Vs, _ = sin_moment_match(
        u_max, torch.tensor([0.3, 2.0], dtype=DT), torch.tensor([[2.0, 1.9], [1.9, 2.0]], dtype=DT)
    )
    assert float(torch.linalg.eigvalsh(Vs).min()) > -1e-12


def test_no_n_n_D_tensor() -> None:
    """n = 1500, D = 48: an (n, n, D) float64 tensor is 864 MB, (n, n) is 18 MB.

    Run in a fresh process so that the peak RSS of value + gradient is not masked by other tests.
    """
    root = Path(__file__).resolve().parents[1]
    code = textwrap.dedent(
        f"""
        import resource, sys, torch
        sys.path.insert(0, {str(root)!r})
        torch.set_num_threads(1)
        from pi_pilco.moments.gp0 import GPMomentParams, gp_moment_match
        n, D, E = 1500, 48, 1
        g = torch.Generator().manual_seed(0)
        X = torch.randn(n, D, generator=g, dtype=torch.float64)
        iK = 1e-3 * torch.eye(n, dtype=torch.float64)[None]
        beta = torch.randn(E, n, generator=g, dtype=torch.float64)
        ell = torch.full((E, D), 3.0, dtype=torch.float64, requires_grad=True)
        p = GPMomentParams(X, beta, iK, ell, torch.ones(E, dtype=torch.float64))
        m = torch.zeros(D, dtype=torch.float64, requires_grad=True)
        S = 0.1 * torch.eye(D, dtype=torch.float64)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        M, V, C = gp_moment_match(p, m, S)
        (M.sum() + V.sum() + C.sum()).backward()
        after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print((after - before) / 1024)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert float(out.stdout.strip()) < 300.0, out.stdout  # MiB


# ----------------------------------------------------------------------------------------------
# 8. naive loop reference (guards the matrix-product expansion)
# ----------------------------------------------------------------------------------------------
def _naive(p: GPMomentParams, m: torch.Tensor, S: torch.Tensor):
    """gp0.m written out entry by entry with explicit inverses and determinants."""
    n, D = p.X.shape
    E = p.beta.shape[0]
    eye = torch.eye(D, dtype=DT)
    M = torch.zeros(E, dtype=DT)
    C = torch.zeros(D, E, dtype=DT)
    Lam_inv = [torch.diag(p.lengthscales[a] ** -2) for a in range(E)]
    for a in range(E):
        Lam = torch.linalg.inv(Lam_inv[a])
        iSL = torch.linalg.inv(S + Lam)
        c = p.signal_variance[a] / torch.sqrt(torch.det(S @ Lam_inv[a] + eye))
        for i in range(n):
            nu = p.X[i] - m
            q = c * torch.exp(-0.5 * nu @ iSL @ nu)
            M[a] += p.beta[a, i] * q
            C[:, a] += p.beta[a, i] * q * (iSL @ nu)
    V = torch.zeros(E, E, dtype=DT)
    for a in range(E):
        for b in range(E):
            R = S @ (Lam_inv[a] + Lam_inv[b]) + eye
            iR = torch.linalg.inv(R)
            Q = torch.zeros(n, n, dtype=DT)
            for i in range(n):
                for j in range(n):
                    nu_i, nu_j = p.X[i] - m, p.X[j] - m
                    ka = p.signal_variance[a] * torch.exp(-0.5 * nu_i @ Lam_inv[a] @ nu_i)
                    kb = p.signal_variance[b] * torch.exp(-0.5 * nu_j @ Lam_inv[b] @ nu_j)
                    zij = Lam_inv[a] @ nu_i + Lam_inv[b] @ nu_j
                    Q[i, j] = (
                        ka * kb / torch.sqrt(torch.det(R)) * torch.exp(0.5 * zij @ iR @ S @ zij)
                    )
            V[a, b] = p.beta[a] @ Q @ p.beta[b]
            if a == b and p.iK is not None:
                V[a, b] += p.signal_variance[a] - torch.trace(p.iK[a] @ Q)
    return M, V - torch.outer(M, M), C


@pytest.mark.parametrize("with_iK", [True, False], ids=["gp", "rbf"])
def test_against_naive_reference(with_iK: bool) -> None:
    p = _make_gp(n=5, D=3, E=3, seed=90, with_iK=with_iK)
    g = _gen(91)
    m = 0.5 * torch.randn(3, generator=g, dtype=DT)
    S = _rand_cov(3, 0.8, g)
    for got, ref in zip(gp_moment_match(p, m, S), _naive(p, m, S), strict=True):
        torch.testing.assert_close(got, ref, rtol=0, atol=1e-10)
