"""The cascaded joint controller of the cabinet, thesis 2.3: its settings, the micro-interpolator,
position, feed-forward, velocity and current loops as blocks with named signals."""

from rx90.model.controller.cascade import (
    BUS_WIDTH, N_JOINTS, FEEDFORWARD_MODES, Block, ControllerSettings, first_order_filter_coefficient,
    micro_interpolate, setpoint_tangents)

__all__ = [
    "BUS_WIDTH", "N_JOINTS", "FEEDFORWARD_MODES", "Block", "ControllerSettings",
    "first_order_filter_coefficient", "micro_interpolate", "setpoint_tangents"]
