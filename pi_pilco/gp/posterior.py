"""The exported posterior of :class:`~pi_pilco.gp.GPDynamicsModel`: the detached ``X, beta,
iK`` and hyperparameters that analytic moment matching (:mod:`pi_pilco.moments.gp0`) and the
plain-torch prediction need, computed from the raw-unit hyperparameters with our own Cholesky
factorisations (jitter relative to the signal variance, a :class:`GPFitError` naming the
matrix instead of GPyTorch's NotPSDError).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from pi_pilco.moments.gp0 import GPMomentParams

__all__ = [
    "JITTERS",
    "GPFitError",
    "cholesky_with_jitter",
    "posterior",
    "predictive",
    "predictive_mean_with_input_gradients",
    "predictive_with_input_gradients",
    "se_kernel",
]

DTYPE = torch.float64
#: Relative jitters tried (times the signal variance) when a Cholesky factorisation fails.
JITTERS: tuple[float, ...] = (0.0, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4)


class GPFitError(RuntimeError):
    """Raised when the GP cannot be trained or its matrices cannot be factorised."""


def se_kernel(a: Tensor, b: Tensor, ls: Tensor, sv: Tensor, centre: Tensor | None = None) -> Tensor:
    """ARD squared-exponential kernel ``(E, n, m)`` between ``a (n, D)`` and ``b (m, D)``.

    :param centre: subtracted from both before the expanded squared distance (which it
        keeps from cancelling); default ``a``'s mean. A fixed one makes each row's rounding
        independent of the other rows.
    """
    centre = a.mean(0) if centre is None else centre
    aa = (a - centre) / ls[:, None, :]
    bb = (b - centre) / ls[:, None, :]
    sq = aa.pow(2).sum(-1)[:, :, None] + bb.pow(2).sum(-1)[:, None, :] - 2 * aa @ bb.mT
    return sv[:, None, None] * torch.exp(-0.5 * sq.clamp_min(0.0))


def cholesky_with_jitter(mat: Tensor, scale: float, what: str) -> tuple[Tensor, float]:
    """Cholesky factor with jitter escalation; raises :class:`GPFitError` instead of hanging.

    :param mat: symmetric matrix ``(k, k)``.
    :param scale: what the relative :data:`JITTERS` multiply (the signal variance).
    :param what: names the matrix, output index and sizes in the error message.
    """
    if not (math.isfinite(scale) and bool(torch.isfinite(mat).all())):
        raise GPFitError(
            f"Cholesky impossible for {what}: non-finite matrix or signal variance {scale:.3g} "
            "(NaN/inf hyperparameters?); no jitter can help"
        )
    eye = torch.eye(mat.shape[-1], dtype=mat.dtype)
    for rel in JITTERS:
        chol, info = torch.linalg.cholesky_ex(mat + rel * scale * eye)
        if int(info) == 0 and bool(torch.isfinite(chol).all()):
            return chol, rel * scale
    raise GPFitError(
        f"Cholesky failed for {what} even with jitter {JITTERS[-1] * scale:.3g} "
        f"({JITTERS[-1]:g} x signal variance {scale:.3g}): not positive definite "
        "(negative noise variance?)"
    )


def posterior(
    hyp: dict[str, Tensor],
    inducing_jitter: float,
    sparse_method: Literal["dtc", "fitc"],
) -> GPMomentParams:
    """The posterior of the GP whose raw-unit data and hyperparameters are ``hyp``.

    For the sparse model (``hyp`` holds ``inducing_points``) ``X`` holds the inducing inputs and
    ``iK`` is ``K_ZZ⁻¹ - (K_ZZ + K_ZX Λ⁻¹ K_XZ)⁻¹``, so that mean = k(x, X) β and latent
    variance = α² - k(x, X) iK k(X, x) in both cases.

    :param hyp: ``X``, ``Y``, ``lengthscales``, ``signal_variance``, ``noise_variance`` and
        optionally ``inducing_points`` (see :meth:`~pi_pilco.gp.GPDynamicsModel.get_state`).
    :param inducing_jitter: jitter always on K_ZZ, relative to α².
    :param sparse_method: ``"dtc"`` or ``"fitc"`` predictive equations of the sparse model.
    :raises GPFitError: if a Cholesky factor fails even with jitter (names output and n).
    """
    x, y, ls = hyp["X"], hyp["Y"], hyp["lengthscales"]
    sv, sn = hyp["signal_variance"], hyp["noise_variance"]
    n, e = x.shape[0], ls.shape[0]
    z = hyp.get("inducing_points")
    ik, beta, jit = [], [], []
    if z is None:
        kxx = se_kernel(x, x, ls, sv)
        for i in range(e):
            kmat = kxx[i] + sn[i] * torch.eye(n, dtype=DTYPE)
            chol, j = cholesky_with_jitter(kmat, float(sv[i]), f"output {i} (n={n})")
            ik.append(torch.cholesky_inverse(chol))
            beta.append(torch.cholesky_solve(y[:, i : i + 1], chol)[:, 0])
            jit.append(j)
    else:
        m = z.shape[0]
        kzz, kzx = se_kernel(z, z, ls, sv), se_kernel(z, x, ls, sv)
        eye = torch.eye(m, dtype=DTYPE)
        for i in range(e):
            what = f"output {i} (n={n}, m={m} inducing)"
            base = inducing_jitter * sv[i]
            lz, j = cholesky_with_jitter(kzz[i] + base * eye, float(sv[i]), "K_ZZ of " + what)
            j = j + float(base)
            v = torch.linalg.solve_triangular(lz, kzx[i], upper=False)  # Lz⁻¹ K_ZX
            lam = sn[i].expand(n)
            if sparse_method == "fitc":  # Λ = σ² + diag(K_XX - Q_XX)
                lam = lam + (sv[i] - v.pow(2).sum(0)).clamp_min(0.0)
            a = v / lam.sqrt()
            lb, _ = cholesky_with_jitter(eye + a @ a.mT, 1.0, "B = I + A Aᵀ of " + what)
            lz_inv = torch.linalg.solve_triangular(lz, eye, upper=False)
            w = torch.linalg.solve_triangular(lb, lz_inv, upper=False)  # Σ = WᵀW
            # iK = Lz⁻ᵀ (I - B⁻¹) Lz⁻¹ avoids subtracting two large inverses.
            mid = eye - torch.cholesky_inverse(lb)
            k_i = lz_inv.mT @ mid @ lz_inv
            ik.append(0.5 * (k_i + k_i.mT))
            beta.append(w.mT @ (w @ (kzx[i] @ (y[:, i] / lam))))
            jit.append(j)
    xz, jitter = (x if z is None else z).clone(), torch.tensor(jit, dtype=DTYPE)
    args = (xz, torch.stack(beta), torch.stack(ik), ls.clone(), sv.clone(), sn.clone(), jitter)
    return GPMomentParams(*args, sparse=z is not None)


def predictive(
    mp: GPMomentParams, x: Tensor, centre: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Posterior mean and latent variance ``(E, m)`` of ``mp`` at deterministic inputs
    ``x (m, D)``, differentiable in ``x`` (noise not included).

    :param mp: a GP's posterior (with ``iK``), e.g. :meth:`GPDynamicsModel.moment_params`.
    :param x: test inputs.
    :param centre: the kernel's centre (see :func:`se_kernel`).
    """
    mean, var, _, _ = _predictive(mp, x, gradients=False, centre=centre)
    return mean, var


