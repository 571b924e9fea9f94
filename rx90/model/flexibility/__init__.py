"""Joint flexibility beyond the thesis's rigid arm: the impact test's fit of the elastic joints and the
static load test's transmission stiffness, and the link-side encoders' deflection fit."""

from rx90.model.flexibility.tap import FlexibilityFit, TapRecord, fit_flexibility, simulate_tap
from rx90.model.flexibility.static_load import (
    CombinedElasticity, StaticLoad, StaticStiffnessFit, combine_with_static, fit_static_stiffness)
from rx90.model.flexibility.encoders import LinkEncoderFit, fit_link_encoder_stiffness, predict_deflection

__all__ = [
    "FlexibilityFit", "TapRecord", "fit_flexibility", "simulate_tap", "CombinedElasticity",
    "StaticLoad", "StaticStiffnessFit", "combine_with_static", "fit_static_stiffness",
    "LinkEncoderFit", "fit_link_encoder_stiffness", "predict_deflection"]
