"""The closed loop of thesis figs 2.3 and 5.1: controller, drives, friction, spring and arm as blocks wired
in one place (:mod:`.wiring`), integrated by :func:`simulate` (:mod:`.kernels` documents the scheme),
and the loop fitted on tracking errors (:mod:`.tracking_fit`) or run on a logged reference (:mod:`.trajectory`)."""

from rx90.model.closed_loop.blocks import (
    CLOSED_LOOP_LAWS, PRESLIDING_MODELS, check_elasticity, transmission_substeps)
from rx90.model.closed_loop.hooks import (
    ExtraTorque, FrictionChange, SumTorque, TimeSeriesTorque, time_series_value)
from rx90.model.closed_loop.wiring import ClosedLoop, build_closed_loop
from rx90.model.closed_loop.driver import SimulationResult, simulate
from rx90.model.closed_loop.tracking_fit import TrackingFit, TrackingRecord, fit_tracking
from rx90.model.closed_loop.trajectory import (
    TrajectoryPrediction, compare, fit_cabinet, kinematic_lag, position_gain_lag, predict_trajectory)

__all__ = [
    "CLOSED_LOOP_LAWS", "PRESLIDING_MODELS", "check_elasticity", "transmission_substeps", "ExtraTorque",
    "FrictionChange", "SumTorque", "TimeSeriesTorque", "time_series_value", "ClosedLoop",
    "build_closed_loop", "SimulationResult", "simulate", "TrackingFit", "TrackingRecord", "fit_tracking",
    "TrajectoryPrediction", "compare", "fit_cabinet", "kinematic_lag", "position_gain_lag", "predict_trajectory"]
