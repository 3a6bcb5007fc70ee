"""PILCO's Gaussian-process dynamics model: the GPyTorch model
(:mod:`~pi_pilco.gp.gpytorch_model`), its training (:mod:`~pi_pilco.gp.training`), the model
class that fits and predicts (:mod:`~pi_pilco.gp.model`) and the posterior it exports for
moment matching (:mod:`~pi_pilco.gp.posterior`)."""

from pi_pilco.gp.model import FitReport, GPDynamicsModel
from pi_pilco.gp.posterior import GPFitError

__all__ = ["FitReport", "GPDynamicsModel", "GPFitError"]
