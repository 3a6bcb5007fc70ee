"""Batched simulation of many episodes over many contexts at once, for evaluation.

Each simulator holds ``B = n_contexts * n_episodes`` systems; every context runs the same
``n_episodes`` initial states (natural units), so the natural and the Π policy, and every
context, are evaluated on exactly the same starts. The pendulum's dynamics are closed-form and
vectorised; the cart-pole steps all MuJoCo models in one ``mujoco.rollout`` call per control
step, outside Python.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from pi_mdp.envs.base import ContextualEnv, saturating_reward
from pi_mdp.envs.cartpole import MAX_FORCE, ContextualCartpoleEnv, observation_from_qpos_qvel
from pi_mdp.envs.pendulum import MAX_SPEED, MAX_TORQUE, ContextualPendulumEnv, pendulum_step

__all__ = ["SIMULATORS", "BatchCartpole", "BatchPendulum", "BatchSimulator"]


class BatchSimulator:
    """Common interface: ``reset``, ``observe`` (natural units), ``step`` and the metrics."""

    env_class: ClassVar[type[ContextualEnv]]
    #: indices of the velocity entries of the observation (the paper's success test)
    velocity_indices: ClassVar[tuple[int, ...]]
    #: indices of position entries the strict test bounds (the cart on its rail)
    position_indices: ClassVar[tuple[int, ...]] = ()
    dt: ClassVar[float]
    #: natural actuator limits
    action_low: ClassVar[np.ndarray]
    action_high: ClassVar[np.ndarray]

    def __init__(
        self,
        contexts: Sequence[Mapping[str, float]],
        n_episodes: int,
        seed: int = 0,
        env_options: Mapping[str, Any] | None = None,
    ) -> None:
        if n_episodes < 1 or not contexts:
            raise ValueError(f"need >= 1 context and episode, got {len(contexts)}, {n_episodes}")
        #: keyword arguments of the env besides the context (e.g. ``pole_radius``)
        self.env_options = dict(env_options or {})
        full = []
        for c in contexts:
            env = self.env_class(context=dict(c), **self.env_options)  # validates them
            full.append(env.get_context())
        self.contexts = full
        self.n_contexts, self.n_episodes = len(full), n_episodes
        self.batch = self.n_contexts * n_episodes
        self.context_names = list(full[0])
        #: context of each batch row, ``(B, k)`` in ``context_names`` order
        self.context_rows = np.repeat(
            np.array([[c[k] for k in self.context_names] for c in full]), n_episodes, axis=0
        )
        self.seed = seed
        self._weights = np.repeat(
            np.stack([self.env_class(context=c, **self.env_options).reward_weight for c in full]),
            n_episodes,
            axis=0,
        )
        self._target = self.env_class().reward_target

    def context_dict_rows(self) -> dict[str, np.ndarray]:
        """The per-row context as a mapping of ``(B,)`` arrays (for :class:`PiTransform`)."""
        return {k: self.context_rows[:, i] for i, k in enumerate(self.context_names)}

    def reward(self, obs: np.ndarray) -> np.ndarray:
        """Per-step reward in [0, 1] of each row (the env's own saturating reward, with the
        weight of the row's context)."""
        return saturating_reward(obs, self._target, self._weights)

    @staticmethod
    def upright_angle(obs: np.ndarray) -> np.ndarray:
        """Angle of the pole from upright (rad), from the cos/sin entries of ``(..., d)``."""
        raise NotImplementedError

    def observe(self) -> np.ndarray:
        raise NotImplementedError

    def step(self, action: np.ndarray) -> None:
        raise NotImplementedError

    def reset(self, init_std: float = 0.1) -> None:
        """Start every episode from the shared initial states (swing-up start, std ``init_std``)."""
        raise NotImplementedError


class BatchPendulum(BatchSimulator):
    """Many :class:`~pi_mdp.envs.pendulum.ContextualPendulumEnv` at once (same dynamics)."""

    env_class = ContextualPendulumEnv
    velocity_indices = (2,)
    dt = ContextualPendulumEnv.dt
    action_low, action_high = np.array([-MAX_TORQUE]), np.array([MAX_TORQUE])

    def reset(self, init_std: float = 0.1) -> None:
        noise = init_std * np.random.default_rng(self.seed).standard_normal((self.n_episodes, 2))
        start = np.array([np.pi, 0.0]) + noise
        self.theta = np.tile(start[:, 0], self.n_contexts)
        self.theta_dot = np.tile(start[:, 1], self.n_contexts)

    def observe(self) -> np.ndarray:
        return np.stack([np.cos(self.theta), np.sin(self.theta), self.theta_dot], axis=-1)

    def step(self, action: np.ndarray) -> None:
        torque = np.clip(np.asarray(action, dtype=np.float64)[:, 0], -MAX_TORQUE, MAX_TORQUE)
        m, l, g = (self.context_rows[:, self.context_names.index(k)] for k in ("m", "l", "g"))
        self.theta, self.theta_dot = pendulum_step(
            self.theta, self.theta_dot, torque, m, l, g, self.dt, MAX_SPEED
        )

    @staticmethod
    def upright_angle(obs: np.ndarray) -> np.ndarray:
        return np.abs(np.arctan2(obs[..., 1], obs[..., 0]))


class BatchCartpole(BatchSimulator):
    """Many :class:`~pi_mdp.envs.cartpole.ContextualCartpoleEnv` at once via ``mujoco.rollout``."""

    env_class = ContextualCartpoleEnv
    velocity_indices = (3, 4)
    position_indices = (0,)
    dt = 0.05
    action_low, action_high = np.array([-MAX_FORCE]), np.array([MAX_FORCE])

    def __init__(
        self,
        contexts: Sequence[Mapping[str, float]],
        n_episodes: int,
        seed: int = 0,
        env_options: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(contexts, n_episodes, seed, env_options)
        envs = [ContextualCartpoleEnv(context=c, **self.env_options) for c in self.contexts]
        self._models = [env.model for env in envs for _ in range(n_episodes)]
        self._gear = float(envs[0].model.actuator_gear[0, 0])
        self._n_substeps = round(self.dt / envs[0].model.opt.timestep)
        self._data = [mujoco.MjData(envs[0].model)]
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._state_size = mujoco.mj_stateSize(envs[0].model, self._spec)
        self._nq = envs[0].model.nq

    def reset(self, init_std: float = 0.1) -> None:
        noise = init_std * np.random.default_rng(self.seed).standard_normal((self.n_episodes, 4))
        qpos = np.stack([noise[:, 0], np.pi + noise[:, 1]], axis=-1)
        qvel = noise[:, 2:]
        model, data = self._models[0], self._data[0]
        states = np.empty((self.n_episodes, self._state_size))
        for i in range(self.n_episodes):
            mujoco.mj_resetData(model, data)
            data.qpos[:], data.qvel[:] = qpos[i], qvel[i]
            mujoco.mj_getState(model, data, states[i], self._spec)
        self.state = np.tile(states, (self.n_contexts, 1))

    def _qpos_qvel(self) -> tuple[np.ndarray, np.ndarray]:
        # FULLPHYSICS layout: time, qpos, qvel, ...
        nq = self._nq
        return self.state[:, 1 : 1 + nq], self.state[:, 1 + nq : 1 + 2 * nq]

    def observe(self) -> np.ndarray:
        return observation_from_qpos_qvel(*self._qpos_qvel())

    def step(self, action: np.ndarray) -> None:
        force = np.clip(np.asarray(action, dtype=np.float64), -MAX_FORCE, MAX_FORCE)
        control = (force / self._gear)[:, None, :]
        states, _ = mj_rollout.rollout(
            self._models, self._data, self.state, control, nstep=self._n_substeps
        )
        self.state = states[:, -1, :]

    @staticmethod
    def upright_angle(obs: np.ndarray) -> np.ndarray:
        return np.abs(np.arctan2(obs[..., 2], obs[..., 1]))


SIMULATORS: dict[str, type[BatchSimulator]] = {
    "pi_mdp/Pendulum-v0": BatchPendulum,
    "pi_mdp/CartpoleSwingup-v0": BatchCartpole,
}
