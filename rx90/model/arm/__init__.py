"""The arm, thesis chapters 2 and 4: DH kinematics and closed-form IK, the chain from a config or a URDF,
and the robot (Pinocchio dynamics, drives, spring, the parameter-linear regressor)."""

from rx90.model.arm.kinematics import DHChain, fk, ik, ik_path, pose_error
from rx90.model.arm.chain import dh_chain, transform_matrix
from rx90.model.arm.urdf import arm_from_urdf, urdf_from_config
from rx90.model.arm.robot import LINK_PARAMETER_NAMES, N_JOINTS, Robot, build_arm, gear_matrix, load_robot
from rx90.model.arm.export import urdf_from_robot

__all__ = [
    "DHChain", "fk", "ik", "ik_path", "pose_error", "dh_chain", "transform_matrix", "arm_from_urdf",
    "urdf_from_config", "LINK_PARAMETER_NAMES", "N_JOINTS", "Robot", "build_arm", "gear_matrix",
    "load_robot", "urdf_from_robot"]
