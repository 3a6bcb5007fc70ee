"""Dimensionless Markov decision processes (Charvet, Stein & Murray-Smith, AAAI 2025).

Units -> Buckingham-Π groups -> the transform Φ_Π -> :class:`PiMDPWrapper` for any Gymnasium
env that declares its units, plus contextual pendulum and cart-pole envs.
"""

from __future__ import annotations

import os

# dm_control picks an OpenGL backend when imported and warns on machines with no display;
# physics needs none. Respect a backend the user chose.
os.environ.setdefault("MUJOCO_GL", "disable")

from pi_mdp.buckingham import BuckinghamError, PiBasis, PiGroup, buckingham
from pi_mdp.envs import register_envs
from pi_mdp.estimation import ContextEstimator
from pi_mdp.policy_step import PiPolicyStep
from pi_mdp.transform import PiTransform, UnitSpec
from pi_mdp.units import Dimension, UnitError, dimension
from pi_mdp.wrapper import PiMDPWrapper, make

__version__ = "0.1.0"

__all__ = [
    "BuckinghamError",
    "ContextEstimator",
    "Dimension",
    "PiBasis",
    "PiGroup",
    "PiMDPWrapper",
    "PiPolicyStep",
    "PiTransform",
    "UnitError",
    "UnitSpec",
    "buckingham",
    "dimension",
    "make",
    "register_envs",
]

register_envs()
