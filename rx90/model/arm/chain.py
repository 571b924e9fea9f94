"""The arm's kinematic chain from a DH config (thesis 2.1): config transforms as matrices, the table
(modified, or standard regrouped into modified) as a :class:`rx90.model.arm.kinematics.DHChain`.

One construction serves the robot (:func:`rx90.model.arm.robot.build_arm`) and the URDF writer
(:func:`rx90.model.arm.urdf.urdf_from_config`). Pure numpy and Pinocchio's rpy, no I/O.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rx90.config import RobotConfig, Transform
from rx90.model.arm import kinematics as kin


def transform_matrix(t: Transform) -> np.ndarray:
    """4x4 homogeneous matrix of a config transform (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    out = np.eye(4)
    out[:3, :3] = pin.rpy.rpyToMatrix(*t.rpy)
    out[:3, 3] = t.xyz
    return out


def dh_chain(config: RobotConfig) -> kin.DHChain:
    """The chain of a DH config (modified, or standard regrouped into modified)."""
    k = config.kinematics
    common = dict(
        alpha=np.asarray(k.alpha, float),
        a=np.asarray(k.a, float),
        d=np.asarray(k.d, float),
        theta_offset=np.asarray(k.theta_offset, float),
        T_world_base=transform_matrix(k.base),
        T_flange_tool=transform_matrix(config.tool.T_flange_tool),
        q_min=np.asarray(config.limits.q_min, float),
        q_max=np.asarray(config.limits.q_max, float),
        require_closed_form_ik=False,
    )
    if k.convention == "standard":
        return kin.DHChain.from_standard_dh(**common)
    return kin.DHChain(**common)
