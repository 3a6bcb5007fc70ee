"""Online context estimation from the Π-dynamics: :class:`GPContextEstimator`.

The Π-dynamics learned at one context are context-free, so natural-unit transitions seen at an
unknown context ``c`` are explained best by the ``c`` whose Φ_Π(c) maps them onto the learned
Π-dynamics. The estimate maximises, over the log of the estimated context variables,

    Σ_i log N(k_z(c)⊙Δz_i; r(c)·μ(x_i(c)), r(c)²·v(x_i(c))) + W·Σ_a log k_z,a(c) + log prior(c)

for the last ``W = window`` transitions: ``x_i(c) = [k_o(c)⊙s_i, k_u(c)⊙a_i]`` is the Π input
of the GP, ``Δz_i`` the natural state increment, ``μ, v`` the GP's predictive mean and variance
(noise included) and ``log k_z`` the log-Jacobian of Φ_Π on the increments — without it the
likelihoods of different contexts are densities in different units and not comparable. The
prior is log-normal around the prior context.

Contexts with the same Φ_Π give the same natural dynamics and the same likelihood, so the data
identify exactly the scales Φ_Π needs (the pendulum's time scale √(l/g) and torque scale m·g·l)
and the prior decides the rest.

**The control step.** The env's step ``dt`` is fixed in seconds, so the Π-time of one step,
``dt·√(g/l)`` on the pendulum, changes with the context: the GP learned increments over the
nominal Π-step. With ``time_scaling=True`` (default) the predicted increment is scaled to the
Π-step of the candidate context, ``r(c) = dt_Π(c)/dt_Π(c_train)`` (first order in the step);
with ``False`` the estimator makes the same approximation as the transferred policy (the
Π-dynamics per step do not depend on the context), which biases the estimate of the time scale.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from pi_mdp import PiTransform, buckingham
from pi_pilco.gp import GPDynamicsModel
from pi_pilco.gp.posterior import posterior, predictive, se_kernel
from pi_pilco.optimisation import minimise_lbfgs

__all__ = ["GPContextEstimator"]

DTYPE = torch.float64
_LOG_2PI = math.log(2 * math.pi)


class GPContextEstimator:
    """Maximum a posteriori context from the Π-GP likelihood of recent transitions.

    Implements :class:`pi_mdp.estimation.ContextEstimator`; pass it to
    ``PiMDPWrapper(env, context_estimator=...)``.

    :param model: a :class:`~pi_pilco.PiPILCO` trained on a :class:`~pi_mdp.PiMDPWrapper` env
        (its GP, units, state layout, control interval and training context are used), or a
        fitted :class:`~pi_pilco.GPDynamicsModel` whose inputs are ``[obs_Π, action_Π]`` and
        targets ``next_obs_Π - obs_Π`` (see :func:`fit_pi_dynamics`), with ``transform`` and
        ``training_context``.
    :param estimate: names of the context variables to estimate.
    :param fixed: context variables held at these values (natural units); the others that
        are not estimated are held at the prior's values.
    :param window: GP transitions kept (the most recent ones).
    :param transform: the Π transform (required with a bare GP; a PiPILCO model brings its own).
    :param training_context: context the GP's data were collected at (required with a bare GP).
    :param transition_steps: env steps per GP transition, the action held (PiPILCO: its
        ``action_repeat``; a bare GP: 1).
    :param prior_std: standard deviation of the log-normal prior, in log units (1.0: a factor
        e either way is one standard deviation: a weak prior).
    :param iterations: Newton steps per update (warm-started from the last estimate).
    :param max_step: largest change of a log context variable per Newton step.
    :param time_scaling: scale predicted increments to the candidate context's Π-step (see the
        module docstring).
    :param bounds: valid range ``(low, high)`` of each estimated variable; an estimate outside
        is clipped to it and flagged in :attr:`diagnostics` (default: a factor 10 around the
        prior).
    :param inducing_points: the likelihood uses a sparse (DTC) posterior on this many of the
        GP's training inputs (picked by pivoted Cholesky), with the GP's hyperparameters, when
        it has more: the latent variance then costs ``m²`` per point instead of ``n²``. None
        (default): the exact posterior.
    :raises ValueError: for a model trained on a natural env, an unfitted GP, names that are not
        context variables, a variable both estimated and fixed, a window < 1, or bad bounds.
    """

    def __init__(
        self,
        model: Any,
        estimate: Sequence[str],
        fixed: Mapping[str, float] | None = None,
        *,
        window: int = 100,
        transform: PiTransform | Mapping[str, Any] | None = None,
        training_context: Mapping[str, float] | None = None,
        transition_steps: int | None = None,
        prior_std: float = 1.0,
        iterations: int = 3,
        max_step: float = 0.25,
        time_scaling: bool = True,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        inducing_points: int | None = None,
    ) -> None:
        self.layout: Any = None
        if isinstance(model, GPDynamicsModel):
            if transform is None or training_context is None:
                raise ValueError(
                    "GPContextEstimator on a bare GPDynamicsModel needs transform= (the Π "
                    "transform of the env it was fitted on) and training_context= (the "
                    "context of its data)"
                )
            dynamics = model
            steps = 1 if transition_steps is None else transition_steps
        else:
            units = getattr(model, "pi_units", None)
            if units is None:
                raise ValueError(
                    f"GPContextEstimator needs Π dynamics: this {type(model).__name__} was "
                    "trained on a natural env (no Π units); train it on "
                    "pi_mdp.PiMDPWrapper(env)"
                )
            dynamics = model.dynamics
            transform = PiTransform(units) if transform is None else transform
            training_context = training_context or model.training_context
            if training_context is None:
                raise ValueError("the PiPILCO model has no training context: call learn() first")
            steps = model.action_repeat if transition_steps is None else transition_steps
            self.layout = model.angle_layout
        if not dynamics.is_fitted:
            raise ValueError("the GP dynamics model is not fitted: fit it on Π data first")
        self.transform = transform if isinstance(transform, PiTransform) else PiTransform(transform)
        self.dynamics = dynamics
        self._posterior = _predictive_posterior(dynamics, inducing_points)
        # model error starts at 100 x the GP's noise: the GP is fitted to near-deterministic
        # data at one Π-step, the increments at another context deviate by more than that
        self._log_error0 = torch.log(100.0 * self._posterior.noise_variance)
        names = self.transform.context_names
        self.estimate = tuple(estimate)
        self.fixed = {k: float(v) for k, v in (fixed or {}).items()}
        unknown = sorted((set(self.estimate) | set(self.fixed)) - set(names))
        if unknown:
            raise ValueError(
                f"GPContextEstimator: {unknown} are not context variables of the units "
                f"(context: {names})"
            )
        both = sorted(set(self.estimate) & set(self.fixed))
        if both:
            raise ValueError(f"GPContextEstimator: {both} are both estimated and fixed")
        if not self.estimate:
            raise ValueError("GPContextEstimator: estimate= names no context variable")
        if len(set(self.estimate)) != len(self.estimate):
            raise ValueError(f"GPContextEstimator: estimate={list(self.estimate)} repeats a name")
        for name, value, rule in (
            ("window", window, "an integer >= 1"),
            ("transition_steps", steps, "an integer >= 1"),
            ("iterations", iterations, "an integer >= 1"),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"GPContextEstimator: {name} must be {rule}, got {value!r}")
        if not (isinstance(prior_std, int | float) and math.isfinite(prior_std) and prior_std > 0):
            raise ValueError(
                f"GPContextEstimator: prior_std must be a positive number, got {prior_std!r}"
            )
        self.window, self.transition_steps, self.iterations = window, steps, iterations
        self.max_step = float(max_step)
        self.prior_std = float(prior_std)
        self.time_scaling = bool(time_scaling)
        self.bounds = dict(bounds or {})
        for name, pair in self.bounds.items():
            if name not in self.estimate:
                raise ValueError(f"GPContextEstimator: bounds for {name!r}, which is not estimated")
            low, high = pair
            if not (0 < low < high and math.isfinite(high)):
                raise ValueError(
                    f"GPContextEstimator: bounds[{name!r}] must be 0 < low < high, got {pair!r}"
                )
        self.training_context = {k: float(v) for k, v in training_context.items()}
        self._names = names
        self._est_idx = [names.index(n) for n in self.estimate]
        self._obs_exp = torch.as_tensor(self.transform.observation_exponents, dtype=DTYPE)
        self._act_exp = torch.as_tensor(self.transform.action_exponents, dtype=DTYPE)
        spec = self.transform.spec
        time_basis = buckingham({"dt": "s"}, spec.context, spec.repeating)
        exps = time_basis.groups["dt"].exponents
        self._time_exp = torch.tensor([float(exps.get(n, 0)) for n in names], dtype=DTYPE)
        self._log_train = torch.log(
            torch.as_tensor(self.transform.context_vector(self.training_context))  # validates
        )
        self._state_obs = (
            list(range(self._obs_exp.shape[0]))
            if self.layout is None
            else list(self.layout.state_from_obs)
        )
        self.reset(self.training_context)

    # ------------------------------------------------------------------ protocol

    def reset(self, prior: Mapping[str, float]) -> None:
        """Forget all transitions and start from ``prior`` (held values: ``fixed`` wins).

        :param prior: every context variable of the units, natural units.
        """
        missing = [n for n in self._names if n not in prior]
        if missing:
            raise ValueError(f"GPContextEstimator.reset: the prior lacks {missing}")
        self._prior = {n: float(prior[n]) for n in self._names} | self.fixed
        self._log_prior = torch.log(torch.as_tensor(self.transform.context_vector(self._prior)))
        self._theta = self._log_prior[self._est_idx].clone()
        self._log_error = self._log_error0.clone()
        self._inputs: list[np.ndarray] = []
        self._increments: list[np.ndarray] = []
        self._pending: tuple[np.ndarray, np.ndarray, np.ndarray, int] | None = None
        self._context = dict(self._prior)
        self.diagnostics: dict[str, Any] = {
            "transitions": 0,
            "skipped_nonfinite": 0,
            "clipped": False,
        }
        self._low, self._high = [], []
        for n in self.estimate:
            low, high = self.bounds.get(n, (self._prior[n] / 10.0, self._prior[n] * 10.0))
            self._low.append(math.log(low))
            self._high.append(math.log(high))

    @property
    def context(self) -> dict[str, float]:
        """The current estimate (every context variable, natural units)."""
        return dict(self._context)

    def update(
        self, observation: np.ndarray, action: np.ndarray, next_observation: np.ndarray
    ) -> dict[str, float]:
        """Add one env step; refit once ``transition_steps`` steps with one action are complete.

        Non-finite transitions are skipped and counted (``diagnostics["skipped_nonfinite"]``).

        :param observation: natural observation before the step.
        :param action: natural action applied.
        :param next_observation: natural observation after the step.
        :return: the current estimate.
        """
        obs = np.asarray(observation, dtype=np.float64).reshape(-1)
        act = np.asarray(action, dtype=np.float64).reshape(-1)
        nxt = np.asarray(next_observation, dtype=np.float64).reshape(-1)
        if not (np.isfinite(obs).all() and np.isfinite(act).all() and np.isfinite(nxt).all()):
            self.diagnostics["skipped_nonfinite"] += 1
            self._pending = None
            return self.context
        pending = self._pending
        if (
            pending is None
            or not np.array_equal(pending[1], act)
            or not np.array_equal(pending[2], obs)
        ):
            pending = (obs, act, nxt, 1)  # a new held action starts a new transition
        else:
            pending = (pending[0], act, nxt, pending[3] + 1)
        if pending[3] < self.transition_steps:
            self._pending = pending
            return self.context
        self._pending = None
        self._add_transition(pending[0], act, nxt)
        self._refit()
        return self.context

    # ------------------------------------------------------------------ likelihood

    def _add_transition(self, obs: np.ndarray, act: np.ndarray, nxt: np.ndarray) -> None:
        if self.layout is None:
            delta = nxt - obs
        else:
            z = self.layout.states_of(np.stack([obs, nxt]))
            delta = z[1] - z[0]
        self._inputs.append(np.concatenate([obs, act]))
        self._increments.append(delta)
        if len(self._inputs) > self.window:
            del self._inputs[0], self._increments[0]
        self.diagnostics["transitions"] += 1

    def _data(self) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.as_tensor(np.stack(self._inputs), dtype=DTYPE)
        delta = torch.as_tensor(np.stack(self._increments), dtype=DTYPE)
        return x, delta

    def _pi_data(
        self, log_context: torch.Tensor, x: torch.Tensor, delta: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Π inputs, Π increments, log-Jacobian of the increments and the Π-step ratio r."""
        log_k_obs = self._obs_exp @ log_context
        log_k_act = self._act_exp @ log_context
        x_pi = x * torch.exp(torch.cat([log_k_obs, log_k_act]))
        log_k_z = log_k_obs[self._state_obs]
        delta_pi = delta * torch.exp(log_k_z)
        if self.time_scaling:
            r = torch.exp(self._time_exp @ (log_context - self._log_train))
        else:
            r = torch.ones((), dtype=DTYPE)
        return x_pi, delta_pi, log_k_z, r

    def log_likelihood(
        self, log_context: torch.Tensor, log_model_error: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Log density of the kept natural increments at the context ``exp(log_context)``.

        :param log_context: log of every context variable, in declaration order (may require
            grad).
        :param log_model_error: log of the extra variance per GP output (Π units) added to the
            GP's predictive variance; default: the current estimate.
        :return: a scalar: the Π-GP log likelihood plus the log-Jacobian of Φ_Π.
        """
        if not self._inputs:
            return torch.zeros((), dtype=DTYPE)
        if log_model_error is None:
            log_model_error = self._log_error
        x_pi, delta_pi, log_k_z, r = self._pi_data(log_context, *self._data())
        mean, var = self._predict(x_pi)
        var = var * r**2 + torch.exp(log_model_error)
        return self._log_density(delta_pi, mean * r, var, log_k_z)

    @staticmethod
    def _log_density(
        delta_pi: torch.Tensor, mean: torch.Tensor, var: torch.Tensor, log_k_z: torch.Tensor
    ) -> torch.Tensor:
        log_n = -0.5 * ((delta_pi - mean).pow(2) / var + var.log() + _LOG_2PI)
        return log_n.sum() + delta_pi.shape[0] * log_k_z.sum()

    def _predict(self, x_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """GP predictive mean and variance (noise included) at Π inputs, ``(W, E)``."""
        mp = self._posterior
        mean, var = predictive(mp, x_pi)
        var = var.clamp_min(1e-12) + mp.noise_variance[:, None]
        return mean.mT, var.mT

    def _full_log_context(self, theta: torch.Tensor) -> torch.Tensor:
        full = self._log_prior.clone()
        full[self._est_idx] = theta
        return full

    def _log_prior_density(self, theta: torch.Tensor) -> torch.Tensor:
        z = (theta - self._log_prior[self._est_idx]) / self.prior_std
        return -0.5 * z.pow(2).sum()

    def objective(self, params: torch.Tensor) -> torch.Tensor:
        """Negative log posterior over ``[log estimated context, log model error]``."""
        theta, log_error = params[: len(self._est_idx)], params[len(self._est_idx) :]
        error_prior = -0.5 * ((log_error - self._log_error0) / 3.0).pow(2).sum()
        return (
            -self._log_prior_density(theta)
            - error_prior
            - self.log_likelihood(self._full_log_context(theta), log_error)
        )

    def _refit(self) -> None:
        """L-BFGS on the exact log posterior, warm-started from the last estimate (a line
        search that overshoots into non-finite values restarts from the best point)."""
        params = torch.cat([self._theta, self._log_error]).requires_grad_(True)
        minimise_lbfgs(lambda: self.objective(params), [params], self.iterations)
        new = params.detach()[: len(self._est_idx)]
        self._log_error = params.detach()[len(self._est_idx) :]
        low = torch.tensor(self._low, dtype=DTYPE)
        high = torch.tensor(self._high, dtype=DTYPE)
        clipped = torch.minimum(torch.maximum(new, low), high)
        self.diagnostics["clipped"] = bool((clipped != new).any())
        self._theta = clipped
        # held variables keep their exact values (exp(log(10)) is not 10)
        estimated = dict(zip(self.estimate, torch.exp(clipped).tolist(), strict=True))
        self._context = {n: estimated.get(n, self._prior[n]) for n in self._names}


def _predictive_posterior(dynamics: GPDynamicsModel, inducing_points: int | None) -> Any:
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
