"""PILCO Gaussian-process dynamics model on GPyTorch.

One independent GP per output dimension (a batch of ``E`` GPs with ARD squared-exponential
kernels, zero mean and Gaussian likelihood), trained on targets ``Δo = o' - o`` by maximising the
exact marginal likelihood (or the Titsias SGPR bound above :attr:`sparse_threshold` points).

Conventions (all tensors float64, hyperparameters in the caller's units):

* ``lengthscales`` ``(E, D)`` are ℓ (not squared), ``signal_variance`` ``(E,)`` is α²,
  ``noise_variance`` ``(E,)`` is σ².
* Internally the inputs are standardised (shift and scale) and the targets only *scaled* by
  their root mean square (no shift, so the GP stays zero-mean on the raw targets). Every
  reported quantity is transformed back exactly; this makes one learning rate and GPyTorch's
  absolute Cholesky jitter meaningful for any units.
* Noise floor: σ² ≥ ``noise_floor`` × mean(y²) per output (GreaterThan constraint, default 1e-6,
  i.e. the floor implied by the signal-to-noise curb of 1000 in standard deviations).
* Penalties as in MATLAB PILCO's ``hypCurb``: ``((log ℓ - log std(x)) / log ls_curb)^p`` per
  lengthscale and ``((log α - log σ) / log snr_curb)^p`` per output, added to the negative log
  marginal likelihood (divided by n because GPyTorch's MLL is per data point).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Literal

import gpytorch
import numpy as np
import torch
from torch import Tensor

from pi_pilco.gp.gpytorch_model import BatchGP, InducingKernel, linalg_settings
from pi_pilco.gp.posterior import posterior, predictive
from pi_pilco.gp.training import train
from pi_pilco.moments.gp0 import GPMomentParams

__all__ = ["HYPERS", "FitReport", "GPDynamicsModel"]

logger = logging.getLogger(__name__)

ArrayLike = Tensor | np.ndarray
DTYPE = torch.float64
HYPERS = ("lengthscales", "signal_variance", "noise_variance")


@dataclass(frozen=True)
class FitReport:
    """Per-output summary of one call to :meth:`GPDynamicsModel.fit`."""

    lengthscales: Tensor  #: (E, D)
    signal_variance: Tensor  #: (E,)
    noise_variance: Tensor  #: (E,)
    mll_per_point: Tensor  #: (E,) log marginal likelihood (SGPR bound if sparse) / n, raw units
    n: int
    sparse: bool
    seconds: float


def _as_matrix(name: str, value: ArrayLike, cols: int, min_rows: int = 1) -> Tensor:
    """Validate a 2-D float array (shape, number of columns, finiteness) and cast to float64."""
    t = torch.as_tensor(value).to(DTYPE)
    if t.ndim != 2 or t.shape[1] != cols:
        raise ValueError(f"{name} must have shape (n, {cols}), got {tuple(t.shape)}")
    if t.shape[0] < min_rows:
        raise ValueError(f"{name} needs at least {min_rows} rows, got {t.shape[0]}")
    bad = int((~torch.isfinite(t)).sum())
    if bad:
        raise ValueError(f"{name} contains {bad} NaN/inf entries")
    return t.detach().clone(memory_format=torch.contiguous_format)


def _as_data(
    names: tuple[str, str], X: ArrayLike, Y: ArrayLike, d: int, e: int
) -> tuple[Tensor, Tensor]:
    """Validate a pair of inputs ``(n, d)`` and targets ``(n, e)`` with n >= 2."""
    x, y = _as_matrix(names[0], X, d, min_rows=2), _as_matrix(names[1], Y, e)
    if x.shape[0] != y.shape[0]:
        shapes = f"{names[0]} {tuple(x.shape)}, {names[1]} {tuple(y.shape)}"
        raise ValueError(f"{names[0]} and {names[1]} must have the same rows, got {shapes}")
    return x, y


class GPDynamicsModel:
    """PILCO dynamics model: ``E`` independent GPs from ``D`` inputs to target increments.

    :param input_dim: number of GP inputs D (state and action features).
    :param output_dim: number of outputs E.
    :param sparse_threshold: above this many points the SGPR approximation is used.
    :param num_inducing: number of shared inducing inputs of the sparse model.
    :param sparse_method: predictive equations of the sparse model: ``"dtc"`` (the Titsias
        SGPR/DTC posterior, consistent with the bound being optimised) or ``"fitc"``
        (PILCO ``gp2.m``; equals GPyTorch's default eval-mode SGPR prediction).
    :param learn_inducing: optimise the inducing inputs together with the hyperparameters.
    :param inducing_jitter: jitter always added to K_ZZ, relative to α² (part of the model:
        used identically in GPyTorch and in :meth:`moment_params`).
    :param noise_floor: lower bound on σ² relative to the targets' mean square.
    :param snr_curb: signal-to-noise ratio α/σ above which the penalty grows steeply.
    :param ls_curb: factor of the input std beyond which lengthscales are penalised.
    :param curb_power: even power of the penalties (30 in PILCO).
    :param seed: seed for the inducing-point subset.
    """

    #: restarts of a fit from its best iterate after a failed loss evaluation
    _FIT_RESTARTS = 2

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        *,
        sparse_threshold: int = 600,
        num_inducing: int = 200,
        sparse_method: Literal["dtc", "fitc"] = "dtc",
        learn_inducing: bool = True,
        inducing_jitter: float = 1e-6,
        noise_floor: float = 1e-6,
        snr_curb: float = 1000.0,
        ls_curb: float = 100.0,
        curb_power: int = 30,
        seed: int = 0,
    ) -> None:
        if min(input_dim, output_dim) < 1 or curb_power % 2 or sparse_method not in ("dtc", "fitc"):
            raise ValueError(
                f"need input_dim, output_dim >= 1, even curb_power, sparse_method 'dtc' or "
                f"'fitc'; got {input_dim}, {output_dim}, {curb_power}, {sparse_method!r}"
            )
        self.input_dim, self.output_dim = input_dim, output_dim
        self.sparse_threshold, self.num_inducing = sparse_threshold, num_inducing
        self.sparse_method = sparse_method
        self.learn_inducing, self.inducing_jitter = learn_inducing, inducing_jitter
        self.noise_floor, self.snr_curb, self.ls_curb = noise_floor, snr_curb, ls_curb
        self.curb_power, self.seed = curb_power, seed
        self.training_losses: list[float] = []
        self._hyp: dict[str, Tensor] = {}  # raw-unit hyperparameters, data, inducing inputs
        self._model: BatchGP | None = None
        self._moments: GPMomentParams | None = None

    @property
    def is_fitted(self) -> bool:
        """Whether hyperparameters and data are available (after fit or set_state)."""
        return all(k in self._hyp for k in ("X", "Y", *HYPERS))

    @property
    def is_sparse(self) -> bool:
        """Whether the current model uses inducing points."""
        return "inducing_points" in self._hyp

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise RuntimeError("GPDynamicsModel is not fitted; call fit() or set_state() first")

    def _scales(self) -> tuple[Tensor, Tensor, Tensor]:
        """Input mean/std (D,) and target root mean square (E,), zeros replaced by one."""
        x, y = self._hyp["X"], self._hyp["Y"]
        x_std, y_rms = x.std(0), y.pow(2).mean(0).sqrt()  # constant columns: scale 1
        one = torch.ones((), dtype=DTYPE)
        return x.mean(0), torch.where(x_std > 0, x_std, one), torch.where(y_rms > 0, y_rms, one)

    def _build(self, hyp: dict[str, Tensor]) -> BatchGP:
        """GPyTorch model in standardised units, initialised from raw-unit ``hyp``."""
        mu, sx, sy = self._scales()
        xs = (self._hyp["X"] - mu) / sx
        ys = (self._hyp["Y"] / sy).mT.contiguous()  # (E, n): one row per batch member
        floor = self.noise_floor
        lik = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=torch.Size([self.output_dim]),
            noise_constraint=gpytorch.constraints.GreaterThan(floor),
        )
        z = self._hyp.get("inducing_points")
        zs = None if z is None else (z - mu) / sx
        model = BatchGP(xs, ys, lik, zs, self.inducing_jitter).to(DTYPE)
        noise = (hyp["noise_variance"] / sy**2).clamp_min(2 * floor)  # must exceed the bound
        lik.noise = noise[:, None]
        model.base_kernel.outputscale = hyp["signal_variance"] / sy**2
        model.base_kernel.base_kernel.lengthscale = (hyp["lengthscales"] / sx)[:, None, :]
        if z is not None and not self.learn_inducing:
            model.covar_module.inducing_points.requires_grad_(False)
        return model

    def _extract(self, model: BatchGP) -> dict[str, Tensor]:
        """Raw-unit hyperparameters (and inducing inputs) from a standardised model."""
        mu, sx, sy = self._scales()
        kern = model.base_kernel
        out = {
            "lengthscales": kern.base_kernel.lengthscale.detach().reshape(self.output_dim, -1) * sx,
            "signal_variance": kern.outputscale.detach().reshape(-1) * sy**2,
            "noise_variance": model.likelihood.noise.detach().reshape(-1) * sy**2,
        }
        if isinstance(model.covar_module, InducingKernel):
            out["inducing_points"] = model.covar_module.inducing_points.detach() * sx + mu
        return {k: v.clone() for k, v in out.items()}

    def _loss(self, model: BatchGP, mll: gpytorch.mlls.ExactMarginalLogLikelihood) -> Tensor:
        """Negative MLL per point summed over outputs plus hypCurb penalties / n."""
        x, y = model.train_inputs[0], model.train_targets
        nll = -mll(model(x), y).sum()
        p = self.curb_power
        log_ls = model.base_kernel.base_kernel.lengthscale.log()  # inputs have unit std
        log_snr = 0.5 * (model.base_kernel.outputscale.log() - model.likelihood.noise.log()[:, 0])
        pen = (log_ls / math.log(self.ls_curb)).pow(p).sum()
        pen = pen + (log_snr / math.log(self.snr_curb)).pow(p).sum()
        return nll + pen / y.shape[-1]

    def fit(
        self,
        X: ArrayLike,
        Y: ArrayLike,
        iterations: int = 100,
        lr: float | None = None,
        optimizer: Literal["adam", "lbfgs"] = "lbfgs",
        warm_start: bool = True,
    ) -> FitReport:
        """Train the hyperparameters on inputs ``X (n, D)`` and targets ``Y (n, E)``.

        A loss evaluation that fails (a line search overshooting to hyperparameters whose
        kernel matrix has NaN entries, or a Cholesky failure) restarts the optimiser from the
        best iterate with a quarter of the step and half the iterations, at most twice; the
        best iterate seen is the result in any case.

        :param X: GP inputs.
        :param Y: targets (state increments); not shifted, the GP is zero-mean on them.
        :param iterations: maximum L-BFGS iterations (each may take several loss evaluations,
            all recorded in :attr:`training_losses`), or Adam steps.
        :param lr: step size in standardised units; default 1.0 for L-BFGS, 0.1 for Adam.
        :param optimizer: ``"lbfgs"`` (strong-Wolfe line search; converges far better per
            evaluation in our benchmarks) or ``"adam"``.
        :param warm_start: start from the previous hyperparameters if the model was fitted.
        :return: per-output hyperparameters and marginal log likelihood per point.
        :raises ValueError: for bad shapes, NaN/inf entries or fewer than 2 points.
        :raises GPFitError: if training fails before a single finite loss evaluation.
        """
        x, y = _as_data(("X", "Y"), X, Y, self.input_dim, self.output_dim)
        if optimizer not in ("adam", "lbfgs"):
            raise ValueError(f"optimizer must be 'adam' or 'lbfgs', got {optimizer!r}")
        step = lr if lr is not None else (1.0 if optimizer == "lbfgs" else 0.1)
        if iterations < 0 or step <= 0:
            raise ValueError(f"need iterations >= 0 and lr > 0, got {iterations}, {lr}")
        start = time.perf_counter()
        # a failed fit must leave the previous model usable, not half replaced
        saved = (self._hyp, self._model, self._moments, self.training_losses)
        try:
            return self._fit(x, y, iterations, step, optimizer, warm_start, start)
        except BaseException:
            self._hyp, self._model, self._moments, self.training_losses = saved
            raise

    def _fit(
        self,
        x: Tensor,
        y: Tensor,
        iterations: int,
        step: float,
        optimizer: str,
        warm_start: bool,
        start: float,
    ) -> FitReport:
        prev = self._hyp if warm_start and self.is_fitted else {}
        n, e = x.shape[0], self.output_dim
        self._hyp = {"X": x, "Y": y}
        _, sx, sy = self._scales()
        init = {k: prev[k] for k in HYPERS if prev}
        if not init:  # data-driven start: ℓ = std(x), α² = mean(y²), σ² = 1% of it
            init = {"lengthscales": sx.expand(e, -1), "signal_variance": sy**2}
            init["noise_variance"] = 0.01 * sy**2
        m = min(self.num_inducing, n)
        if n > self.sparse_threshold and m < n:
            # Fresh seeded random subset every fit so new regions of the data are covered.
            gen = torch.Generator().manual_seed(self.seed)
            self._hyp["inducing_points"] = x[torch.randperm(n, generator=gen)[:m]].clone()
        model = self._build(init)
        model.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(model.likelihood, model)
        self.training_losses = []
        loss = lambda: self._loss(model, mll)  # noqa: E731 (looked up per call: tests patch it)
        train(model, loss, iterations, step, optimizer, self._FIT_RESTARTS, self.training_losses)
        self._hyp.update(self._extract(model))
        self._model, self._moments = model, None
        ls, sv, sn = (self._hyp[k].clone() for k in HYPERS)
        mll_n, secs = self.marginal_log_likelihood(), time.perf_counter() - start
        report = FitReport(ls, sv, sn, mll_n, n, self.is_sparse, secs)
        for i in range(e):
            msg = "GP output %d (n=%d, sparse=%s, %.2fs): ls=%s sf2=%.4g sn2=%.4g mll/n=%.4f"
            hyp = (report.lengthscales[i].tolist(), report.signal_variance[i])
            extra = (report.noise_variance[i], report.mll_per_point[i])
            logger.info(msg, i, n, report.sparse, report.seconds, *hyp, *extra)
        return report

    def _gp(self) -> BatchGP:
        if self._model is None:
            self._model = self._build(self._hyp)
        return self._model

    def marginal_log_likelihood(self) -> Tensor:
        """GPyTorch's log marginal likelihood (SGPR bound if sparse) per point ``(E,)``, raw
        units, without penalties, at the current hyperparameters."""
        self._require_fitted()
        model = self._gp()
        model.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(model.likelihood, model)
        with torch.no_grad(), linalg_settings():
            val = mll(model(model.train_inputs[0]), model.train_targets)
        # Scaling the targets by s changes the log density by -log s per point.
        return val - self._scales()[2].log()

    def moment_params(self) -> GPMomentParams:
        """The posterior for analytic moment matching (cached): detached ``X, beta, iK`` and
        hyperparameters, see :func:`pi_pilco.gp.posterior.posterior`.

        :raises GPFitError: if a Cholesky factor fails even with jitter (names output and n).
        """
        self._require_fitted()
        if self._moments is None:
            self._moments = posterior(self._hyp, self.inducing_jitter, self.sparse_method)
        return self._moments

    def predict(self, Xstar: ArrayLike, include_noise: bool = False) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance ``(E, m)`` at deterministic inputs (plain torch).

        :param Xstar: test inputs ``(m, D)``.
        :param include_noise: add σ² to the latent variance.
        """
        mp = self.moment_params()
        assert mp.iK is not None and mp.noise_variance is not None  # a GP's posterior has both
        mean, var = predictive(mp, _as_matrix("Xstar", Xstar, self.input_dim))
        if include_noise:
            var = var + mp.noise_variance[:, None]
        return mean, var

    def gpytorch_predict(
        self, Xstar: ArrayLike, include_noise: bool = False
    ) -> tuple[Tensor, Tensor]:
        """Reference prediction through GPyTorch's own posterior (slower; for checks).

        For the sparse model the predictive flavour follows :attr:`sparse_method`
        (``sgpr_diagonal_correction`` on gives FITC, off gives DTC). After :meth:`set_state`
        the GPyTorch model is rebuilt with σ² clamped to twice the noise floor.

        :param Xstar: test inputs ``(m, D)``.
        :param include_noise: return the predictive variance of noisy observations.
        """
        self._require_fitted()
        xs = _as_matrix("Xstar", Xstar, self.input_dim)
        mu, sx, sy = self._scales()
        model = self._gp()
        model.eval()
        fitc = gpytorch.settings.sgpr_diagonal_correction(self.sparse_method == "fitc")
        with torch.no_grad(), linalg_settings(), fitc:
            post = model((xs - mu) / sx)
            if include_noise:
                post = model.likelihood(post)
            mean, var = post.mean, post.variance
        model.train()  # drop the cached prediction strategy
        return mean * sy[:, None], var * (sy**2)[:, None]

    def get_state(self) -> dict[str, Tensor]:
        """Hyperparameters, training data and inducing inputs as plain tensors (copies)."""
        self._require_fitted()
        return {k: v.detach().contiguous().clone() for k, v in self._hyp.items()}

    def set_state(self, state: dict[str, Tensor]) -> None:
        """Restore what :meth:`get_state` returned; the model is sparse iff the state holds
        ``inducing_points``. Values are not constrained (σ² = 0 is allowed, for tests)."""
        missing = {"X", "Y", *HYPERS} - set(state)
        if missing:
            raise ValueError(f"state is missing {sorted(missing)}")
        e, d = self.output_dim, self.input_dim
        x, y = _as_data(("state['X']", "state['Y']"), state["X"], state["Y"], d, e)
        hyp = {"X": x, "Y": y}
        for key, shape in zip(HYPERS, ((e, d), (e,), (e,)), strict=True):
            t = torch.as_tensor(state[key]).to(DTYPE).detach().clone()
            if tuple(t.shape) != shape:
                raise ValueError(f"state['{key}'] must have shape {shape}, got {tuple(t.shape)}")
            hyp[key] = t
        if "inducing_points" in state:
            hyp["inducing_points"] = _as_matrix(
                "state['inducing_points']", state["inducing_points"], d
            )
        self._hyp, self._model, self._moments = hyp, None, None
