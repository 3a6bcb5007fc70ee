"""``PiMDPWrapper``: turn any Gymnasium env that declares its units into a Π-MDP."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from pi_mdp.estimation import ContextEstimator, estimator_diagnostics
from pi_mdp.policy_step import PiPolicyStep
from pi_mdp.transform import PiTransform, UnitSpec

__all__ = ["ContextSource", "PiMDPWrapper", "make"]

#: Where the wrapper reads the context: a mapping, a callable with no argument, or a callable
#: of the unwrapped env (which survives ``gym.make(env.spec)``: it reads the rebuilt env).
ContextSource = (
    Mapping[str, float] | Callable[[], Mapping[str, float]] | Callable[[Any], Mapping[str, float]]
)


def _takes_the_env(source: Callable[..., Any]) -> bool:
    """Whether a context callable wants the unwrapped env (one required positional argument)."""
    try:
        parameters = inspect.signature(source).parameters.values()
    except (TypeError, ValueError):  # some builtins have no signature: call them bare
        return False
    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    required = [p for p in parameters if p.kind in positional and p.default is p.empty]
    if len(required) > 1:
        raise TypeError(
            f"PiMDPWrapper(context=...) takes a mapping, a callable with no argument or a "
            f"callable of the unwrapped env; {source!r} needs {len(required)} arguments"
        )
    return len(required) == 1


def _box_1d(space: gym.Space[Any], what: str, n_units: int) -> spaces.Box:
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise TypeError(f"PiMDPWrapper needs a 1-D Box {what} space, got {space}")
    if not np.issubdtype(space.dtype, np.floating):
        raise TypeError(f"PiMDPWrapper needs a floating-point {what} space, got {space}")
    if space.shape[0] != n_units:
        raise ValueError(
            f"the env's {what} has {space.shape[0]} entries but its units name {n_units}"
        )
    return space


def _check_same_context(given: Mapping[str, float], own: Mapping[str, Any]) -> None:
    """Refuse a context= that contradicts the env's own: Φ_Π would use one context while the
    physics runs at another, and nothing downstream could tell."""
    differ = {
        n: (v, float(own[n]))
        for n, v in given.items()
        if n in own and not np.isclose(v, float(own[n]), rtol=1e-9, atol=0.0)
    }
    if differ:
        said = ", ".join(f"{n}={a!r} where the env has {n}={b!r}" for n, (a, b) in differ.items())
        raise ValueError(
            f"PiMDPWrapper(context=...) gives {said}: Φ_Π would use another context than the "
            "physics. This env reports its own context: set it there (gym.make(id, "
            "context=...) or env.unwrapped.set_context(...)) and drop context="
        )


class PiMDPWrapper(
    gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray], RecordConstructorArgs
):
    """Observations and actions in Π units: the agent sees Φ_Π(s; c), emits a_Π, and the env
    receives Φ_Π⁻¹(a_Π; c) clipped to its natural actuator limits.

    Units are read from ``env.unwrapped.metadata["units"]`` (plain data or a
    :class:`~pi_mdp.UnitSpec`) unless given. The context is re-read at every reset (and at every
    step when ``context_on_step``): from ``context`` if given (a mapping, a callable with no
    argument, or a callable of the unwrapped env, e.g. one that reads a MuJoCo model), else
    from ``env.unwrapped.get_context()``, else from attributes ``env.unwrapped.<name>``.

    The action space is the natural action box mapped to Π units at the context seen at
    construction. Observation entries whose Π-group involves the context get unbounded limits
    (their Π range moves with the context); context-free entries keep their bounds. Both
    spaces, and the observations returned, keep the inner env's dtypes.

    The constructor's arguments are recorded the Gymnasium way
    (:class:`gymnasium.utils.RecordConstructorArgs`), with the units as plain data even when
    they were read from the env's metadata: ``gym.make(env.spec)`` rebuilds the wrapped env,
    units and context source included (``metadata`` set on an instance does not survive the
    rebuild; Gymnasium's ``check_env`` rebuilds the env this way).

    :param env: the env to wrap (natural units).
    :param units: its units, if it does not declare them.
    :param context: where to read the context from, for an env that does not report it: a
        mapping, a callable with no argument, or a callable of the unwrapped env returning
        one (re-read at every reset, and the one that stays right in ``gym.make(env.spec)``);
        for an env with ``get_context()`` it must agree with what the env reports.
    :param context_groups_in_observation: append the context's own dimensionless groups (e.g.
        cart_mass/pole_mass) to the observation.
    :param context_on_step: re-read the context at every step, not only at reset.
    :param context_estimator: a :class:`~pi_mdp.estimation.ContextEstimator` for an env whose
        context is not measured: the wrapper then never reads the env's context. At every
        reset the estimator restarts from ``context_prior``; after every step it is updated
        with the natural transition, and its estimate maps the next observation and action.
        ``info["context"]`` holds the estimate used for that step's action (and
        ``info["context_estimation"]`` the estimator's diagnostics, if it has any).
    :param context_prior: the estimator's prior at every reset (default: the estimator's
        estimate at construction, e.g. the context its model was trained at).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        units: UnitSpec | Mapping[str, Any] | None = None,
        context: ContextSource | None = None,
        context_groups_in_observation: bool = False,
        context_on_step: bool = False,
        context_estimator: ContextEstimator | None = None,
        context_prior: Mapping[str, float] | None = None,
    ) -> None:
        gym.Wrapper.__init__(self, env)
        if context_estimator is not None:
            if not isinstance(context_estimator, ContextEstimator):
                raise TypeError(
                    f"context_estimator must have reset(prior), update(observation, action, "
                    f"next_observation) and context; got {context_estimator!r}"
                )
            if context is not None or context_on_step:
                raise ValueError(
                    "PiMDPWrapper: context_estimator replaces context= and context_on_step "
                    "(the context is estimated, not read); pass one or the other"
                )
        elif context_prior is not None:
            raise ValueError("PiMDPWrapper: context_prior is the prior of a context_estimator")
        if units is None:
            units = env.unwrapped.metadata.get("units")
            if units is None:
                inner = env.unwrapped
                name = inner.spec.id if inner.spec else type(inner).__name__
                raise ValueError(
                    f"env {name} declares no units: set env.unwrapped.metadata['units'] = "
                    "{'observation': {...}, 'action': {...}, 'context': {...}} or pass "
                    "PiMDPWrapper(env, units=...)"
                )
        self.transform = PiTransform(units)
        spec = self.transform.spec
        # recorded after the units are resolved: the rebuilt env need not carry metadata
        RecordConstructorArgs.__init__(
            self,
            units=spec.to_dict(),
            context=context,
            context_groups_in_observation=context_groups_in_observation,
            context_on_step=context_on_step,
            context_estimator=context_estimator,
            context_prior=context_prior,
        )
        self._natural_obs_space = _box_1d(
            env.observation_space, "observation", len(spec.observation)
        )
        self._natural_act_space = _box_1d(env.action_space, "action", len(spec.action))
        self._context_source = context
        self.context_groups_in_observation = context_groups_in_observation
        self.context_on_step = context_on_step
        self.context_estimator = context_estimator
        self._prior: dict[str, float] | None = None
        if context_estimator is not None:
            prior = context_estimator.context if context_prior is None else context_prior
            self._prior = self._checked_context(prior, "context_prior")
        self._last_natural_obs: np.ndarray | None = None
        self._set_context(self._read_context())

        k_act = np.asarray(self.transform.action_scale(self.context))
        bounds = np.stack(
            [self._natural_act_space.low * k_act, self._natural_act_space.high * k_act]
        )
        act_dtype = self._natural_act_space.dtype
        self.action_space = spaces.Box(
            bounds.min(axis=0).astype(act_dtype),
            bounds.max(axis=0).astype(act_dtype),
            dtype=act_dtype,
        )
        context_free = ~self.transform.observation_exponents.any(axis=1)
        low = np.where(context_free, self._natural_obs_space.low, -np.inf)
        high = np.where(context_free, self._natural_obs_space.high, np.inf)
        n_groups = len(self.transform.basis.context_groups) if context_groups_in_observation else 0
        obs_dtype = self._natural_obs_space.dtype
        self.observation_space = spaces.Box(
            np.concatenate([low, np.zeros(n_groups)]).astype(obs_dtype),
            np.concatenate([high, np.full(n_groups, np.inf)]).astype(obs_dtype),
            dtype=obs_dtype,
        )

    # ------------------------------------------------------------------ context

    def _checked_context(self, raw: Mapping[str, Any], what: str) -> dict[str, float]:
        names = self.transform.context_names
        missing = [n for n in names if n not in raw]
        unknown = sorted(set(raw) - set(names))
        if missing or unknown:
            raise ValueError(
                f"PiMDPWrapper: {what} must name the context variables {names}; missing "
                f"{missing}, unknown {unknown}"
            )
        context = {n: float(raw[n]) for n in names}
        self.transform.context_vector(context)  # validates: finite, positive where needed
        return context

    def _read_context(self) -> dict[str, float]:
        if self._prior is not None:
            return dict(self._prior)  # estimated: the env's own context is never read
        names = self.transform.context_names
        source = self._context_source
        inner = self.env.unwrapped
        if source is not None:
            if callable(source):
                raw = source(inner) if _takes_the_env(source) else source()  # type: ignore[call-arg]
            else:
                raw = source
        elif hasattr(inner, "get_context"):
            raw = inner.get_context()
        else:
            absent = [n for n in names if not hasattr(inner, n)]
            if absent:
                raise AttributeError(
                    f"cannot read context {absent} from {type(inner).__name__}: it has no "
                    "get_context() and no such attributes; pass PiMDPWrapper(env, context=...)"
                )
            raw = {n: getattr(inner, n) for n in names}
        if not isinstance(raw, Mapping):
            raise TypeError(f"the context must be a mapping name -> value, got {raw!r}")
        missing = [n for n in names if n not in raw]
        if missing:
            raise KeyError(f"context {missing} missing from {dict(raw)}; the units declare {names}")
        context: dict[str, float] = {}
        for n in names:
            try:
                context[n] = float(raw[n])
            except (TypeError, ValueError) as err:
                raise ValueError(f"context value {n}={raw[n]!r} is not a number") from err
        self.transform.context_vector(context)  # validates: finite, positive where needed
        if source is not None:
            unknown = sorted(set(raw) - set(names))
            if unknown:
                raise ValueError(
                    f"PiMDPWrapper(context=...) names {unknown}, not contexts of the units "
                    f"({list(names)})"
                )
            if hasattr(inner, "get_context"):
                _check_same_context(context, inner.get_context())
        return context

    def _set_context(self, context: dict[str, float]) -> None:
        # the context is fixed within an episode: compute the scale vectors once, not per step
        self.context = context
        #: the Π-policy step at the current context (shared with the batched evaluator)
        self.policy_step = PiPolicyStep(
            self.transform,
            context,
            context_groups=self.context_groups_in_observation,
            action_low=self._natural_act_space.low,
            action_high=self._natural_act_space.high,
        )

    # ------------------------------------------------------------------ Φ_Π plumbing

    def observation_to_pi(self, obs: np.ndarray) -> np.ndarray:
        """Φ_Π of a natural observation at the current context (plus context groups if asked),
        in the dtype of the observation space."""
        return self.policy_step.observation_to_pi(obs, dtype=self.observation_space.dtype)

    def action_from_pi(self, action_pi: np.ndarray) -> np.ndarray:
        """Φ_Π⁻¹ of a Π action at the current context, clipped to the natural actuator limits."""
        return self.policy_step.action_from_pi(action_pi, dtype=self._natural_act_space.dtype)

    # ------------------------------------------------------------------ gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env, re-read the context and return the Π observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._set_context(self._read_context())
        if self.context_estimator is not None:
            self.context_estimator.reset(dict(self.context))
        self._last_natural_obs = np.asarray(obs)
        info = {**info, "context": dict(self.context), "natural_observation": obs}
        return self.observation_to_pi(obs), info

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Map the Π action to newtons (or whatever the env takes) and step."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action contains NaN or inf: {action.tolist()}")
        natural_action = self.action_from_pi(action)
        obs, reward, terminated, truncated, info = self.env.step(natural_action)
        info = {**info, "natural_action": natural_action, "natural_observation": obs}
        if self.context_estimator is not None:
            if self._last_natural_obs is None:
                raise RuntimeError("PiMDPWrapper: call reset() before step()")
            info["context"] = dict(self.context)  # the estimate this step's action used
            estimate = self.context_estimator.update(
                self._last_natural_obs, natural_action, np.asarray(obs)
            )
            self._set_context(self._checked_context(estimate, "the estimator's context"))
            diagnostics = estimator_diagnostics(self.context_estimator)
            if diagnostics:
                info["context_estimation"] = diagnostics
        elif self.context_on_step:
            self._set_context(self._read_context())
        self._last_natural_obs = np.asarray(obs)
        return self.observation_to_pi(obs), reward, terminated, truncated, info


