"""PILCO and Π-PILCO with GPyTorch dynamics on Stable-Baselines3's ``BaseAlgorithm`` API."""

from pi_pilco.context_estimation import GPContextEstimator
from pi_pilco.gp import GPDynamicsModel, GPFitError
from pi_pilco.pi_dynamics import collect_pi_transitions, fit_pi_dynamics
from pi_pilco.pilco import PiPILCO
from pi_pilco.policies import LinearPolicy, PILCOPolicy, RBFLinearPolicy, RBFPolicy
from pi_pilco.serialization import ModelFileError
from pi_pilco.settings import PILCOSettings

__all__ = [
    "GPContextEstimator",
    "GPDynamicsModel",
    "GPFitError",
    "LinearPolicy",
    "ModelFileError",
    "PILCOPolicy",
    "PILCOSettings",
    "PiPILCO",
    "RBFLinearPolicy",
    "RBFPolicy",
    "collect_pi_transitions",
    "fit_pi_dynamics",
]
