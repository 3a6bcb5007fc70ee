"""The settings of :class:`~pi_pilco.PiPILCO`: one dataclass that documents, validates and
serialises them.

``PiPILCO(...)`` takes each setting as a keyword argument (Stable-Baselines3 style) and builds a
:class:`PILCOSettings` from them; the model keeps it as ``model.settings`` and also reads each
setting as an attribute (``model.horizon``). Model files store :meth:`PILCOSettings.to_dict`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pi_pilco.angles import angle_pairs
from pi_pilco.moments.gp0_compiled import BACKENDS as MOMENTS_BACKENDS

__all__ = ["PROPAGATIONS", "PILCOSettings", "SettingsAttributes"]

#: the ways of computing the predicted return (:attr:`PILCOSettings.propagation`)
PROPAGATIONS = ("moments", "particles")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _as_floats(name: str, value: Any) -> Any:
    """``value`` as nested tuples of floats (JSON data, hashable), or None."""
    if value is None:
        return None
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be an array of numbers, got {value!r}") from err
    nested = array.tolist()
    if array.ndim == 0:
        return nested
    if array.ndim == 1:
        return tuple(nested)
    return tuple(tuple(row) for row in nested)


@dataclass(frozen=True)
class PILCOSettings:
    """The algorithm settings of :class:`~pi_pilco.PiPILCO`, checked when made: a bad value
    raises a ValueError naming the setting and the value.

    :param horizon: prediction horizon H in model steps.
    :param action_repeat: env steps per model step (the action is held; PILCO's control
        interval is ``action_repeat * env dt``).
    :param episode_steps: env steps per real training episode, a multiple of
        ``action_repeat`` (None: ``horizon * action_repeat``).
    :param n_random_episodes: episodes with uniformly random actions before the first fit.
    :param random_action_hold: model steps each random action is held (1: a new uniform draw
        every model step). Held actions excite slow modes that i.i.d. draws average out (on
        the cart-pole, forces held 0.3 s swing the pole over the top where forces redrawn every
        0.1 s barely move it).
    :param policy_iterations: L-BFGS iterations of each policy optimisation.
    :param gp_iterations: L-BFGS iterations of each GP hyperparameter fit.
    :param sparse_threshold: above this many data points the GP uses inducing points.
    :param num_inducing: number of inducing points of the sparse GP.
    :param cost_target: target natural observation of the saturating cost (None: the env's
        ``reward_target``).
    :param cost_weight: its weight matrix W in natural units (None: the env's
        ``reward_weight``).
    :param cost_exploration: weight ``b`` of the cost's predicted standard deviation in the
        policy objective, ``E[c] + b·std[c]`` per step (MATLAB PILCO's ``cost.expl``; Deisenroth
        suggests ``b = -0.2``). Negative values favour predicted states whose cost is uncertain
        (a state distribution spread across the cost's edge), an exploration bonus; 0 is the
        plain expected cost. ``pilco/predicted_episode_return`` is logged without it;
        ``pilco/predicted_return`` (``horizon`` − the objective) includes it.
    :param initial_state_samples: resets sampled to estimate the initial state distribution.
    :param checkpoint: recompute rollout steps in the backward pass (memory O(one step)).
    :param angle_observations: ``(cos index, sin index)`` of each angle held in the observation
        as a cosine-sine pair, or None. With it the model state holds θ itself (unwrapped along
        episodes; the GP predicts Δθ) and is augmented with ``(sin θ, cos θ)`` by exact moment
        matching for the GP inputs, the policy inputs and the cost (MATLAB PILCO's ``gTrig``,
        see :mod:`pi_pilco.angles`). The policy still acts on observations. None: the model
        state is the observation.
    :param policy_restarts: after optimising the current policy, optimise this many fresh
        random initialisations too (drawn around all data so far) and keep the policy of the
        best predicted return. Fresh starts get the optimisation out of local optima that warm
        starts keep it in (e.g. a cart-pole policy whose lengthscale for the angle grew so large
        that it ignores the angle); each costs one more optimisation.
    :param restart_screen_iterations: with ``policy_restarts``, screen the fresh starts:
        optimise each for this many L-BFGS iterations only, go on with the best of them for
        the rest of ``policy_iterations`` and compare it with the warm start then. Three
        restarts screened for 20 of 100 iterations cost 1.4 optimisations instead of 3.
        None: every fresh start is optimised in full.
    :param lengthscale_reset: before each warm-started policy optimisation, set every policy
        lengthscale longer than this many times the data's spread of its input back to that
        spread (policies with lengthscales: the RBF ones; spreads floored at 1 % of the
        largest, as in the policy's initialisation). A lengthscale that long means the
        policy no longer sees that input, and its gradient vanishes there, so the optimiser
        cannot bring it back by itself: stalled cart-pole runs end with the sin θ lengthscale
        at 20–120 data spreads, blind to the side of upright the pole is on. Logged as
        ``pilco/lengthscales_reset``. None (default): never.
    :param parallel_restarts: with ``policy_restarts``, optimise the fresh starts in a forked
        second process while this one optimises the warm start (POSIX only). The result is
        bit-identical to running them one after the other (on one machine, at one thread
        count), and an episode's optimisation takes the longer of the two branches instead
        of their sum (0.50 of it, 2.0× faster, for a cart-pole episode with three screened
        restarts on 300 inducing points). For a run that has two cores to itself; beside
        other runs it only makes them share the cores.
    :param propagation: how the predicted return is computed: ``"moments"``, PILCO's analytic
        moment matching (one Gaussian per step), or ``"particles"``, MC-PILCO's estimator
        (``n_particles`` states sampled through the GP by reparameterisation, the cost at each;
        see :mod:`pi_pilco.particles`). The particles' base noise is drawn afresh for each
        policy optimisation and held fixed during it, so that L-BFGS sees a deterministic
        objective.
    :param n_particles: number of particles of ``propagation="particles"``.
    :param moments_backend: who computes the GP moment matching (gp0) of
        ``propagation="moments"``: ``"torch"`` (default), torch operations, or ``"cpp"``, the
        same maths as compiled loops (:mod:`pi_pilco.moments.gp0_compiled`; built on first use,
        needs a C++ compiler and ``ninja``): 1.7-1.8x faster per policy evaluation of
        the cart-pole at 300 inducing points, and equal to the torch path to rounding, not bit
        for bit, so a run with one backend does not reproduce a run with the other.
    :param n_threads: torch threads for :meth:`~pi_pilco.PiPILCO.learn` and
        :meth:`~pi_pilco.PiPILCO.predict_trajectory`, set for the call and restored
        afterwards (also on an exception); None leaves torch's setting alone. PILCO's small
        dense algebra runs fastest on one thread, and far slower with several on a loaded
        machine (548 s against 34 s for two pendulum episodes on a busy 2-core machine).
        Results are bit-identical only at a fixed thread count.
    """

    horizon: int = 40
    action_repeat: int = 1
    episode_steps: int | None = None
    n_random_episodes: int = 1
    random_action_hold: int = 1
    policy_iterations: int = 100
    gp_iterations: int = 100
    sparse_threshold: int = 1000
    num_inducing: int = 300
    cost_target: tuple[float, ...] | None = None
    cost_weight: tuple[tuple[float, ...], ...] | None = None
    cost_exploration: float = 0.0
    initial_state_samples: int = 200
    checkpoint: bool = False
    angle_observations: tuple[tuple[int, int], ...] | None = None
    policy_restarts: int = 0
    restart_screen_iterations: int | None = None
    lengthscale_reset: float | None = None
    parallel_restarts: bool = False
    propagation: str = "moments"
    n_particles: int = 100
    moments_backend: str = "torch"
    n_threads: int | None = 1

    def __post_init__(self) -> None:
        for name in (
            "horizon",
            "action_repeat",
            "random_action_hold",
            "policy_iterations",
            "gp_iterations",
            "initial_state_samples",
            "sparse_threshold",
            "num_inducing",
        ):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not _is_int(self.n_random_episodes) or self.n_random_episodes < 1:
            raise ValueError(
                f"n_random_episodes must be an integer >= 1 (the GP needs data), got "
                f"{self.n_random_episodes!r}"
            )
        steps, repeat = self.episode_steps, self.action_repeat
        if steps is not None and (not _is_int(steps) or steps < repeat or steps % repeat):
            raise ValueError(
                f"episode_steps must be a positive multiple of action_repeat={repeat}, "
                f"got {steps!r}"
            )
        if not _is_int(self.policy_restarts) or self.policy_restarts < 0:
            raise ValueError(
                f"policy_restarts must be an integer >= 0, got {self.policy_restarts!r}"
            )
        screen = self.restart_screen_iterations
        if screen is not None and (not _is_int(screen) or not 1 <= screen < self.policy_iterations):
            raise ValueError(
                f"restart_screen_iterations must be an integer in [1, policy_iterations="
                f"{self.policy_iterations}), or None, got {screen!r}"
            )
        reset = self.lengthscale_reset
        if reset is not None and (
            isinstance(reset, bool) or not isinstance(reset, int | float) or not reset >= 1
        ):
            raise ValueError(
                f"lengthscale_reset must be a number >= 1 (data spreads), or None, got {reset!r}"
            )
        if not isinstance(self.parallel_restarts, bool):
            raise ValueError(
                f"parallel_restarts must be true or false, got {self.parallel_restarts!r}"
            )
        if self.parallel_restarts and not hasattr(os, "fork"):
            raise ValueError("parallel_restarts=True needs os.fork (Linux or macOS)")
        if self.propagation not in PROPAGATIONS:
            raise ValueError(
                f"propagation must be one of {list(PROPAGATIONS)}, got {self.propagation!r}"
            )
        if self.moments_backend not in MOMENTS_BACKENDS:
            raise ValueError(
                f"moments_backend must be one of {list(MOMENTS_BACKENDS)}, got "
                f"{self.moments_backend!r}"
            )
        if not _is_int(self.n_particles) or self.n_particles < 2:
            raise ValueError(f"n_particles must be an integer >= 2, got {self.n_particles!r}")
        threads = self.n_threads
        if threads is not None and (not _is_int(threads) or threads < 1):
            raise ValueError(
                f"n_threads must be a positive integer, or None to leave torch's thread "
                f"count alone, got {threads!r}"
            )
        b = self.cost_exploration
        if isinstance(b, bool) or not isinstance(b, int | float) or not math.isfinite(b):
            raise ValueError(f"cost_exploration must be a finite number, got {b!r}")
        # normalised to plain data: floats, tuples (hashable and JSON-ready)
        set_ = object.__setattr__
        set_(self, "cost_exploration", float(b))
        set_(self, "lengthscale_reset", None if reset is None else float(reset))
        set_(self, "checkpoint", bool(self.checkpoint))
        set_(self, "cost_target", _as_floats("cost_target", self.cost_target))
        set_(self, "cost_weight", _as_floats("cost_weight", self.cost_weight))
        pairs = self.angle_observations
        set_(self, "angle_observations", None if pairs is None else tuple(angle_pairs(pairs)))

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The settings' names, in the order of the fields."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> PILCOSettings:
        """The settings named in ``values`` (others at their defaults); keys that are not
        settings are ignored, so that a constructor's ``locals()`` can be passed."""
        return cls(**{k: values[k] for k in cls.names() if k in values})

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON data (tuples become lists when dumped)."""
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> PILCOSettings:
        """A copy with ``changes``, validated anew."""
        return dataclasses.replace(self, **changes)


class SettingsAttributes:
    """Mixin that reads and writes the fields of ``self.settings`` (a :class:`PILCOSettings`)
    as attributes, as SB3 algorithms expose their hyperparameters: ``model.horizon``, and
    ``model.horizon = 20`` makes a new, validated settings object."""

    settings: PILCOSettings

    def __getattr__(self, name: str) -> Any:
        # only called when normal lookup fails
        settings = self.__dict__.get("settings")
        if settings is not None and name in _NAMES:
            return getattr(settings, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _NAMES:
            self.settings = self.settings.replace(**{name: value})
        else:
            super().__setattr__(name, value)


_NAMES = frozenset(PILCOSettings.names())
