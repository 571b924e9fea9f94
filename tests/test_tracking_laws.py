"""fit-tracking's choice of the closed loop's pre-sliding law (rx90.model.closed_loop.tracking_fit.choose_law)."""

from __future__ import annotations

import numpy as np
import pytest

from rx90.errors import Rx90Error
from rx90.model.closed_loop import simulate
from rx90.model.closed_loop.tracking_fit import TrackingRecord, fit_tracking
from rx90.pipeline.models import robot_from_params

RX90B = "configs/robots/rx90b.yaml"


def _reference(seconds: float = 4.0, rate: float = 250.0):
    """The wrist at rest for 0.5 s, then small slow oscillations: reversals inside pre-sliding and just beyond."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    q0 = np.array([0.0, -0.3, 0.5, 0.0, 0.6, 0.0])
    amplitude = np.array([0.0, 0.0, 0.0, 4e-4, 3e-4, 5e-4])
    frequency = np.array([0.0, 0.0, 0.0, 1.1, 0.9, 1.3])
    s = np.clip(t - 0.5, 0.0, None)[:, None]
    q = q0 + amplitude * (1.0 - np.cos(2 * np.pi * frequency * s))
    qd = amplitude * 2 * np.pi * frequency * np.sin(2 * np.pi * frequency * s) * (t[:, None] > 0.5)
    return t, q, qd


@pytest.fixture(scope="module")
def wrist_logs():
    robot = robot_from_params(RX90B, None)
    t, q_ref, qd_ref = _reference()
    logs = {}
    for law in ("lugre", "masing"):
        truth = robot.with_parameters(robot.parameters)
        truth.fitted_presliding_law = law
        truth.presliding_model_factors = np.full(7, 1.5)
        logs[law] = simulate(robot=truth, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, seed=0).at("q", t)
    return robot, t, q_ref, qd_ref, logs


@pytest.mark.parametrize("law", ["lugre", "masing"])
def test_the_law_that_made_the_log_is_chosen(wrist_logs, law):
    robot, t, q_ref, qd_ref, logs = wrist_logs
    # the two laws' logs differ by far more than the resolver's resolution: there is something to tell apart
    assert np.max(np.abs(logs["lugre"] - logs["masing"])[:, 3:]) > 5e-6
    fit = fit_tracking(robot, TrackingRecord(t, q_ref, qd_ref, logs[law], name=law), choices=[{}], gain_fields=())
    assert fit.presliding_law == law
    costs = {k: cost for k, (_, cost) in fit.law_fits.items()}
    other = "masing" if law == "lugre" else "lugre"
    assert costs[law] < 0.8 * costs[other]
    assert fit.presliding is fit.law_fits[law][0]
    assert fit.summary()["presliding_law"] == law


def test_unknown_laws_are_refused(wrist_logs):
    robot, t, q_ref, qd_ref, logs = wrist_logs
    with pytest.raises(Rx90Error, match="pre-sliding laws must be some of") as caught:
        fit_tracking(robot, TrackingRecord(t, q_ref, qd_ref, logs["lugre"]), choices=[{}], gain_fields=(), laws=["off"])
    assert caught.value.field == "laws"
