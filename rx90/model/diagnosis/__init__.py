"""Diagnosis of a model against measurements: residual statistics, the candidate fit and the selector that
names the missing effect."""

from rx90.model.diagnosis.selector import (
    CandidateFit, EffectSelector, SelectedEffect, fit_candidate, noise_floor)

__all__ = [
    "CandidateFit", "EffectSelector", "SelectedEffect", "fit_candidate", "noise_floor"]
