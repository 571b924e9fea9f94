"""Diagnosis of a model against measurements: residual statistics, the candidate fit and the selector that
names the missing effect; the tracking-error diagnosis of seam measurements (closed loop against the path)."""

from rx90.model.diagnosis.selector import (
    CandidateFit, EffectSelector, SelectedEffect, fit_candidate, noise_floor)
from rx90.model.diagnosis.tracking import TrackingResidual, diagnose_tracking_residual, tracking_residual_of

__all__ = [
    "CandidateFit", "EffectSelector", "SelectedEffect", "fit_candidate", "noise_floor",
    "TrackingResidual", "diagnose_tracking_residual", "tracking_residual_of"]
