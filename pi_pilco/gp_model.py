"""Former home of the GP dynamics model, kept as an import path for code written against it:
the model is :mod:`pi_pilco.gp` now."""

from pi_pilco.gp.model import FitReport, GPDynamicsModel
from pi_pilco.gp.posterior import GPFitError
from pi_pilco.gp.posterior import se_kernel as _rbf

__all__ = ["FitReport", "GPDynamicsModel", "GPFitError", "_rbf"]
