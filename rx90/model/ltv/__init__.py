"""The perturbation method, thesis 5.3: a nominal trajectory, the linear time-varying model around it and its
simulation."""

from rx90.model.ltv.perturbation import (
    LTVModel, LinearisationWarning, NominalTrajectory, linearise_trajectory, simulate_perturbation)

__all__ = [
    "LTVModel", "LinearisationWarning", "NominalTrajectory", "linearise_trajectory",
    "simulate_perturbation"]