def _reports_its_context(env_id: str | gym.envs.registration.EnvSpec) -> bool:
    """Whether the env class behind an id has ``get_context`` (so takes ``context=`` itself)."""
    spec = gym.spec(env_id) if isinstance(env_id, str) else env_id
    entry = spec.entry_point
    creator = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    return callable(getattr(creator, "get_context", None))


def make(
    env_id: str | gym.envs.registration.EnvSpec,
    units: UnitSpec | Mapping[str, Any] | None = None,
    context: ContextSource | None = None,
    context_groups_in_observation: bool = False,
    context_on_step: bool = False,
    **kwargs: Any,
) -> PiMDPWrapper:
    """``gym.make(env_id, **kwargs)`` wrapped in :class:`PiMDPWrapper`, in one call.

    ``gym.make(env.spec)`` of the result rebuilds it, units and context source included.

    :param env_id: a registered env id (or spec), e.g. ``"InvertedPendulum-v5"``.
    :param units: the env's units, if it does not declare them in ``metadata["units"]``.
    :param context: for an env that reports its own context (``get_context()``, as the
        contextual envs of :mod:`pi_mdp.envs`), a mapping given to ``gym.make`` as the env's
        ``context=`` (it sets the physics); otherwise the wrapper's context source: a mapping,
        a callable with no argument, or a callable of the unwrapped env.
    :param context_groups_in_observation: see :class:`PiMDPWrapper`.
    :param context_on_step: see :class:`PiMDPWrapper`.
    :param kwargs: keyword arguments of ``gym.make`` (the env's own, ``max_episode_steps``...).
    """
    source = context
    if context is not None and isinstance(context, Mapping) and _reports_its_context(env_id):
        if "context" in kwargs:
            raise TypeError("pi_mdp.make got context= twice (as its argument and in kwargs)")
        kwargs["context"] = dict(context)
        source = None
    return PiMDPWrapper(
        gym.make(env_id, **kwargs),
        units=units,
        context=source,
        context_groups_in_observation=context_groups_in_observation,
        context_on_step=context_on_step,
    )
