"""Contextual cart-pole swing-up: dm_control's suite cart-pole (MuJoCo) with settable physics.

The context (pole mass, pole length, cart mass, gravity) is written into dm_control's
``cartpole.xml`` (explicit geom masses, the pole's ``fromto``, the gravity), and the model is
recompiled when it changes. The pole's radius scales with its length (geometric similarity:
the pole's inertia stays exactly ``∝ pole_mass * pole_length²``, so no hidden length enters
and the Π-dynamics are exact); ``pole_radius=`` holds it fixed instead, as realworldrl_suite's
cart-pole does when it changes the pole length.
The env steps the MuJoCo model directly instead of wrapping the dm_control task with shimmy,
because the observation, reward, start distribution and context are all ours: a dm_env wrapper
would only add per-step overhead and a second observation/reward to keep out of the way.
"""

from __future__ import annotations

import os

# dm_control picks an OpenGL backend on import and warns on headless machines; physics needs
# none. Respect a backend the user chose.
os.environ.setdefault("MUJOCO_GL", "disable")

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from functools import lru_cache
from typing import Any, ClassVar

import mujoco
import numpy as np
from dm_control.suite import cartpole as dm_cartpole
from gymnasium import spaces

from pi_mdp.envs.base import ContextualEnv

__all__ = ["ContextualCartpoleEnv", "cartpole_xml", "observation_from_qpos_qvel"]

MAX_FORCE = 10.0  # N: the XML motor has gear 10 and ctrlrange [-1, 1]
DT = 0.05  # s, control step (5 physics steps of the XML's 0.01 s)
POLE_RADIUS_RATIO = 0.045  # pole radius / pole length (dm_control: 0.045 m for a 1 m pole)
NOMINAL_POLE_RADIUS = 0.045  # m, dm_control's pole radius (at its 1 m pole)


@lru_cache(maxsize=1)
def _base_model() -> tuple[bytes, dict[str, bytes]]:
    xml, assets = dm_cartpole.get_model_and_assets()
    return (xml.encode() if isinstance(xml, str) else xml), dict(assets)


def cartpole_xml(
    pole_mass: float,
    pole_length: float,
    cart_mass: float,
    g: float,
    pole_radius: float | None = None,
) -> tuple[str, dict[str, bytes]]:
    """dm_control's ``cartpole.xml`` rewritten for a context, with its assets.

    The pole geom gets an explicit ``fromto`` (its length), ``size`` (its radius) and
    ``mass``; the cart geom an explicit ``mass``; ``<option>`` the gravity. An explicit geom
    mass fixes the mass whatever the length. By default the radius is
    ``POLE_RADIUS_RATIO * pole_length`` (geometric similarity: the pole stays self-similar and
    its inertia is exactly ``∝ pole_mass * pole_length²``, so the Π-dynamics are exact); a
    fixed ``pole_radius`` is a fifth length outside the context (realworldrl_suite's choice),
    which makes Π-equivariance under length changes approximate. The skybox include is
    dropped: it is visual only and costs ~0.1 s per compile.

    :param pole_mass: pole mass (kg).
    :param pole_length: pole length (m).
    :param cart_mass: cart mass (kg).
    :param g: gravitational acceleration (m/s²).
    :param pole_radius: a fixed pole radius (m), or None to scale it with the length.
    :return: the XML text and the assets dict for ``mujoco.MjModel.from_xml_string``.
    """
    xml, assets = _base_model()
    root = ET.fromstring(xml)
    for include in root.findall("include"):
        if "skybox" in include.get("file", ""):
            root.remove(include)
    option = root.find("option")
    pole = root.find(".//geom[@name='pole_1']")
    cart = root.find(".//geom[@name='cart']")
    if option is None or pole is None or cart is None:
        raise RuntimeError("dm_control's cartpole.xml lacks <option>, geom 'pole_1' or 'cart'")
    option.set("gravity", f"0 0 {-float(g)!r}")
    pole.set("fromto", f"0 0 0 0 0 {float(pole_length)!r}")
    radius = POLE_RADIUS_RATIO * float(pole_length) if pole_radius is None else float(pole_radius)
    pole.set("size", repr(radius))
    pole.set("mass", repr(float(pole_mass)))
    cart.set("mass", repr(float(cart_mass)))
    return ET.tostring(root, encoding="unicode"), assets


