"""Online context estimation from the Π-dynamics: :class:`GPContextEstimator`.

The Π-dynamics learned at one context are context-free, so natural-unit transitions seen at an
unknown context ``c`` are explained best by the ``c`` whose Φ_Π(c) maps them onto the learned
Π-dynamics. The estimate maximises, over the log of the estimated context variables,

    Σ_i Σ_a log t_ν(k_z,a(c)·Δz_i,a - r(c)·μ_a(x̃_i(c)); r(c)²·v_a(x_i(c)) + s_a²)
        + W·Σ_a log k_z,a(c) + log prior(c)

for the ``W = window`` kept transitions and the GP's outputs ``a``: ``x_i(c) = [k_o(c)⊙s_i,
k_u(c)⊙a_i]`` is the Π input of the GP, ``x̃_i(c)`` the input advanced along the prediction
(see "The control step"), ``Δz_i`` the natural state increment, ``μ, v`` the GP's predictive
mean and variance (noise included), ``s²`` the model-error variance (estimated with the
context), ``t_ν`` a Student-t density (``dof``; a Gaussian with ``dof=None``) and ``log k_z``
the log-Jacobian of Φ_Π on the increments — without it the likelihoods of different contexts
are densities in different units and not comparable. The prior is log-normal around the prior
context.

Contexts with the same Φ_Π give the same natural dynamics and the same likelihood, so the data
identify exactly the scales Φ_Π needs (the pendulum's time scale √(l/g) and torque scale m·g·l)
and the prior decides the rest.

**The optimiser.** Each update takes a few Fisher-scoring (Gauss–Newton) steps on the log
posterior over ``[log estimated context, log model-error variance]``, warm-started from the
last estimate. The parameters act through scales that are linear in them in log space, so the
Jacobians of the residuals and variances follow by the chain rule from the GP's closed-form
Jacobians in its inputs (:func:`~pi_pilco.gp.posterior.predictive_with_input_gradients`);
they give the exact gradient and the Gauss–Newton curvature ``Σ w·JᵀJ/v + ½ J_vᵀJ_v/v²``
(``w`` the Student-t weight of each increment, 1 for the Gaussian: iteratively reweighted
least squares). With
a handful of parameters this converges in two or three steps where a first-order method needs
dozens of evaluations; every step is checked against the best point and halved when it does
not improve it (:class:`~pi_pilco.pi_likelihood.PiTransitionLikelihood`). The arithmetic is
batched over episodes (:meth:`GPContextEstimator.start`, :meth:`GPContextEstimator.step`), so
many episodes are estimated at once.

**The window.** ``window`` transitions are kept. By default the one dropped after each update is
the one with the least Fisher information about the context, not the oldest: once the pole
rests upright, new transitions say little, and a window of them alone lets the estimate drift.
Once an episode's estimate has converged (its last refit moved no log parameter by more than
:data:`~pi_pilco.context_window.CONVERGED`), a new transition less informative than every
kept one would be the one dropped, so it is dropped at once and that episode is not refitted
(``skip_uninformative``): its window, and so its posterior, are unchanged. Once the pole
rests, most updates are such, which makes batched evaluations about three times cheaper.

**The control step.** The env's step ``dt`` is fixed in seconds, so the Π-time of one step,
``dt·√(g/l)`` on the pendulum, changes with the context: the GP learned increments over the
nominal Π-step ``τ₀``, and a candidate context's step is ``r·τ₀`` with
``r(c) = dt_Π(c)/dt_Π(c_train)``. With ``time_scaling="midpoint"`` (default) the predicted
increment is ``r·μ(x + ½(r-1)·μ(x))``, the GP's mean taken half the extra Π-time along its
own prediction: exact to second order in the step. ``"linear"``, ``r·μ(x)``, is exact to
first order only; on the cart-pole (a Π-step of 0.31 at the nominal pole) it pulls the
length estimate a third of the way back to the nominal length. ``"none"`` makes the same
approximation as the transferred policy (the Π-dynamics per step do not depend on the
context), which biases the estimate of the time scale.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch

from pi_mdp import PiTransform
from pi_pilco.context_window import ContextBatch, enter, refit
from pi_pilco.gp import GPDynamicsModel
from pi_pilco.pi_likelihood import (
    PiTransitionLikelihood,
    TimeScaling,
    check_likelihood_settings,
    predictive_posterior,
)

__all__ = ["ContextBatch", "GPContextEstimator"]

DTYPE = torch.float64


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
    :param iterations: Fisher-scoring steps per update (warm-started from the last estimate).
    :param max_step: largest change of a log parameter per step.
    :param time_scaling: how the GP's increment over the training context's Π-step is carried
        to the candidate context's: ``"midpoint"`` (default, second order in the step),
        ``"linear"`` (first order) or ``"none"`` (see the module docstring).
    :param dof: degrees of freedom of the Student-t likelihood of a transition (default 10):
        transitions the Π-dynamics cannot explain weigh little (see the module docstring).
        None: a Gaussian likelihood.
    :param model_error: centre of the prior of the model-error variance (and its first
        estimate), in multiples of the GP's noise variance. Early updates rest on few
        transitions, and a large error lets the log-Jacobian of Φ_Π pull the length scale
        down; the study uses 10 on the cart-pole, whose sparse GP's noise is far larger.
    :param bounds: valid range ``(low, high)`` of each estimated variable; an estimate outside
        is clipped to it and flagged in :attr:`diagnostics` (default: a factor 10 around the
        prior).
    :param inducing_points: the likelihood uses a sparse (DTC) posterior on this many of the
        GP's training inputs (picked by pivoted Cholesky), with the GP's hyperparameters, when
        it has more: the latent variance then costs ``m²`` per point instead of ``n²``. None
        (default): the exact posterior.
    :param keep: which ``window`` transitions are kept: ``"informative"`` (default) drops, after
        each update, the transition of least Fisher information about the context at the new
        estimate, so the swing-up's transitions stay while the pole rests upright (transitions
        at rest say little, and a window of them alone lets the estimate drift);
        ``"recent"`` drops the oldest.
    :param frozen_variance: each transition's GP variance is computed once, at the estimate
        when it arrives, and kept (scaled by the candidate's Π-step ratio); the refits then
        need only the GP mean, ``n`` instead of ``n²`` per transition, which makes batched
        evaluations of thousands of episodes affordable, and on the pendulum it is as
        accurate as the exact likelihood (default). False: the exact likelihood's variance
        in every refit (:meth:`log_likelihood` is always exact).
    :param skip_uninformative: with ``keep="informative"``, once an episode's estimate has
        converged, drop a new transition less informative than every kept one at once, without
        refitting that episode (its window is unchanged); False refits every episode at every
        update.
    :raises ValueError: for a model trained on a natural env, an unfitted GP, names that are not
        context variables, a variable both estimated and fixed, a window < 1, or bad bounds.
    """

    def __init__(
        self,
        model: Any,
        estimate: Sequence[str],
        fixed: Mapping[str, float] | None = None,
        *,
        window: int = 20,
        transform: PiTransform | Mapping[str, Any] | None = None,
        training_context: Mapping[str, float] | None = None,
        transition_steps: int | None = None,
        prior_std: float = 1.0,
        iterations: int = 1,
        max_step: float = 0.5,
        time_scaling: TimeScaling = "midpoint",
        dof: float | None = 10.0,
        model_error: float = 100.0,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        inducing_points: int | None = None,
        keep: Literal["informative", "recent"] = "informative",
        frozen_variance: bool = True,
        skip_uninformative: bool = True,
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
        if not (isinstance(max_step, int | float) and math.isfinite(max_step) and max_step > 0):
            raise ValueError(
                f"GPContextEstimator: max_step must be a positive number, got {max_step!r}"
            )
        self.window, self.transition_steps, self.iterations = window, steps, iterations
        self.max_step = float(max_step)
        self.prior_std = float(prior_std)
        try:
            check_likelihood_settings(time_scaling, dof, model_error)
        except ValueError as error:
            raise ValueError(f"GPContextEstimator: {error}") from None
        self.time_scaling: TimeScaling = time_scaling
        self.dof = None if dof is None else float(dof)
        self.model_error = float(model_error)
        if keep not in ("informative", "recent"):
            raise ValueError(
                f"GPContextEstimator: keep must be 'informative' or 'recent', got {keep!r}"
            )
        self.keep = keep
        self.frozen_variance = bool(frozen_variance)
        self.skip_uninformative = bool(skip_uninformative)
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
        state_obs = (
            list(range(len(self.transform.observation_exponents)))
            if self.layout is None
            else list(self.layout.state_from_obs)
        )
        self._state_obs = state_obs
        self.likelihood = PiTransitionLikelihood(
            predictive_posterior(dynamics, inducing_points),
            self.transform,
            self._est_idx,
            state_obs,
            self.training_context,
            time_scaling=self.time_scaling,
            angle_pairs=() if self.layout is None else self.layout.pairs,
            dof=self.dof,
            model_error=self.model_error,
            prior_std=self.prior_std,
            max_step=self.max_step,
        )
        self.reset(self.training_context)

    # ------------------------------------------------------------------ protocol

    def reset(self, prior: Mapping[str, float]) -> None:
        """Forget all transitions and start from ``prior`` (held values: ``fixed`` wins).

        :param prior: every context variable of the units, natural units.
        """
        self._batch = self.start([prior])
        self._prior = dict(zip(self._names, self._batch.prior[0].tolist(), strict=True))
        self._pending: tuple[np.ndarray, np.ndarray, np.ndarray, int] | None = None
        self._context = dict(self._prior)
        self.diagnostics: dict[str, Any] = {
            "transitions": 0,
            "skipped_nonfinite": 0,
            "clipped": False,
            "refits": 0,
        }

    @property
    def context(self) -> dict[str, float]:
        """The current estimate (every context variable, natural units)."""
        return dict(self._context)

    @property
    def _theta(self) -> torch.Tensor:
        return self._batch.params[0, : len(self._est_idx)]

    @property
    def _log_error(self) -> torch.Tensor:
        return self._batch.params[0, len(self._est_idx) :]

    @property
    def _log_prior(self) -> torch.Tensor:
        return self._batch.log_prior[0]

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
        contexts = self.step(self._batch, pending[0][None], act[None], nxt[None])
        self.diagnostics["transitions"] = int(self._batch.transitions[0])
        self.diagnostics["clipped"] = bool(self._batch.clipped[0])
        self.diagnostics["refits"] = int(self._batch.refits[0])
        self._context = contexts[0]
        return self.context

    # ------------------------------------------------------------------ batches of episodes

    def start(self, priors: Sequence[Mapping[str, float]]) -> ContextBatch:
        """A fresh estimation state for ``len(priors)`` independent episodes.

        :param priors: each episode's prior, every context variable (natural units); the
            ``fixed`` values replace the prior's.
        """
        rows = []
        for given in priors:
            missing = [n for n in self._names if n not in given]
            if missing:
                raise ValueError(f"GPContextEstimator: the prior lacks {missing}")
            rows.append({n: float(given[n]) for n in self._names} | self.fixed)
        prior = np.stack([self.transform.context_vector(r) for r in rows]).astype(np.float64)
        log_prior = torch.log(torch.as_tensor(prior, dtype=DTYPE))
        b = log_prior.shape[0]
        default_low = log_prior[:, self._est_idx] - math.log(10.0)
        default_high = log_prior[:, self._est_idx] + math.log(10.0)
        low, high = default_low.clone(), default_high.clone()
        for j, name in enumerate(self.estimate):
            if name in self.bounds:
                low[:, j], high[:, j] = (math.log(v) for v in self.bounds[name])
        slots = self.window + 1
        dim = self.likelihood.input_exp.shape[0]
        n_out = self.likelihood.log_error0.shape[0]
        params = torch.cat(
            [log_prior[:, self._est_idx], self.likelihood.log_error0.expand(b, -1)], 1
        )
        return ContextBatch(
            x=torch.zeros(b, slots, dim, dtype=DTYPE),
            delta=torch.zeros(b, slots, n_out, dtype=DTYPE),
            gp_var=torch.ones(b, slots, n_out, dtype=DTYPE),
            mask=torch.zeros(b, slots, dtype=DTYPE),
            age=torch.zeros(b, slots, dtype=DTYPE),
            free=torch.zeros(b, dtype=torch.int64),
            params=params,
            prior=prior,
            log_prior=log_prior,
            low=low,
            high=high,
            transitions=torch.zeros(b, dtype=torch.int64),
            skipped=torch.zeros(b, dtype=torch.int64),
            clipped=torch.zeros(b, dtype=torch.bool),
            information=torch.zeros(b, slots, dtype=DTYPE),
            refits=torch.zeros(b, dtype=torch.int64),
            last_move=torch.full((b,), math.inf, dtype=DTYPE),
        )

    def step(
        self,
        batch: ContextBatch,
        observation: np.ndarray,
        action: np.ndarray,
        next_observation: np.ndarray,
    ) -> list[dict[str, float]]:
        """One GP transition per episode (the action held for ``transition_steps`` env
        steps), then a refit of every episode whose window changed (every episode with
        ``skip_uninformative=False`` or ``keep="recent"``); rows with non-finite values are
        skipped and counted in ``batch.skipped``, refits in ``batch.refits``.

        :param batch: from :meth:`start`, updated in place.
        :param observation: natural observations ``(B, d_obs)`` before the held action.
        :param action: natural actions ``(B, d_act)`` applied.
        :param next_observation: natural observations ``(B, d_obs)`` after it.
        :return: each episode's estimate (every context variable, natural units).
        """
        obs = np.asarray(observation, dtype=np.float64)
        act = np.asarray(action, dtype=np.float64).reshape(obs.shape[0], -1)
        nxt = np.asarray(next_observation, dtype=np.float64)
        valid = np.isfinite(obs).all(1) & np.isfinite(act).all(1) & np.isfinite(nxt).all(1)
        if self.layout is None:
            delta = nxt - obs
        else:
            z0 = obs[:, self._state_obs].copy()
            z1 = nxt[:, self._state_obs].copy()
            angles = list(self.layout.angle_state)
            z0[:, angles] = self.layout.angles_of(obs)
            z1[:, angles] = self.layout.angles_of(nxt)
            delta = z1 - z0
            delta[:, angles] = (delta[:, angles] + np.pi) % (2 * np.pi) - np.pi
        x_new = torch.as_tensor(np.concatenate([obs, act], 1), dtype=DTYPE)
        delta_new = torch.as_tensor(delta, dtype=DTYPE)
        batch.updates += 1
        lazy = self.keep == "informative" and self.skip_uninformative
        rows = enter(
            self.likelihood,
            batch,
            x_new,
            delta_new,
            torch.as_tensor(valid),
            self.window,
            self.frozen_variance,
            lazy,
        )
        if not lazy:
            rows = torch.arange(batch.size)
        if rows.numel():
            refit(
                self.likelihood,
                batch,
                rows,
                self.iterations,
                self.frozen_variance,
                self.keep,
                len(self._est_idx),
            )
        return self._contexts(batch)

    def context_rows(self, batch: ContextBatch) -> np.ndarray:
        """Each episode's estimate ``(B, K)``, natural units, in the transform's context order
        (held variables: their exact prior values)."""
        rows = batch.prior.copy()
        rows[:, self._est_idx] = torch.exp(batch.params[:, : len(self._est_idx)]).numpy()
        return rows

    def _contexts(self, batch: ContextBatch) -> list[dict[str, float]]:
        return [
            dict(zip(self._names, row, strict=True)) for row in self.context_rows(batch).tolist()
        ]

    def _data(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The kept transitions of a single episode, oldest first."""
        batch = self._batch
        kept = torch.nonzero(batch.mask[0] > 0)[:, 0]
        kept = kept[torch.argsort(batch.age[0, kept])]
        return batch.x[0, kept], batch.delta[0, kept]

    def log_likelihood(
        self, log_context: torch.Tensor, log_model_error: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Log density of the kept natural increments at the context ``exp(log_context)``.

        :param log_context: log of every context variable, in declaration order.
        :param log_model_error: log of the extra variance per GP output (Π units) added to the
            GP's predictive variance; default: the current estimate.
        :return: a scalar: the Π-GP log likelihood plus the log-Jacobian of Φ_Π.
        """
        x, delta = self._data()
        if not x.shape[0]:
            return torch.zeros((), dtype=DTYPE)
        if log_model_error is None:
            log_model_error = self._log_error
        log_context = log_context.to(DTYPE)[None]
        params = torch.cat([log_context[:, self._est_idx], log_model_error[None]], 1)
        return self.likelihood.log_density(params, x[None], delta[None], log_context)[0]
