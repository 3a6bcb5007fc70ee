"""The Π-GP likelihood of natural transitions at candidate contexts, and its maximisation:
:class:`PiTransitionLikelihood`, the arithmetic of :class:`~pi_pilco.GPContextEstimator`.

Everything is batched over independent episodes ``B``, with ``W`` transitions each (a mask
marks the kept ones), ``D`` GP inputs, ``E`` GP outputs, ``K`` context variables of which
``d`` are estimated, and ``P = d + E`` parameters per episode: the log estimated context
variables, then the log model-error variance per GP output.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import torch

from pi_mdp import PiTransform, buckingham
from pi_pilco.gp import GPDynamicsModel
from pi_pilco.gp.posterior import (
    posterior,
    predictive,
    predictive_mean_with_input_gradients,
    predictive_with_input_gradients,
    se_kernel,
)

__all__ = [
    "TIME_SCALINGS",
    "PiTransitionLikelihood",
    "check_likelihood_settings",
    "predictive_posterior",
]

DTYPE = torch.float64
_LOG_2PI = math.log(2 * math.pi)
#: how the predicted Π increment is carried to the candidate context's Π-step
TIME_SCALINGS = ("midpoint", "linear", "none")
TimeScaling = Literal["midpoint", "linear", "none"]


def _positive_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and 0 < value < math.inf


def check_likelihood_settings(time_scaling: Any, dof: Any, model_error: Any) -> None:
    """Refuse a time scaling, Student-t ``dof`` or ``model_error`` multiple the likelihood
    cannot use (see :class:`PiTransitionLikelihood`).

    :raises ValueError: naming the setting and the value.
    """
    if time_scaling not in TIME_SCALINGS:
        raise ValueError(f"time_scaling must be one of {TIME_SCALINGS}, got {time_scaling!r}")
    if dof is not None and not _positive_number(dof):
        raise ValueError(f"dof must be a positive number or None, got {dof!r}")
    if not _positive_number(model_error):
        raise ValueError(f"model_error must be a positive number, got {model_error!r}")


class PiTransitionLikelihood:
    """Log posterior of natural transitions under a Π-GP, its exact gradient and Fisher
    curvature in closed form, and Fisher scoring (see :mod:`pi_pilco.context_estimation`).

    :param posterior: the GP's exported posterior (with ``iK``).
    :param transform: the Π transform of the env's units.
    :param estimated: indices of the estimated variables among ``transform.context_names``.
    :param state_obs: the observation index of each GP output (the state the GP predicts
        increments of).
    :param training_context: the context of the GP's data.
    :param time_scaling: how the GP's increment over the training context's Π-step ``τ₀`` is
        carried to the candidate's ``r·τ₀``: ``"midpoint"`` ``r·μ(x + ½(r-1)·μ(x))`` (exact
        to second order in the step), ``"linear"`` ``r·μ(x)`` (first order), ``"none"``
        ``μ(x)`` (the transferred policy's approximation).
    :param angle_pairs: ``(cos index, sin index)`` of each angle among the observations, the
        GP inputs an angle's increment moves (``"midpoint"`` advances the inputs by a part of
        the predicted increment).
    :param dof: degrees of freedom ``ν`` of a Student-t likelihood of each Π increment (scale
        ``r²v + error``, the outputs independent): an increment the Π-dynamics cannot explain
        (the cart-pole's cart against the end of its rail, which the Π transform does not
        scale) weighs ``(ν + 1)/(ν + z²)`` of a fitting one, ``z²`` its squared standardised
        residual. Independent outputs, because a joint ``z²`` lets one misfit output silence
        the others. None: the Gaussian likelihood.
    :param model_error: centre of the log-normal prior of the model-error variance, in
        multiples of the GP's noise variance (also the first estimate of it).
    :param prior_std: std of the log-normal prior of the estimated variables (log units).
    :param max_step: largest change of a log parameter per Fisher step.
    """

    def __init__(
        self,
        posterior: Any,
        transform: PiTransform,
        estimated: Sequence[int],
        state_obs: Sequence[int],
        training_context: Mapping[str, float],
        *,
        time_scaling: TimeScaling = "midpoint",
        angle_pairs: Sequence[tuple[int, int]] = (),
        dof: float | None = 10.0,
        model_error: float = 100.0,
        prior_std: float = 1.0,
        max_step: float = 0.5,
    ) -> None:
        check_likelihood_settings(time_scaling, dof, model_error)
        self.dof = None if dof is None else float(dof)
        self.posterior = posterior
        self.time_scaling = time_scaling
        self.prior_std = prior_std
        self.max_step = max_step
        names = transform.context_names
        self._est_idx = list(estimated)
        self._state_obs = list(state_obs)
        # a fixed kernel centre: each transition's rounding does not depend on the others
        self._centre = posterior.X.mean(0)
        # the latent variance α² - kᵀK⁻¹k is rounding below ~1e-7 α² near the GP's data
        # (K is ill-conditioned there); a floor keeps the likelihood from resolving rounding
        self._latent_floor = 1e-6 * posterior.signal_variance[:, None]
        #: prior centre of the log model error, a multiple of the GP's noise (the GP is fitted
        #: to near-deterministic data at one Π-step; increments at another context deviate more)
        self.log_error0 = torch.log(model_error * posterior.noise_variance)
        # log context = log prior + (θ - log prior[estimated]) @ select: linear in θ
        self._select = torch.zeros(len(self._est_idx), len(names), dtype=DTYPE)
        self._select[range(len(self._est_idx)), self._est_idx] = 1.0
        obs_exp = torch.as_tensor(transform.observation_exponents, dtype=DTYPE)
        act_exp = torch.as_tensor(transform.action_exponents, dtype=DTYPE)
        #: exponents of the GP inputs' scales ``[k_obs, k_act]`` in the context, ``(D, K)``
        self.input_exp = torch.cat([obs_exp, act_exp])
        spec = transform.spec
        time_basis = buckingham({"dt": "s"}, spec.context, spec.repeating)
        exps = time_basis.groups["dt"].exponents
        self._time_exp = torch.tensor([float(exps.get(n, 0)) for n in names], dtype=DTYPE)
        self._log_train = torch.log(
            torch.as_tensor(transform.context_vector(training_context), dtype=DTYPE)
        )
        # ∂/∂θ of log k, log k_z and log r: constant matrices (d, D), (d, E), (d,)
        self._d_log_k = self._select @ self.input_exp.mT
        self._d_log_k_z = self._d_log_k[:, self._state_obs]
        self._d_log_r = (
            self._select @ self._time_exp
            if time_scaling != "none"
            else torch.zeros(len(self._est_idx), dtype=DTYPE)
        )
        # the GP inputs a state increment moves, (E, D), and for angles the (cos, sin) inputs
        # whose rotation by the angle's increment is linearised at the current input
        dim = self.input_exp.shape[0]
        self._advance = torch.zeros(len(self._state_obs), dim, dtype=DTYPE)
        self._angles: list[tuple[int, int, int]] = []  # (state index, cos input, sin input)
        sines = dict(angle_pairs)  # cos input -> sin input
        for c, s in angle_pairs:
            # the rotation of (cos, sin) is taken as constant in the context: true only for
            # dimensionless inputs
            if bool(self.input_exp[[c, s]].abs().sum() > 0):
                raise ValueError(
                    f"angle_pairs {(c, s)}: the inputs are not dimensionless (their Π "
                    f"exponents are {self.input_exp[[c, s]].tolist()})"
                )
        for j, obs in enumerate(self._state_obs):
            if obs in sines:
                self._angles.append((j, obs, sines[obs]))
            else:
                self._advance[j, obs] = 1.0

    def terms(
        self,
        params: torch.Tensor,
        x: torch.Tensor,
        delta: torch.Tensor,
        log_prior: torch.Tensor,
        jacobians: bool = False,
        frozen: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:
        """Residuals and variances of the Π increments, the log-Jacobian of Φ_Π, and (with
        ``jacobians``) the derivatives of residuals and variances in ``params``.

        Every parameter acts through per-episode scales that are linear in it in log space
        (the input and increment scales ``log k``, the Π-step ratio ``log r``, the model error),
        so the chain rule needs only the GP's Jacobians in its inputs.

        :param params: ``(B, P)``: log estimated context variables, then log model error.
        :param x: natural GP inputs ``(B, W, D)``.
        :param delta: natural state increments ``(B, W, E)``.
        :param log_prior: log of every context variable ``(B, K)`` (the held values).
        :param jacobians: also return ``∂res/∂params`` and ``∂var/∂params``, ``(B, W, E, P)``.
        :param frozen: the GP variances (noise included) to use instead of computing them,
            ``(B, W, E)`` (the estimator's ``frozen_variance``).
        :return: ``Δz_Π - r·μ`` (``μ`` at the advanced inputs with ``"midpoint"``) and
            ``r²·v + error`` ``(B, W, E)``, ``Σ log k_z`` ``(B,)``, and
            the Jacobians or None.
        """
        d = len(self._est_idx)
        theta, log_error = params[:, :d], params[:, d:]
        log_context = log_prior + (theta - log_prior[:, self._est_idx]) @ self._select
        log_k = log_context @ self.input_exp.mT  # (B, D)
        x_pi = x * torch.exp(log_k)[:, None, :]
        log_k_z = log_k[:, self._state_obs]
        delta_pi = delta * torch.exp(log_k_z)[:, None, :]
        b, w, dim = x.shape
        if self.time_scaling != "none":
            r = torch.exp((log_context - self._log_train) @ self._time_exp)[:, None, None]
        else:
            r = torch.ones((b, 1, 1), dtype=DTYPE)
        mp = self.posterior
        flat = x_pi.reshape(b * w, dim)
        floor = self._latent_floor
        midpoint = self.time_scaling == "midpoint"
        d_mean: torch.Tensor | None = None
        if frozen is not None:
            mean, d_mean = predictive_mean_with_input_gradients(mp, flat, self._centre)
            gp_var = frozen
        else:
            if jacobians:
                mean, latent, d_mean, d_latent = predictive_with_input_gradients(
                    mp, flat, self._centre
                )
            else:
                mean, latent = predictive(mp, flat, self._centre)
            gp_var = (latent.clamp_min(floor) + mp.noise_variance[:, None]).mT.reshape(b, w, -1)
        mean = mean.mT.reshape(b, w, -1)
        a_k, a_z, a_r = self._d_log_k, self._d_log_k_z, self._d_log_r
        if jacobians:
            assert d_mean is not None
            # the GP's sensitivity to each log input scale: ∂μ/∂x · x, then (B, W, E, d)
            s_mean = d_mean.permute(1, 0, 2).reshape(b, w, -1, dim) * x_pi[:, :, None, :]
            d_mean_theta = s_mean @ a_k.mT
        if midpoint:
            # μ at the inputs advanced by half the extra Π-time: x + ½(r-1)·μ(x)
            half = 0.5 * (r - 1.0)
            move = self._input_move(x_pi)  # (B, W, E, D)
            x_mid = x_pi + half * (mean[..., None, :] @ move)[..., 0, :]
            mean_mid, d_mid = predictive_mean_with_input_gradients(
                mp, x_mid.reshape(b * w, dim), self._centre
            )
            pred = mean_mid.mT.reshape(b, w, -1)
            if jacobians:
                # ∂x_mid/∂θ = x_Π⊙a_k + (∂½(r-1)/∂θ · μ + ½(r-1)·∂μ/∂θ) through ``move``
                d_half = 0.5 * r[..., None] * a_r  # (B, 1, 1, d)
                d_step = d_half * mean[..., None] + half[..., None] * d_mean_theta  # (B,W,E,d)
                d_x_mid = x_pi[:, :, None, :] * a_k + d_step.mT @ move  # (B, W, d, D)
                jac_mid = d_mid.permute(1, 0, 2).reshape(b, w, -1, dim)
                d_pred_theta = jac_mid @ d_x_mid.mT  # (B, W, E, d)
        else:
            pred = mean
            if jacobians:
                d_pred_theta = d_mean_theta
        error = torch.exp(log_error)[:, None, :]
        res = delta_pi - r * pred
        var = gp_var * r**2 + error
        log_jac = log_k_z.sum(-1)
        if not jacobians:
            return res, var, log_jac, None
        if frozen is None:
            s_var = d_latent.permute(1, 0, 2).reshape(b, w, -1, dim) * x_pi[:, :, None, :]
            s_var = s_var * (latent > floor).mT.reshape(b, w, -1, 1)  # the clamp's zero slope
        else:
            s_var = torch.zeros_like(s_mean)
        j_res_theta = (
            delta_pi[..., None] * a_z.mT - (r * pred)[..., None] * a_r - r[..., None] * d_pred_theta
        )
        j_var_theta = 2.0 * (gp_var * r**2)[..., None] * a_r + (r**2)[..., None] * (s_var @ a_k.mT)
        n_err = log_error.shape[1]
        j_res_err = torch.zeros(b, w, n_err, n_err, dtype=DTYPE)
        j_var_err = torch.diag_embed(error.expand(b, w, n_err))
        return (
            res,
            var,
            log_jac,
            (torch.cat([j_res_theta, j_res_err], -1), torch.cat([j_var_theta, j_var_err], -1)),
        )

    def _input_move(self, x_pi: torch.Tensor) -> torch.Tensor:
        """How a Π state increment moves the Π GP inputs ``x_pi (B, W, D)``: ``(B, W, E, D)``;
        an angle's increment rotates its (cos, sin) inputs, linearised at ``x_pi``."""
        move = self._advance.expand(*x_pi.shape[:2], -1, -1)
        if not self._angles:
            return move
        move = move.clone()
        for j, c, s in self._angles:
            move[:, :, j, c] = -x_pi[:, :, s]
            move[:, :, j, s] = x_pi[:, :, c]
        return move

    def transition_log_density(self, res: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """Log density of each transition's ``E`` Π increments from :meth:`terms`' residuals
        and variances ``(B, W, E)``: ``(B, W)``, a product of Gaussians or of Student-t
        densities (``dof``)."""
        if self.dof is None:
            return -0.5 * (res.pow(2) / var + var.log() + _LOG_2PI).sum(-1)
        nu = self.dof
        const = math.lgamma(0.5 * (nu + 1)) - math.lgamma(0.5 * nu) - 0.5 * math.log(nu * math.pi)
        z2 = res.pow(2) / var
        return (const - 0.5 * (nu + 1) * torch.log1p(z2 / nu) - 0.5 * var.log()).sum(-1)

    def robust_weights(self, res: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """Each increment's weight in the score, ``(ν + 1)/(ν + z²)`` (1 for the Gaussian),
        ``(B, W, E)``."""
        if self.dof is None:
            return torch.ones_like(res)
        return (self.dof + 1.0) / (self.dof + res.pow(2) / var)

    def log_density(
        self, params: torch.Tensor, x: torch.Tensor, delta: torch.Tensor, log_prior: torch.Tensor
    ) -> torch.Tensor:
        """Log density of all ``W`` increments of each episode at ``params``, the log-Jacobian
        of Φ_Π included, without priors, ``(B,)``; always with the exact GP variance."""
        res, var, log_jac, _ = self.terms(params, x, delta, log_prior)
        return self.transition_log_density(res, var).sum(-1) + x.shape[1] * log_jac

    def log_posterior(
        self,
        params: torch.Tensor,
        res: torch.Tensor,
        var: torch.Tensor,
        log_jac: torch.Tensor,
        mask: torch.Tensor,
        log_prior: torch.Tensor,
    ) -> torch.Tensor:
        """Log posterior ``(B,)`` from :meth:`terms`' outputs (``mask (B, W)``: kept rows)."""
        d = len(self._est_idx)
        log_n = self.transition_log_density(res, var)
        z_theta = (params[:, :d] - log_prior[:, self._est_idx]) / self.prior_std
        z_error = (params[:, d:] - self.log_error0) / 3.0
        return (
            (log_n * mask).sum(-1)
            + mask.sum(-1) * log_jac
            - 0.5 * z_theta.pow(2).sum(-1)
            - 0.5 * z_error.pow(2).sum(-1)
        )

    def data_score(
        self,
        params: torch.Tensor,
        x: torch.Tensor,
        delta: torch.Tensor,
        mask: torch.Tensor,
        log_prior: torch.Tensor,
        frozen: torch.Tensor | None = None,
    ) -> tuple[
        tuple[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor
    ]:
        """The data terms' exact gradient ``(B, P)`` and Gauss–Newton curvature
        ``(B, P, P)``, with :meth:`terms`' outputs and each transition's Fisher information
        about the context (the trace of its curvature's context block, ``(B, W)``)."""
        d = len(self._est_idx)
        res, var, log_jac, jac = self.terms(params, x, delta, log_prior, True, frozen)
        assert jac is not None
        j_res, j_var = jac  # (B, W, E, P)
        m = mask[:, :, None, None]
        weight = self.robust_weights(res, var)[..., None]  # iteratively reweighted
        inv = (1.0 / var)[..., None]
        r = res[..., None]
        grad = (
            m
            * (
                weight * (-r * inv * j_res + 0.5 * r.pow(2) * inv.pow(2) * j_var)
                - 0.5 * inv * j_var
            )
        ).sum((1, 2))
        grad[:, :d] += mask.sum(-1, keepdim=True) * self._d_log_k_z.sum(-1)
        a = (m * weight * inv).sqrt() * j_res
        c = (0.5 * m).sqrt() * inv * j_var
        curvature = torch.einsum("bwep,bweq->bpq", a, a) + torch.einsum("bwep,bweq->bpq", c, c)
        information = (a[..., :d].pow(2) + c[..., :d].pow(2)).sum((2, 3))
        return (res, var, log_jac), grad, curvature, information

    def information_bound(
        self, params: torch.Tensor, x: torch.Tensor, delta: torch.Tensor, log_prior: torch.Tensor
    ) -> torch.Tensor:
        """An upper bound ``(B, W)`` of each transition's Fisher information about the context
        (as :meth:`data_score` gives it with frozen variances) over every GP variance the GP
        can predict, from the GP mean alone: the residual's part is largest at the least
        variance (floored latent plus noise) and the largest Student-t weight ``(ν + 1)/ν``,
        and the variance's part ``2 (r²v / (r²v + s²))² (∂log r/∂θ)²`` is below
        ``2 (∂log r/∂θ)²`` per output."""
        d = len(self._est_idx)
        least = self._latent_floor[:, 0] + self.posterior.noise_variance  # (E,)
        frozen = least.expand(x.shape[0], x.shape[1], -1)
        _, var, _, jac = self.terms(params, x, delta, log_prior, True, frozen)
        assert jac is not None
        res_part = (jac[0][..., :d].pow(2) / var[..., None]).sum((2, 3))
        if self.dof is not None:  # the largest robust weight
            res_part = res_part * (self.dof + 1.0) / self.dof
        return res_part + 2.0 * var.shape[-1] * self._d_log_r.pow(2).sum()

    def score(
        self,
        params: torch.Tensor,
        x: torch.Tensor,
        delta: torch.Tensor,
        mask: torch.Tensor,
        log_prior: torch.Tensor,
        frozen: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Log posterior ``(B,)``, its exact gradient ``(B, P)``, the (reweighted) Gauss–Newton
        curvature ``(B, P, P)`` (positive definite: the priors add their precisions) and each
        transition's information ``(B, W)``."""
        d = len(self._est_idx)
        terms, grad, curvature, information = self.data_score(
            params, x, delta, mask, log_prior, frozen
        )
        precision = torch.cat(
            [
                torch.full((d,), self.prior_std**-2, dtype=DTYPE),
                torch.full((params.shape[1] - d,), 1.0 / 9.0, dtype=DTYPE),
            ]
        )
        centre = torch.cat(
            [log_prior[:, self._est_idx], self.log_error0.expand(params.shape[0], -1)], 1
        )
        grad = grad - (params - centre) * precision
        curvature = curvature + torch.diag(precision)
        value = self.log_posterior(params, *terms, mask, log_prior)
        return value, grad, curvature, information

    def fisher_steps(
        self,
        params: torch.Tensor,
        x: torch.Tensor,
        delta: torch.Tensor,
        mask: torch.Tensor,
        log_prior: torch.Tensor,
        iterations: int,
        frozen: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``iterations`` Fisher-scoring steps for a batch of independent episodes.

        A step that does not improve on the best point seen is halved (from that point) at
        the next iteration; the last step is checked with one more evaluation. Non-finite
        values never replace a finite best point.

        :param params: ``(B, P)`` start: log estimated context variables, then log model error
            per GP output.
        :param x: natural GP inputs ``(B, W, D)`` (rows outside ``mask`` are ignored; keep them
            finite, e.g. zeros).
        :param delta: natural state increments ``(B, W, E)``.
        :param mask: ``(B, W)``, 1.0 for the transitions to use.
        :param log_prior: ``(B, K)``, log of every context variable (prior and held values).
        :param iterations: number of steps.
        :param frozen: GP variances to hold fixed ``(B, W, E)`` (``frozen_variance``), or None.
        :return: the best parameters seen ``(B, P)``, and each transition's Fisher information
            about the context at the best point scored ``(B, W)``.
        """
        with torch.no_grad():
            best = params.clone()
            best_value = torch.full((params.shape[0],), -math.inf, dtype=DTYPE)
            step = torch.zeros_like(params)
            current = params
            information = torch.zeros_like(mask)
            for _ in range(iterations):
                value, grad, curvature, info = self.score(
                    current, x, delta, mask, log_prior, frozen
                )
                better = torch.isfinite(value) & (value >= best_value)
                best = torch.where(better[:, None], current, best)
                best_value = torch.where(better, value, best_value)
                information = torch.where(better[:, None], info, information)
                newton = torch.linalg.solve(curvature, grad[..., None])[..., 0]
                newton = newton.clamp(-self.max_step, self.max_step)
                ok = better[:, None] & torch.isfinite(newton).all(-1, keepdim=True)
                step = torch.where(ok, newton, 0.5 * step)
                current = best + step
            res, var, log_jac, _ = self.terms(current, x, delta, log_prior, False, frozen)
            value = self.log_posterior(current, res, var, log_jac, mask, log_prior)
            better = torch.isfinite(value) & (value >= best_value)
            # the information at the last scored point: the step after it is small
            return torch.where(better[:, None], current, best), information

    def gp_variance(
        self, params: torch.Tensor, x: torch.Tensor, log_prior: torch.Tensor
    ) -> torch.Tensor:
        """The GP's variance (floored latent plus noise) at the Π inputs of ``x (B, W, D)``
        under ``params``, ``(B, W, E)``."""
        d = len(self._est_idx)
        log_context = log_prior + (params[:, :d] - log_prior[:, self._est_idx]) @ self._select
        x_pi = x * torch.exp(log_context @ self.input_exp.mT)[:, None, :]
        b, w, dim = x.shape
        mp = self.posterior
        _, latent = predictive(mp, x_pi.reshape(b * w, dim), self._centre)
        gp_var = latent.clamp_min(self._latent_floor) + mp.noise_variance[:, None]
        return gp_var.mT.reshape(b, w, -1)


def predictive_posterior(dynamics: GPDynamicsModel, inducing_points: int | None) -> Any:
    """The GP's posterior, or its DTC approximation on ``inducing_points`` of its inputs,
    picked greedily by a pivoted Cholesky factorisation of the outputs' summed kernels
    (each next point is the one the chosen ones explain worst)."""
    exact = dynamics.moment_params()
    if inducing_points is None or exact.sparse or exact.X.shape[0] <= inducing_points:
        return exact
    from linear_operator.functions import pivoted_cholesky

    state = dynamics.get_state()
    x = state["X"]
    kernels = se_kernel(x, x, state["lengthscales"], torch.ones_like(state["signal_variance"]))
    _, pivots = pivoted_cholesky(kernels.sum(0), rank=inducing_points, return_pivots=True)
    state["inducing_points"] = x[pivots[:inducing_points]].clone()
    return posterior(state, dynamics.inducing_jitter, "dtc")