def observation_from_qpos_qvel(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Observations ``(x, cos θ, sin θ, ẋ, θ̇)`` from MuJoCo states, batched over leading axes.

    :param qpos: ``(..., 2)`` slider position (m) and hinge angle θ (rad, 0 upright).
    :param qvel: ``(..., 2)`` slider velocity (m/s) and hinge angular velocity (rad/s).
    :return: ``(..., 5)`` float64 observations.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    qvel = np.asarray(qvel, dtype=np.float64)
    theta = qpos[..., 1]
    return np.stack(
        [qpos[..., 0], np.cos(theta), np.sin(theta), qvel[..., 0], qvel[..., 1]], axis=-1
    )


def _finite(name: str, value: Any, allow_zero: bool) -> float:
    bound = ">= 0" if allow_zero else "> 0"
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return v


class ContextualCartpoleEnv(ContextualEnv):
    """Cart-pole swing-up with context (pole_mass, pole_length, cart_mass, g).

    Observation ``(x, cos θ, sin θ, ẋ, θ̇)`` (float32) with θ = 0 upright and the tip at
    ``(x + l sin θ, l cos θ)`` relative to the rail; action: the force on the cart in newtons,
    clipped to ±10 N. Each step lasts :attr:`dt` = 0.05 s (5 RK4 steps of 0.01 s). There is no
    termination; ``gymnasium.make`` truncates at 200 steps (10 s). The cart's rail is limited
    to ±1.8 m by MuJoCo's soft joint limit (physics, not termination).

    Context ranges (:attr:`context_range`): masses in [1e-3, 100] kg, pole length in
    [0.05, 10] m, g in [0.1, 100] m/s².

    Reward ``exp(-d² / (2 (w l)²))`` in [0, 1] with ``d`` the distance of the pole tip from
    its upright position over the rail's centre (PILCO's cost) and ``w`` = ``cost_width``
    in pole lengths, written as the saturating reward of :class:`ContextualEnv` on the
    observation (:attr:`reward_target`, :attr:`reward_weight`).

    :param context: initial context values (defaults to :attr:`nominal_context`).
    :param start: ``"swingup"`` (hanging down: slider ``init_std·N(0,1)``, hinge
        ``π + init_std·N(0,1)``, velocities ``init_std·N(0,1)``) or ``"uniform"`` (hinge
        uniform in [-π, π], the rest as for ``"swingup"``).
    :param init_std: standard deviation of the start noise (PILCO's S₀ = 0.01·I).
    :param cost_width: width ``w`` of the saturating reward, in pole lengths.
    :param joint_damping: keep the XML's tiny joint damping (slider 5e-4 N·s/m, hinge
        2e-6 N·m·s). These are dimensional constants outside the context, so Π-equivariance
        (DESIGN §7) is exact only with ``joint_damping=False`` (else it holds to ~1e-4).
    :param pole_radius: None (default): the pole's radius is ``0.045 * pole_length``
        (geometric similarity, which keeps its inertia ``∝ pole_mass * pole_length²`` and the
        Π-dynamics exact). A number holds the radius at that many metres whatever the length
        (e.g. ``NOMINAL_POLE_RADIUS`` = 0.045, dm_control's pole and realworldrl_suite's
        convention): a length outside the context, so Π-equivariance under pole-length changes
        is then approximate.
    :param render_mode: unused (no rendering); accepted for Gymnasium compatibility.
    """

    metadata: dict[str, Any] = {
        "render_modes": [],
        "render_fps": int(1 / DT),
        "units": {
            "observation": {
                "x": "m",
                "cos_theta": "1",
                "sin_theta": "1",
                "x_dot": "m/s",
                "theta_dot": "rad/s",
            },
            "action": {"force": "N"},
            "context": {"pole_mass": "kg", "pole_length": "m", "cart_mass": "kg", "g": "m/s^2"},
            # the paper's choice: force scaled by the pole mass; cart_mass/pole_mass is left over
            "repeating": ["pole_mass", "pole_length", "g"],
        },
    }
    nominal_context: ClassVar[dict[str, float]] = {
        "pole_mass": 0.1,
        "pole_length": 1.0,
        "cart_mass": 1.0,
        "g": 9.81,
    }
    context_range: ClassVar[dict[str, tuple[float, float]]] = {
        "pole_mass": (1e-3, 100.0),
        "pole_length": (0.05, 10.0),
        "cart_mass": (1e-3, 100.0),
        "g": (0.1, 100.0),
    }
    dt = DT

    model: mujoco.MjModel
    data: mujoco.MjData

    def __init__(
        self,
        context: Mapping[str, float] | None = None,
        start: str = "swingup",
        init_std: float = 0.1,
        cost_width: float = 0.5,
        joint_damping: bool = True,
        pole_radius: float | None = None,
        render_mode: str | None = None,
    ) -> None:
        if start not in ("swingup", "uniform"):
            raise ValueError(f"start must be 'swingup' or 'uniform', got {start!r}")
        self.start = start
        self.init_std = _finite("init_std", init_std, allow_zero=True)
        self.cost_width = _finite("cost_width", cost_width, allow_zero=False)
        self.joint_damping = bool(joint_damping)
        self.pole_radius = (
            None if pole_radius is None else _finite("pole_radius", pole_radius, allow_zero=False)
        )
        self.render_mode = render_mode
        self.action_space = spaces.Box(-MAX_FORCE, MAX_FORCE, shape=(1,), dtype=np.float32)
        high = np.array([np.inf, 1.0, 1.0, np.inf, np.inf], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._built_for: dict[str, float] | None = None
        super().__init__(context)

    # ------------------------------------------------------------------ physics

    def _apply_context(self) -> None:
        if self._built_for == self._context:
            return
        c = self._context
        xml, assets = cartpole_xml(
            c["pole_mass"], c["pole_length"], c["cart_mass"], c["g"], self.pole_radius
        )
        model = mujoco.MjModel.from_xml_string(xml, assets)
        if not self.joint_damping:
            model.dof_damping[:] = 0.0
        data = mujoco.MjData(model)
        if self._built_for is not None:  # keep the state across a rebuild
            data.qpos[:] = self.data.qpos
            data.qvel[:] = self.data.qvel
        mujoco.mj_forward(model, data)
        n_substeps = round(DT / model.opt.timestep)
        if not math.isclose(n_substeps * model.opt.timestep, DT):
            raise RuntimeError(f"dt={DT} is not a multiple of the timestep {model.opt.timestep}")
        self.model, self.data = model, data
        self._n_substeps = n_substeps
        self._gear = float(model.actuator_gear[0, 0])
        self._built_for = dict(c)

    @property
    def state(self) -> np.ndarray:
        """A copy of the MuJoCo state ``(x, θ, ẋ, θ̇)``; assigning it sets the state."""
        return np.concatenate([self.data.qpos, self.data.qvel])

    @state.setter
    def state(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=np.float64)
        if value.shape != (4,):
            raise ValueError(f"state must have shape (4,) = (x, θ, ẋ, θ̇), got {value.shape}")
        self.set_state(value[:2], value[2:])

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Set the MuJoCo state: ``qpos = (x, θ)``, ``qvel = (ẋ, θ̇)``."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)

    def _obs64(self) -> np.ndarray:
        (x, theta), (x_dot, theta_dot) = self.data.qpos, self.data.qvel
        return np.array([x, math.cos(theta), math.sin(theta), x_dot, theta_dot])

    # ------------------------------------------------------------------ reward

    @property
    def reward_target(self) -> np.ndarray:
        return np.array([0.0, 1.0, 0.0, 0.0, 0.0])

    @property
    def reward_weight(self) -> np.ndarray:
        # d²/l² = (x/l + sin θ)² + (cos θ - 1)², a quadratic form in δ = o - o*
        inv_l = 1.0 / self._context["pole_length"]
        m = np.zeros((5, 5))
        m[0, 0] = inv_l**2
        m[0, 2] = m[2, 0] = inv_l
        m[2, 2] = 1.0
        m[1, 1] = 1.0
        return m / self.cost_width**2

    # ------------------------------------------------------------------ Gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``options`` may hold ``"context"`` and ``"start"``."""
        super().reset(seed=seed)
        start = (options or {}).get("start", self.start)
        if start not in ("swingup", "uniform"):
            raise ValueError(f"options['start'] must be 'swingup' or 'uniform', got {start!r}")
        self._reset_context(options)
        noise = self.init_std * self.np_random.standard_normal(4)
        uniform = start == "uniform"
        hinge = self.np_random.uniform(-np.pi, np.pi) if uniform else np.pi + noise[1]
        mujoco.mj_resetData(self.model, self.data)
        self.set_state(np.array([noise[0], hinge]), noise[2:])
        return self._obs64().astype(np.float32), {"context": self.get_context()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Push the cart with a force (N, clipped to ±10 N) for one 0.05 s step."""
        force = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        if not math.isfinite(force):
            raise ValueError(f"action must be finite, got {action!r}")
        self.data.ctrl[0] = min(max(force, -MAX_FORCE), MAX_FORCE) / self._gear
        mujoco.mj_step(self.model, self.data, nstep=self._n_substeps)
        obs = self._obs64()
        reward = float(self.reward_from_observation(obs))
        return obs.astype(np.float32), reward, False, False, {"context": self.get_context()}
