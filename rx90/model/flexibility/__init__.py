"""Joint flexibility beyond the thesis's rigid arm: the impact test's fit of the elastic joints and the
static load test's transmission stiffness."""

from rx90.model.flexibility.tap import FlexibilityFit, TapRecord, fit_flexibility, simulate_tap
from rx90.model.flexibility.static_load import (
    CombinedElasticity, StaticLoad, StaticStiffnessFit, combine_with_static, fit_static_stiffness)

__all__ = [
    "FlexibilityFit", "TapRecord", "fit_flexibility", "simulate_tap", "CombinedElasticity",
    "StaticLoad", "StaticStiffnessFit", "combine_with_static", "fit_static_stiffness"]
