"""A user env that declares its units: a mass-spring-damper pushed by a force.

Run it with ``.venv/bin/python docs/examples/mass_spring_damper.py``; the docs page
"Declare the units of your own env" shows this file and its output.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class MassSpringDamperEnv(gym.Env):
    """Regulate ``m ẍ + b ẋ + k x = u`` to x = 0 from a start at about ``x0``.

    Context: mass m (kg), stiffness k (N/m), damping b (N·s/m) and the length scale of the
    task x0 (m), all plain attributes. Observation (x, ẋ); action: the force u in newtons.
    """

    # Plain data: declaring units needs no import of pi_mdp. Mapping order = vector order.
    metadata = {
        "render_modes": [],
        "units": {
            "observation": {"x": "m", "x_dot": "m/s"},
            "action": {"force": "N"},
            "context": {"m": "kg", "k": "N/m", "b": "N*s/m", "x0": "m"},
        },
    }

    def __init__(self, m=1.0, k=4.0, b=0.4, x0=0.1, dt=0.05, max_force=1.0):
        self.m, self.k, self.b, self.x0 = m, k, b, x0  # the context, read by PiMDPWrapper
        self.dt = dt
        self.action_space = spaces.Box(-max_force, max_force, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.state = np.zeros(2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # a start in the task's own units (x0, x0·√(k/m)) keeps the Π start distribution fixed
        noise = 0.1 * self.np_random.standard_normal(2)
        self.state = self.x0 * np.array([1.0 + noise[0], np.sqrt(self.k / self.m) * noise[1]])
        return self.state.astype(np.float32), {}

    def step(self, action):
        u = float(np.clip(action[0], self.action_space.low[0], self.action_space.high[0]))
        x, x_dot = self.state
        x_ddot = (u - self.b * x_dot - self.k * x) / self.m
        x_dot = x_dot + x_ddot * self.dt  # semi-implicit Euler
        x = x + x_dot * self.dt
        self.state = np.array([x, x_dot])
        reward = float(np.exp(-0.5 * (x / (0.2 * self.x0)) ** 2))  # in [0, 1], dimensionless
        return self.state.astype(np.float32), reward, False, False, {}


if __name__ == "__main__":
    import pi_mdp

    env = pi_mdp.PiMDPWrapper(gym.wrappers.TimeLimit(MassSpringDamperEnv(), 200))
    print(env.transform.basis)
    print("context:", env.context)
    print("Π action space:", env.action_space)
    obs, info = env.reset(seed=0)
    print("natural observation:", info["natural_observation"], "-> Π observation:", obs)
    obs, reward, terminated, truncated, info = env.step(np.array([-0.5], dtype=np.float32))
    print("Π action [-0.5] -> natural force:", info["natural_action"])