def predictive_with_input_gradients(
    mp: GPMomentParams, x: Tensor, centre: Tensor | None = None
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`predictive` and its Jacobians in the inputs, in closed form.

    Each test point's mean and variance depend on its own input only, so the Jacobians are
    ``(E, m, D)``: ``∂μ/∂x = -Σ_n β_n k_n (x - X_n)/ℓ²`` and
    ``∂v/∂x = 2 Σ_n (k K⁻¹)_n k_n (x - X_n)/ℓ²`` (SE kernel). Cheaper than autograd, which
    would differentiate the ``k K⁻¹`` product again; the tests check them against autograd.

    :param mp: a GP's posterior (with ``iK``).
    :param x: test inputs ``(m, D)``.
    :param centre: the kernel's centre (see :func:`se_kernel`).
    :return: mean ``(E, m)``, latent variance ``(E, m)``, ``∂mean/∂x`` and ``∂var/∂x``.
    """
    mean, var, d_mean, d_var = _predictive(mp, x, gradients=True, centre=centre)
    assert d_mean is not None and d_var is not None
    return mean, var, d_mean, d_var


def predictive_mean_with_input_gradients(
    mp: GPMomentParams, x: Tensor, centre: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """The posterior mean ``(E, m)`` and its Jacobian in the inputs ``(E, m, D)`` alone: a
    cost of ``n`` per test point instead of the variance's ``n²``.

    The ``(E, m, n)`` kernel is the costly part, so it is built in as few passes over memory as
    possible: its log as one matrix product of inputs augmented with their squared norms, then
    an in-place exponential; the mean and ``Σ_n β_n k_n X_n`` (the Jacobian's sum) come from
    one more product, with ``[β, β ⊙ X]``. Unlike :func:`se_kernel` the squared distance is not
    clamped at zero: rounding may put a kernel value a relative 1e-15 above ``α²``, which no
    mean notices, and the clamp would cost a fifth of the time.

    :param mp: a GP's posterior.
    :param x: test inputs ``(m, D)``.
    :param centre: the kernel's centre (see :func:`se_kernel`).
    """
    centre = x.mean(0) if centre is None else centre
    ls, log_sv = mp.lengthscales[:, None, :], mp.signal_variance.log()[:, None, None]
    a = (x - centre) / ls  # (E, m, D)
    b = (mp.X - centre) / ls  # (E, n, D)
    ones_a = torch.ones_like(a[..., :1])
    ones_b = torch.ones_like(b[..., :1])
    # log k = log α² - ½|a|² - ½|b|² + a·b, one product of [a, 1, log α² - ½|a|²] and [b, -½|b|², 1]
    a_aug = torch.cat([a, ones_a, log_sv - 0.5 * a.pow(2).sum(-1, keepdim=True)], -1)
    b_aug = torch.cat([b, -0.5 * b.pow(2).sum(-1, keepdim=True), ones_b], -1)
    k = torch.bmm(a_aug, b_aug.mT).exp_()
    weights = torch.cat([mp.beta[:, :, None], mp.beta[:, :, None] * mp.X], -1)  # (E, n, 1 + D)
    out = torch.bmm(k, weights)
    mean = out[..., 0]
    d_mean = -(mean[..., None] * x - out[..., 1:]) * mp.lengthscales.pow(-2)[:, None, :]
    return mean, d_mean


def _predictive(
    mp: GPMomentParams, x: Tensor, gradients: bool, centre: Tensor | None = None
) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None]:
    assert mp.iK is not None, "an RBF network has no predictive variance"
    k = se_kernel(x, mp.X, mp.lengthscales, mp.signal_variance, centre)  # (E, m, n)
    mean = (k @ mp.beta[:, :, None])[..., 0]
    q = (k @ mp.iK) * k
    var = mp.signal_variance[:, None] - q.sum(-1)
    if not gradients:
        return mean, var, None, None
    inv_sq = mp.lengthscales.pow(-2)[:, None, :]  # (E, 1, D)
    kb = k * mp.beta[:, None, :]
    d_mean = -(kb.sum(-1, keepdim=True) * x - kb @ mp.X) * inv_sq
    d_var = 2.0 * (q.sum(-1, keepdim=True) * x - q @ mp.X) * inv_sq
    return mean, var, d_mean, d_var
