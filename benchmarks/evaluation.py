"""Evaluate a policy over many contexts and episodes at once (natural or Π policies).

A policy is a batched function ``actions = policy(observations)`` in its own units: natural
units for a natural policy, Π units for a Π policy (given its :class:`~pi_mdp.PiTransform`),
exactly as :class:`~pi_mdp.PiMDPWrapper` would present them: Φ_Π with each row's own context
on the way in, Φ_Π⁻¹ and the natural actuator limits on the way out. Both run the same
:class:`~pi_mdp.PiPolicyStep`.

With a ``context_estimator`` (:class:`pi_pilco.GPContextEstimator`) a Π policy does not see the
measured context: every episode starts from the nominal context as the prior, and Φ_Π and Φ_Π⁻¹
use each episode's online estimate, updated after every held action.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from benchmarks.simulators import SIMULATORS, BatchSimulator
from pi_mdp import PiPolicyStep, PiTransform

__all__ = [
    "ESTIMATE_CHECKPOINTS",
    "EvalResult",
    "PolicyFn",
    "evaluate",
    "pilco_success_at",
    "policy_fn_of",
    "success_of",
]

PolicyFn = Callable[[np.ndarray], np.ndarray]

#: velocity threshold of the paper's success test (natural units)
SUCCESS_EPS = 0.05
#: the strict test also asks the pole to be within this angle of upright (rad)
UPRIGHT_TOL = 0.1
#: and the cart within this distance of the rail's centre (m): a pole resting upright at the
#: end of the rail is not a swing-up
POSITION_TOL = 0.5
#: env steps after which an evaluation with an estimated context records the estimates
ESTIMATE_CHECKPOINTS = (10, 20, 200)


def success_of(final_obs: np.ndarray, env_id: str) -> dict[str, np.ndarray]:
    """The success tests of the last natural observation of each episode.

    ``paper``: every velocity within :data:`SUCCESS_EPS` (the paper's test, which a pendulum
    resting hanging down passes); ``strict``: the same, the pole within :data:`UPRIGHT_TOL` of
    upright and, on the cart-pole, the cart within :data:`POSITION_TOL` of the centre.

    :param final_obs: natural observations ``(..., d)``.
    :param env_id: the contextual env they come from.
    :return: boolean arrays of shape ``final_obs.shape[:-1]`` under ``"paper"``, ``"strict"``.
    """
    if env_id not in SIMULATORS:
        raise ValueError(f"no success test for env {env_id!r}; known: {sorted(SIMULATORS)}")
    sim = SIMULATORS[env_id]
    obs = np.asarray(final_obs, dtype=np.float64)
    calm = np.all(np.abs(obs[..., list(sim.velocity_indices)]) <= SUCCESS_EPS, axis=-1)
    centred = np.all(np.abs(obs[..., list(sim.position_indices)]) <= POSITION_TOL, axis=-1)
    upright = sim.upright_angle(obs) <= UPRIGHT_TOL
    return {"paper": calm, "strict": calm & upright & centred}


@dataclass
class EvalResult:
    """Per-context, per-episode outcomes of an evaluation.

    :param contexts: the evaluated contexts (full dicts, natural units).
    :param returns: sum of per-step rewards in [0, 1], ``(n_contexts, n_episodes)``.
    :param success_paper: last-step velocities within ``SUCCESS_EPS``.
    :param success_strict: the same, the pole within ``UPRIGHT_TOL`` of upright and the cart
        within ``POSITION_TOL`` of the centre (see :func:`success_of`).
    :param final_obs: natural observation at the last step ``(n_contexts, n_episodes, d)``.
    :param estimates: with an estimated context, env step -> the estimate of every context
        variable then ``(n_contexts, n_episodes, K)`` (natural units, ``context_names`` order).
    :param context_names: the order of the estimates' last axis.
    """

    contexts: list[dict[str, float]]
    returns: np.ndarray
    success_paper: np.ndarray
    success_strict: np.ndarray
    final_obs: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    estimates: dict[int, np.ndarray] = field(default_factory=dict)
    context_names: list[str] = field(default_factory=list)

    def summary(self) -> list[dict[str, float]]:
        """One row per context: the context, mean return and both success rates."""
        rows = []
        for i, c in enumerate(self.contexts):
            rows.append(
                {
                    **c,
                    "mean_return": float(self.returns[i].mean()),
                    "std_return": float(self.returns[i].std()),
                    "success_paper": float(self.success_paper[i].mean()),
                    "success_strict": float(self.success_strict[i].mean()),
                }
            )
        return rows


def policy_fn_of(model: Any) -> PolicyFn:
    """A batched policy function from a PiPILCO or SB3 model (deterministic actions)."""
    policy = getattr(model, "policy", None)
    if policy is not None and hasattr(policy, "moment_match"):  # PILCO: call the module directly
        import torch

        def pilco(obs: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return policy(torch.as_tensor(obs, dtype=torch.float64)).numpy()

        return pilco
    return lambda obs: model.predict(obs.astype(np.float32), deterministic=True)[0]


def pilco_success_at(
    model: Any,
    env_id: str,
    context: Mapping[str, float],
    n_episodes: int,
    seed: int,
    steps: int,
    transform: PiTransform | None,
) -> dict[str, float]:
    """Success rates and mean return of a PiPILCO model's policy at one context (the summary
    row of :func:`evaluate`), with its actions held for its ``action_repeat``: PILCO's
    stopping test, and the check of the experiments at fixed data.

    :param model: a PiPILCO model.
    :param env_id: its contextual env.
    :param context: the context (partial dicts are completed with nominal values).
    :param n_episodes: episodes. :param seed: seed of their initial states.
    :param steps: env steps per episode.
    :param transform: the Π transform if the model is a Π model, else None.
    """
    result = evaluate(
        policy_fn_of(model),
        env_id,
        [context],
        n_episodes=n_episodes,
        seed=seed,
        steps=steps,
        control_interval=model.action_repeat,
        transform=transform,
    )
    return result.summary()[0]


def evaluate(
    policy: PolicyFn,
    env_id: str,
    contexts: Sequence[Mapping[str, float]],
    n_episodes: int = 100,
    seed: int = 0,
    steps: int = 200,
    control_interval: int = 1,
    transform: PiTransform | None = None,
    init_std: float = 0.1,
    context_estimator: Any = None,
    env_options: Mapping[str, Any] | None = None,
) -> EvalResult:
    """Run ``n_episodes`` episodes at each context with fixed initial states.

    :param policy: batched policy in its own units (see the module docstring).
    :param env_id: ``pi_mdp/Pendulum-v0`` or ``pi_mdp/CartpoleSwingup-v0``.
    :param contexts: contexts to evaluate (partial dicts are completed with nominal values).
    :param n_episodes: episodes per context (the same initial states at every context).
    :param seed: seed of the initial states.
    :param steps: env steps per episode (200 = 10 s, longer than PILCO's training horizon).
    :param control_interval: env steps each action is held (PILCO's ``action_repeat``).
    :param transform: the Π transform if the policy acts in Π units, else None.
    :param init_std: std of the swing-up start noise (natural units).
    :param context_estimator: estimate the context online instead of measuring it (a Π
        policy only): an object with ``start(priors)``, ``step(batch, obs, action, next_obs)``
        and ``context_rows(batch)``, as :class:`pi_pilco.GPContextEstimator`; its transitions
        are the held actions (its ``transition_steps`` must equal ``control_interval``).
    :param env_options: keyword arguments of the env besides the context (a grid's
        :attr:`~benchmarks.grids.Grid.env_options`, e.g. a fixed ``pole_radius``).
    """
    if env_id not in SIMULATORS:
        raise ValueError(f"no batched simulator for env {env_id!r}; known: {sorted(SIMULATORS)}")
    if steps < 1 or control_interval < 1:
        raise ValueError(
            f"steps and control_interval must be >= 1, got {steps}, {control_interval}"
        )
    if context_estimator is not None:
        if transform is None:
            raise ValueError("an estimated context needs a Π policy: pass its transform=")
        steps_per_transition = getattr(context_estimator, "transition_steps", control_interval)
        if steps_per_transition != control_interval:
            raise ValueError(
                f"the estimator's transition_steps ({steps_per_transition}) must equal the "
                f"policy's control_interval ({control_interval})"
            )
    sim: BatchSimulator = SIMULATORS[env_id](contexts, n_episodes, seed, env_options)
    sim.reset(init_std)
    shape = (sim.n_contexts, n_episodes)
    names = list(transform.context_names) if transform is not None else []
    batch = None
    estimates: dict[int, np.ndarray] = {}
    if context_estimator is not None:
        nominal = sim.env_class().get_context()
        batch = context_estimator.start([nominal] * sim.batch)
    pi_step = (
        None
        if transform is None
        else PiPolicyStep(
            transform,
            sim.context_dict_rows(),  # one context per row
            action_low=sim.action_low,
            action_high=sim.action_high,
        )
    )

    def estimate(t: int, held_from: np.ndarray | None, obs: np.ndarray) -> None:
        """Take the held action's transition in; Φ_Π with the new estimates."""
        nonlocal pi_step
        assert transform is not None  # checked above
        if held_from is not None:
            context_estimator.step(batch, held_from, action, obs)
        rows = context_estimator.context_rows(batch)
        if t in ESTIMATE_CHECKPOINTS:
            estimates[t] = rows.reshape(*shape, -1)
        by_name = {n: rows[:, i] for i, n in enumerate(names)}
        pi_step = PiPolicyStep(
            transform, by_name, action_low=sim.action_low, action_high=sim.action_high
        )

    returns = np.zeros(sim.batch)
    action = np.zeros((sim.batch, len(sim.action_low)))
    held_from: np.ndarray | None = None
    for t in range(steps):
        if t % control_interval == 0:
            obs = sim.observe()
            if batch is not None:
                estimate(t, held_from, obs)
                held_from = obs
            if pi_step is not None:
                _, action = pi_step(policy, obs)
                action = action.reshape(sim.batch, -1)
            else:
                action = np.asarray(policy(obs)).reshape(sim.batch, -1)
                action = np.clip(action, sim.action_low, sim.action_high)
        sim.step(action)
        returns += sim.reward(sim.observe())
    final = sim.observe()
    if batch is not None and steps % control_interval == 0:
        estimate(steps, held_from, final)
    success = success_of(final, env_id)
    return EvalResult(
        contexts=sim.contexts,
        returns=returns.reshape(shape),
        success_paper=success["paper"].reshape(shape),
        success_strict=success["strict"].reshape(shape),
        final_obs=final.reshape(*shape, -1),
        meta={
            "env_id": env_id,
            "n_episodes": n_episodes,
            "seed": seed,
            "steps": steps,
            "control_interval": control_interval,
            "pi_policy": transform is not None,
            "context": "measured" if context_estimator is None else "estimated",
            **({"env_options": dict(env_options)} if env_options else {}),
        },
        estimates=estimates,
        context_names=names if estimates else [],
    )
