"""Joint friction, thesis chapter 3: the sliding laws (3.48-3.52), pre-sliding (arctan 3.69, LuGre 3.70),
the joint's friction models and their fit on Stribeck curves."""

from rx90.model.friction.laws import stribeck_decay, viscous_law
from rx90.model.friction.models import (
    BearingFriction, ClassicFriction, GearFriction, JointFriction, arctan_presliding,
    lugre_damping_from_ratio, lugre_step, lugre_torque, model_from_dict, presliding_factor,
    table31_joint_friction)
from rx90.model.friction.fit import (
    ClassicFit, StribeckFit, TemperatureFitResult, WristStribeckFit, fit_temperature, rms_log_error)

__all__ = [
    "stribeck_decay", "viscous_law", "BearingFriction", "ClassicFriction", "GearFriction",
    "JointFriction", "arctan_presliding", "lugre_damping_from_ratio", "lugre_step", "lugre_torque",
    "model_from_dict", "presliding_factor", "table31_joint_friction", "ClassicFit", "StribeckFit",
    "TemperatureFitResult", "WristStribeckFit", "fit_temperature", "rms_log_error"]
