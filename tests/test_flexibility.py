"""Joint flexibility: stiffness rule, static sag, head accelerometer, the impact test and the flexible seam.

Physics, not snapshots: the stiffness rule puts the lowest locked-rotor mode where it is asked
to; the static deflection is the equilibrium the closed loop settles to; the accelerometer reads
the focal point's specific force; an impact test on the virtual robot (an independent plant: its
elasticity effect softens joints 1-3 to ~10 Hz, every transmission has its own 60-110 Hz stiffness)
fitted by ``rx90 fit-flexibility`` finds the joints that ring in the band among all candidates and
gives back the truth's stiffness and modal frequencies (its damping ratios not: an expected failure with
the measured numbers); without the effect this robot's own transmissions (60-110 Hz stretched) ring in
the band only if their pose puts them there (robot 9017: none) and the robot is reported rigid; the flexible seam simulation
excludes the static sag, tends to the rigid one as the joints stiffen, shows the elastic link
error growing with speed where the resolvers do not, and the LTV arm agrees with the nonlinear
one. CLI errors exit 2 with one line naming the file and field.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pinocchio as pin
import pytest
import yaml
from typer.testing import CliRunner

from rx90.artefacts import Provenance, load_json, save_json, save_table
from rx90.cli import app
from rx90.config import load_seam_config
from rx90.errors import Rx90Error
from rx90.model.seam.cartesian import ramped_sine_profile
from rx90.model.closed_loop import simulate
from rx90.model.flexibility.tap import (DAMPING_PRIOR, DAMPING_RATIO_BOUNDS, MAX_MODE_HZ, MIN_RESPONSE_SNR, TapRecord, accelerometer_reading,
                                    fit_flexibility, locked_rotor_frequencies, locked_rotor_start, response_snr)
from rx90.pipeline import measure as measure_stage
from rx90.pipeline.fit_flexibility import run_fit_flexibility
from rx90.pipeline.measurements import load_taps
from rx90.pipeline.measure import run_measure_tap
from rx90.pipeline.simulate import run_one
from rx90.virtual.experiments import TAP_POSES, TapSettings

from conftest import ROOT, RX90B

SEAMS = ROOT / "configs" / "seams"
LINE = SEAMS / "line.yaml"
POSE = np.radians([20.0, 35.0, 80.0, -30.0, 45.0, 60.0])  # a non-trivial pose: arm forward, wrist turned
runner = CliRunner()


# ------------------------------------------------------------------------- stiffness rule, statics


@pytest.mark.parametrize("frequency", [10.0, 17.3])
def test_joint_elasticity_puts_the_lowest_locked_rotor_mode_at_the_frequency(rx90b, frequency):
    """Locked rotors at the candle: lowest sqrt(eig(M_link^-1 K))/2pi = f, k_j ~ M_jj, d_j = 2 zeta sqrt(k_j M_jj)."""
    zeta = 0.03
    k, d = rx90b.joint_elasticity(frequency, [1, 2], zeta)
    modes = locked_rotor_frequencies(rx90b, np.zeros(6), k)
    assert modes.shape == (2,)
    assert modes[0] == pytest.approx(frequency, rel=1e-9)
    assert modes[1] > 2.0 * frequency  # the second (coupled) mode lies well above
    M_link = rx90b.mass_matrix(np.zeros(6)) - rx90b.rotor_inertia()
    assert k[1] / k[2] == pytest.approx(M_link[1, 1] / M_link[2, 2], rel=1e-12)
    assert M_link[1, 1] / M_link[2, 2] > 2.0  # not a trivial equal split
    np.testing.assert_allclose(d[1:3], 2.0 * zeta * np.sqrt(k[1:3] * np.diag(M_link)[1:3]), rtol=1e-12)
    assert np.all(k[[0, 3, 4, 5]] == 0.0) and np.all(d[[0, 3, 4, 5]] == 0.0)
    # the frequency scales as sqrt(k): doubling f quadruples the stiffness
    k2, _ = rx90b.joint_elasticity(2.0 * frequency, [1, 2], zeta)
    np.testing.assert_allclose(k2[1:3], 4.0 * k[1:3], rtol=1e-9)


def test_config_flexibility_is_the_10_hz_rule(rx90b):
    """Robot.flexibility(): the config's joints 2, 3 at 10 Hz with 2 % damping (the rule above)."""
    k, d = rx90b.flexibility()
    k_rule, d_rule = rx90b.joint_elasticity(10.0, [1, 2], 0.02)
    np.testing.assert_allclose(k, k_rule, rtol=1e-12)
    np.testing.assert_allclose(d, d_rule, rtol=1e-12)
    assert locked_rotor_frequencies(rx90b, np.zeros(6), k)[0] == pytest.approx(10.0, rel=1e-9)


def test_static_deflection_balances_gravity_and_spring(rx90b):
    """k_j (theta_j - q_j) = g_j(q) + spring_j(q) on the elastic joints at rest; rigid joints keep q = theta."""
    k, _ = rx90b.flexibility()
    theta = np.stack([POSE, np.radians([-40.0, 10.0, 120.0, 15.0, -60.0, 10.0])])
    q = rx90b.static_deflection(theta, k)
    assert q.shape == (2, 6)
    for th, qs in zip(theta, q):
        held = pin.computeGeneralizedGravity(rx90b.model, rx90b.data, qs) + rx90b.spring_torque(qs)
        np.testing.assert_allclose(k[1:3] * (th - qs)[1:3], held[1:3], rtol=1e-9)
        np.testing.assert_array_equal(qs[[0, 3, 4, 5]], th[[0, 3, 4, 5]])
        assert np.abs(th - qs)[1:3].max() > 1e-4  # a real sag (rad), not an unchanged pose


def _hold_after_move(q_from, q_to):
    """A 250 Hz reference moving q_from -> q_to in about 1.2 s, then held until 2.5 s."""
    t = np.arange(int(2.5 * 250) + 1) / 250.0
    s, sd, _ = ramped_sine_profile(t, length=1.0, speed=1 / 0.8, acceleration_time=0.4, start_time=0.1)
    return t, q_from + np.outer(s, q_to - q_from), np.outer(sd, q_to - q_from)


def test_static_deflection_is_the_closed_loops_rest_state(rx90b):
    """After a move and a hold, the elastic closed loop's link angles at rest are static_deflection(q_ref)."""
    k, d = rx90b.flexibility()
    q_from = POSE + np.radians([0.0, -25.0, 10.0, 0.0, 0.0, 0.0])
    t, q_ref, qd_ref = _hold_after_move(q_from, POSE)
    result = simulate(robot=rx90b, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, joint_stiffness=k, joint_damping=d,
                      quantisation=False)
    assert result.emergency_stop is None
    q_rest = result.q[-1]
    expected = rx90b.static_deflection(POSE, k)[0]
    assert np.abs(POSE - expected)[1:3].max() > 1e-3  # the sag the comparison resolves (rad)
    np.testing.assert_allclose(q_rest[1:3], expected[1:3], rtol=0, atol=1e-6)
    # and exactly the equilibrium behind the motors where they stand
    np.testing.assert_allclose(q_rest, rx90b.static_deflection(result["q_motor"][-1], k)[0], rtol=0, atol=1e-7)
    assert np.abs(result["qd"][-1]).max() < 1e-4  # at rest


# ------------------------------------------------------------------------------------ accelerometer


def test_accelerometer_reads_gravity_at_rest(rx90b):
    """At rest the head accelerometer reads the specific force R^T (0, 0, 9.81) in tool axes."""
    for q in (np.zeros(6), POSE):
        R = rx90b.fk(q)[:3, :3]
        reading = accelerometer_reading(rx90b, q, np.zeros(6), np.zeros(6))
        assert reading.shape == (1, 3)
        np.testing.assert_allclose(reading[0], R.T @ np.array([0.0, 0.0, 9.81]), atol=1e-12)
    assert np.abs(R.T @ np.array([0.0, 0.0, 9.81]) - [0.0, 0.0, 9.81]).max() > 1.0  # a rotated tool


def test_accelerometer_is_the_second_derivative_of_the_focal_point(rx90b):
    """Moving: reading - R^T g_up = R^T d²p/dt² of the focal point fk(q(t)) (incl. J̇q̇), central differences."""
    A = np.radians([3.0, -2.0, 4.0, 5.0, -3.0, 6.0])
    w = 2.0 * np.pi * 1.3

    def q_of(t):
        return POSE + np.outer(np.sin(w * t), A)

    t = np.array([0.1, 0.3, 0.55, 0.8])
    q, qd, qdd = q_of(t), np.outer(w * np.cos(w * t), A), np.outer(-w**2 * np.sin(w * t), A)
    reading = accelerometer_reading(rx90b, q, qd, qdd)
    h = 1e-3
    p = lambda x: rx90b.fk(q_of(x))[:, :3, 3]  # noqa: E731
    a_fd = (p(t + h) - 2.0 * p(t) + p(t - h)) / h**2
    R = rx90b.fk(q)[:, :3, :3]
    motion = reading - np.einsum("nji,j->ni", R, [0.0, 0.0, 9.81])
    expected = np.einsum("nji,nj->ni", R, a_fd)
    scale = np.abs(expected).max()
    assert scale > 1.0
    assert np.abs(motion - expected).max() < 1e-4 * scale
    # the velocity product J̇ q̇ matters at this size: J q̈ alone is off by far more than the tolerance
    Jqdd = np.stack([rx90b.jacobian(qk)[:3] @ ak for qk, ak in zip(q, qdd)])
    assert np.abs(np.einsum("nji,nj->ni", R, Jqdd) - expected).max() > 1e-2 * scale


# ------------------------------------------------------------------------ impact test and the fit


def test_a_tap_that_excites_no_mode_is_told_from_one_that_rings():
    """Sensor noise alone reads about 1x the noise; a 10 Hz ring 30x the in-band noise reads far above the threshold."""
    rate, noise_std = 2000.0, 0.01
    t = np.arange(int(1.8 * rate)) / rate
    force = np.where(np.abs(t - 0.2) < 0.002, 150.0 * np.cos(np.pi * (t - 0.2) / 0.004), 0.0)
    rng = np.random.default_rng(7)
    quiet = np.column_stack([rng.normal(0.0, noise_std, t.size) for _ in range(3)]) + [0.0, 0.0, 9.81]
    band_noise = noise_std * math.sqrt((40.0 - 2.0) / 1000.0)
    ring = np.where(t >= 0.2, 30.0 * band_noise * math.sqrt(2.0) * np.exp(-(t - 0.2)) * np.sin(2 * np.pi * 10.0 * (t - 0.2)), 0.0)
    x = np.array([1.0, 0.0, 0.0])
    silent = response_snr(TapRecord(t, force, quiet, x, np.zeros(6)))
    ringing = response_snr(TapRecord(t, force, quiet + np.outer(ring, x), x, np.zeros(6)))
    assert 0.6 < silent < 1.6
    assert 15.0 < ringing < 25.0  # 30x the noise times the decaying ring's rms over the 1 s window, 0.66
    assert ringing > 2 * MIN_RESPONSE_SNR
    # the gravity reading along another axis does not count as a response
    assert response_snr(TapRecord(t, force, quiet, np.array([0.0, 0.0, 1.0]), np.zeros(6))) < 1.6


@pytest.fixture(scope="module")
def elastic_tap(tmp_path_factory):
    """A quick impact test on the virtual robot with 10 Hz elastic joints, and its fit (priors model)."""
    tmp = tmp_path_factory.mktemp("tap")
    measured = run_measure_tap(robot=RX90B, out=tmp / "measure", effects={"elasticity": 10.0}, seed=1, quick=True)
    fit = run_fit_flexibility(data=measured.measurement_path, robot_path=RX90B, out=tmp / "fit", params=None)
    return tmp, measured, fit


def _truth_robot(rx90b, truth):
    return rx90b.with_parameters(np.array([truth["parameters"][n] for n in rx90b.parameter_names]))


def _truth_stiffness(truth) -> np.ndarray:
    """The plant's transmission stiffness: the elasticity effect's (joints 1-3 soft) or this robot's own."""
    details = truth["effect_details"].get("elasticity")
    return np.asarray(details["stiffness_Nm_per_rad"] if details else truth["this_robot"]["transmission_stiffness_Nm_per_rad"])


def _in_band_joints(truth_robot, k_true, band_hz=40.0):
    """Candidate joints (1-4) whose own locked-rotor mode at the tap pose lies in the band: what the test can see."""
    M = np.diag(truth_robot.mass_matrix(np.asarray(TAP_POSES[1])) - truth_robot.rotor_inertia())
    modes = np.sqrt(k_true / M) / (2.0 * math.pi)
    return [j + 1 for j in range(4) if modes[j] <= band_hz]


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_tap_fit_recovers_the_truth_stiffness(elastic_tap, rx90b):
    """Output-error fit of the elastic truth (joints 1-3 soft; this robot's own transmissions, joint 4's
    included, ring above the band at the tap pose): the fit finds the joints the truth puts in the
    band among all candidates, their stiffness within the priors' inertia error, closer than the
    locked-rotor start; a joint above the band is still fitted (``fitted_stiffness``) but left rigid."""
    _, measured, fit = elastic_tap
    s = fit.summary
    truth = load_json(measured.truth_path)
    k_true = _truth_stiffness(truth)
    k_fit = np.asarray(s["stiffness_Nm_per_rad"])
    k_start = np.asarray(s["start_stiffness_Nm_per_rad"])
    assert s["candidates"] == [1, 2, 3, 4] and s["model"] == "config priors"
    expected = _in_band_joints(_truth_robot(rx90b, truth), k_true)
    assert 1 in expected and expected[:3] == [1, 2, 3]  # the truth: joint 1 soft too, which the config prior does not name
    assert s["joints"] == expected, (s["joints"], expected)
    assert np.all(k_fit[[4, 5]] == 0.0)
    j = np.asarray(expected) - 1
    error, start_error = np.log(k_fit[j] / k_true[j]), np.log(k_start[j] / k_true[j])
    # robot 9017 (joint 4's transmission at 95 Hz stretched, 46 Hz at the tap pose: above the band, so
    # expected = [1, 2, 3]): measured -8.1 %, +2.1 %, -3.0 % from a start of -17 %, +30 %, -31 %; the
    # priors' inertia is 5-20 % off (the old near-prior robot: -5.7 %, -8.2 %, -8.4 %, -2.7 % on 1-4)
    assert np.all(np.abs(error) < 0.2), (k_fit, k_true)
    assert np.sum(error**2) < 0.5 * np.sum(start_error**2), (k_fit, k_start, k_true)
    assert np.all(np.asarray(s["stiffness_std_Nm_per_rad"])[j] < 0.02 * k_fit[j])
    # the candidates above the band are fitted too and left rigid: joint 4's own transmission, 46 Hz at the
    # tap pose, measured -3.5 % (14650 vs 15184 N m/rad) through the low-passed response below its mode
    above = [c - 1 for c in s["candidates"] if c not in expected]
    assert above, "the robot's own stiff transmissions give the band nothing to find: the check below is void"
    k_fitted = np.asarray(s["fitted_stiffness_Nm_per_rad"])
    assert np.all(np.asarray(s["candidate_mode_hz"], float)[above] > MAX_MODE_HZ)
    if 3 in above:
        assert k_fitted[3] == pytest.approx(k_true[3], rel=0.15)
    assert np.all(np.asarray(s["damping_ratio"])[[4, 5]] == 0.0)
    zeta_fit = np.asarray(s["damping_ratio"])[j]
    assert np.all((DAMPING_RATIO_BOUNDS[0] <= zeta_fit) & (zeta_fit <= DAMPING_RATIO_BOUNDS[1]))
    np.testing.assert_allclose(np.asarray(s["damping_Nm_s_per_rad"])[j],
                               2.0 * zeta_fit * np.sqrt(k_fit[j] * np.diag(
                                   rx90b.mass_matrix(np.zeros(6)) - rx90b.rotor_inertia())[j]), rtol=1e-9)
    assert s["frequency_hz_candle"] == pytest.approx(10.0, rel=0.03)  # measured 9.95 Hz
    assert not s["rigid_within_band"]
    # the residual: well below the start's (measured 0.070 vs 0.141 m/s², margin 18 %) and below a
    # quarter of the signal (0.302: 23 %, margin 8 %). Not the old robot's 10 %: the priors' closed loop is
    # not this robot's (cabinet tuned on the arm, kv x0.8-1.5, friction x0.6-1.8); with the truth's
    # inertia and cabinet in the model the residual is still 0.060 (20 %): the rest is friction
    assert s["rms_residual_m_s2"] < 0.6 * s["rms_start_residual_m_s2"]
    assert s["rms_residual_m_s2"] < 0.25 * s["rms_signal_m_s2"]


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
@pytest.mark.xfail(strict=True, reason=(
    "the fitted damping ratios absorb the priors' closed-loop mismatch on robot 9017 (its cabinet tuned on "
    "the arm, its GMS friction x0.6-1.8): measured x0.98, x0.46, x0.29 of the truth's 4.2, 2.4, 5.2 % on "
    "joints 1-3 with the config priors, x0.32, x0.72, x1.17 with the truth's inertia and cabinet in the "
    "model; the output error does not separate the transmission's damping from the servo's and the "
    "rotors' pre-sliding friction"))
def test_tap_fit_recovers_the_truth_damping_ratios(elastic_tap):
    """Per-joint damping ratios of the elastic truth's joints (the elasticity effect's 2-6 %) within x0.5-2."""
    _, measured, fit = elastic_tap
    s = fit.summary
    truth = load_json(measured.truth_path)
    j = np.asarray(s["joints"]) - 1
    assert list(j) == [0, 1, 2]
    zeta_true = np.asarray(truth["effect_details"]["elasticity"]["damping_ratios"])[j]
    zeta_fit = np.asarray(s["damping_ratio"])[j]
    assert np.all((0.5 * zeta_true < zeta_fit) & (zeta_fit < 2.0 * zeta_true)), (zeta_fit, zeta_true)


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_tap_fit_reproduces_the_truths_modes_at_the_struck_pose(elastic_tap, rx90b):
    """The fitted model's locked-rotor modes at the tap pose equal the truth robot's in the band (joints 1-4
    elastic in the truth, the fit's in-band joints in the model); FRF peaks agree."""
    _, measured, fit = elastic_tap
    s = fit.summary
    truth = load_json(measured.truth_path)
    k_true = _truth_stiffness(truth).copy()
    k_true[4:] = 0.0  # the coupled wrist's modes (66-93 Hz here) lie above the band
    pose = np.asarray(TAP_POSES[1])
    f_true_all = locked_rotor_frequencies(_truth_robot(rx90b, truth), pose, k_true)
    f_true = f_true_all[f_true_all <= MAX_MODE_HZ]  # the modes the band shows (robot 9017: joint 4's at 50.7 Hz is not)
    f_fit = locked_rotor_frequencies(rx90b, pose, np.asarray(s["stiffness_Nm_per_rad"]))
    f_start = locked_rotor_frequencies(rx90b, pose, np.asarray(s["start_stiffness_Nm_per_rad"]))
    assert f_true.size == len(_in_band_joints(_truth_robot(rx90b, truth), _truth_stiffness(truth))) >= 3
    assert f_fit.shape == f_true.shape
    # measured 13.96 vs 14.02, 21.80 vs 22.06, 24.27 vs 24.75 Hz (the truth's with joint 4 elastic: the
    # model's joint 4 rigid costs under 2 %)
    np.testing.assert_allclose(f_fit, f_true, rtol=0.04)
    assert abs(f_start[0] - f_true[0]) > 2.0 * abs(f_fit[0] - f_true[0])  # the start (13.43 Hz) was further
    assert len(s["taps"]) == 2
    bin_hz = 1.0 / 1.8  # the quick record's frequency resolution (pre 0.2 s + record 1.6 s)
    for tap in s["taps"]:
        assert abs(tap["measured_peak_hz"] - tap["model_peak_hz"]) < 1.01 * bin_hz  # measured 0.56, 0 Hz
        # the ringing is a transmission mode (measured 13.33 and 23.88 Hz): within 6 % below a locked-rotor
        # one, 4.9 % and 3.5 % on robot 9017 (its cabinet's velocity loop does not hold the rotors still;
        # one bin is 4 % at 14 Hz; the old near-prior robot: within 3 %)
        ratio = tap["measured_peak_hz"] / f_true
        assert np.any((ratio > 0.94) & (ratio < 1.0 + bin_hz / f_true)), ratio
    assert {p.name for p in fit.figures} == {"flexibility_frf.png", "flexibility_taps.png"}
    assert all(p.exists() for p in fit.figures)


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_the_coupled_joints_2_and_3_are_both_found_on_the_demos_impact_test(tmp_path, monkeypatch, rx90b):
    """The demo's impact test (both poses, struck along x, y and z; shorter records) of the virtual
    robot with its drawn soft joints 1-3 (seed 6, lowest mode 12.2 Hz): joints 2 and 3 are rung by
    the same blows. The locked-rotor start with one shared damping ratio and no servo compliance
    pushed joint 2's mode to its bound (320 Hz, "not excited") and let joint 3 absorb both modes
    (then the output-error fit never saw joint 2); with the rigid closed loop's compliance in series
    and a ratio per candidate every candidate the truth puts in the band lands there near the truth's
    stiffness (on robot 9017 joints 1-3; joint 4's own transmission, 95 Hz stretched, lands above it),
    and the output-error fit keeps them."""
    monkeypatch.setattr(measure_stage, "TapSettings", _ShortDemoTaps)
    measured = run_measure_tap(robot=RX90B, out=tmp_path / "measure", effects="elasticity", seed=6, quick=True)
    truth = load_json(measured.truth_path)
    k_true = _truth_stiffness(truth)
    assert truth["effect_details"]["elasticity"]["joints"] == [1, 2, 3]
    taps = load_taps(measured.measurement_path, rx90b)
    assert len(taps) == 6
    usable = [response_snr(tap, rx90b.fk(tap.q_pose)[:3, :3]) >= MIN_RESPONSE_SNR for tap in taps]
    assert usable == [True, False, False, True, True, True]  # at the candle only the x blow turns a joint
    start = locked_rotor_start(rx90b, taps, [0, 1, 2, 3], usable)
    expected = _in_band_joints(_truth_robot(rx90b, truth), k_true)
    j = np.asarray(expected) - 1
    assert start.candidates == [0, 1, 2, 3]
    assert np.all(start.observed), start.observed
    assert expected[:3] == [1, 2, 3]
    # the start puts the truth's in-band joints in the band and the others above it (robot 9017's joint 4,
    # 95 Hz stretched: measured 51 Hz; joints 1-3 at 26.9, 12.7, 19.5 Hz)
    assert [c + 1 for c in start.candidates if start.mode_hz[c] <= MAX_MODE_HZ] == expected, start.mode_hz
    # measured x0.78, 0.80, 0.88 (joint 4 x1.11) with the config priors' inertia (the servo's share is the
    # rigid loop's, an approximation): the output-error fit takes it from there; the old start had joint 2
    # at 320 Hz (x480, "not excited") and joint 3 at x0.23, with a shared ratio of 0.35
    np.testing.assert_allclose(start.stiffness[j], k_true[j], rtol=0.35)
    assert start.damping_ratio.shape == (4,)
    # the output-error fit from there keeps joint 2 (a short window and four trust-region steps, 37
    # closed-loop evaluations, keep the test quick; the full fit moves the stiffness by < 1 %)
    # with a second start (the stage's: the static load test's stiffness) the output-error fit runs from it
    # as well and the lower cost is kept: from joint 3 at a third of its stiffness (the basin fleet robots
    # 38730 and 44289's modal starts fell into) it ends worse, and the modal start's solution stands
    bad = np.where(np.arange(6) < 4, k_true, 0.0)
    bad[2] /= 3.0
    fit = fit_flexibility(rx90b, taps, window_s=0.6, max_evaluations=4, extra_start=bad)
    assert fit.start_used == "modal"
    assert fit.joints == expected and fit.unobserved == []
    # measured x0.90, 0.96, 1.00 (the priors' inertia is 5-20 % off); the old fit: joints 1, 3, 4, k3 x0.63
    np.testing.assert_allclose(fit.stiffness[j], k_true[j], rtol=0.2)
    if 4 not in expected:  # fitted above the band and left rigid: measured x0.92 at 46.7 Hz
        assert fit.fitted_stiffness[3] == pytest.approx(k_true[3], rel=0.15) and fit.mode_hz[3] > MAX_MODE_HZ
    assert np.all((DAMPING_RATIO_BOUNDS[0] <= fit.damping_ratio[j]) & (fit.damping_ratio[j] <= DAMPING_RATIO_BOUNDS[1]))
    # the candle's lowest locked-rotor mode: measured 11.94 Hz against the truth's 12.19 Hz (the old fit: 17.1 Hz)
    assert fit.frequency_hz == pytest.approx(truth["effect_details"]["elasticity"]["lowest_locked_rotor_hz"], rel=0.05)
    # with a second start (the stage's: the static load test's stiffness) the output-error fit runs from it
    # as well and the lower cost is kept: from joint 3 at a third of its stiffness (the basin fleet robots
    # 38730 and 44289's modal starts fell into) it ends worse, and the modal start's solution stands
    bad = np.where(np.arange(6) < 4, k_true, 0.0)
    bad[2] /= 3.0
    fit = fit_flexibility(rx90b, taps, window_s=0.6, max_evaluations=4, extra_start=bad)
    assert fit.start_used == "modal"
    assert fit.joints == expected and fit.unobserved == []

class _ShortDemoTaps(TapSettings):
    """The demo's impact test (both poses, x, y, z) with the quick records' length, as ``quick``."""

    def quick(self) -> TapSettings:
        return replace(self, record_s=1.6)


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_rigid_virtual_robot_is_reported_rigid_within_the_band(tmp_path, rx90b):
    """No hidden elasticity: this robot's own transmissions (60-110 Hz stretched) are what the fit finds in
    the band, if any: on robot 9017 none (joint 4's locked-rotor mode at the tap pose 46 Hz, joints 1-3's
    72-149 Hz; the closed loop's FRF peaks at 31 and 36 Hz, the servo not holding the wrist's rotor still),
    so it is reported rigid; joint 4's, the softest, is still fitted below its mode; the truth's
    lowest locked-rotor mode at the candle (48 Hz) lies above the band, the fit's extrapolated one
    (35 Hz, from joint 2 fitted at x0.31 above the band) is not asserted."""
    measured = run_measure_tap(robot=RX90B, out=tmp_path / "measure", seed=1, quick=True)
    s = run_fit_flexibility(data=measured.measurement_path, robot_path=RX90B, out=tmp_path / "fit").summary
    truth = load_json(measured.truth_path)
    k_true = _truth_stiffness(truth)
    truth_robot = _truth_robot(rx90b, truth)
    expected = _in_band_joints(truth_robot, k_true)
    assert s["joints"] == expected, (s["joints"], expected)
    j = np.asarray(expected, int) - 1
    np.testing.assert_allclose(np.asarray(s["stiffness_Nm_per_rad"])[j], k_true[j], rtol=0.1)
    assert np.all(np.delete(np.asarray(s["stiffness_Nm_per_rad"]), j) == 0.0)
    # joint 4's transmission above the band: measured 14180 vs 15184 N m/rad (-6.6 %) through the
    # low-passed response below its mode (the old robot's 60 Hz joint 4 rang in the band: -3.6 %)
    if 4 not in expected:
        assert np.asarray(s["fitted_stiffness_Nm_per_rad"])[3] == pytest.approx(k_true[3], rel=0.15)
    assert s["rigid_within_band"] is True  # before: False, from the extrapolated 34.8 Hz candle mode
    k4 = k_true.copy()
    k4[4:] = 0.0
    assert locked_rotor_frequencies(truth_robot, np.zeros(6), k4)[0] > s["band_hz"][1]  # the truth at the candle


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_fit_flexibility_cli_reports_the_stored_fit(elastic_tap):
    """rx90 fit-flexibility on an up-to-date result prints the stiffness per joint without refitting."""
    tmp, measured, fit = elastic_tap
    result = runner.invoke(app, ["fit-flexibility", "--data", str(measured.measurement_path), "--robot", str(RX90B),
                                 "--out", str(tmp / "fit")])
    assert result.exit_code == 0, result.output
    assert "up to date" in result.stdout, result.stdout
    k = fit.summary["stiffness_Nm_per_rad"]
    assert all(f"joint {j}: k = {k[j - 1]:.4g}" in result.stdout for j in (1, 2, 3)), result.stdout
    assert f"{fit.summary['frequency_hz_candle']:.2f} Hz" in result.stdout


# ------------------------------------------------------------------------------- flexible seams


@pytest.fixture(scope="module")
def line():
    return load_seam_config(LINE)


@pytest.fixture(scope="module")
def seam_runs(rx90b, line):
    """The line seam at 100 and 500 mm/s, rigid and with the config's elastic joints (k, d); the taught view
    (the dynamic part of the path error: the static sag's variation along the seam left out)."""
    k, d = rx90b.flexibility()
    runs = {}
    for speed in (0.1, 0.5):
        runs["rigid", speed] = run_one(rx90b, line, speed=speed, taught=True)
        runs["flexible", speed] = run_one(rx90b, line, speed=speed, flexibility=(k, d), taught=True)
    return runs


def _window(table, lo=0.30, hi=0.55):
    return ((table["distance"] >= lo) & (table["distance"] <= hi)).to_numpy()


def _max_yz(table, rows, prefix="error_"):
    return float(np.maximum(np.abs(table[f"{prefix}y"].to_numpy()[rows]), np.abs(table[f"{prefix}z"].to_numpy()[rows])).max())


def test_flexible_seam_excludes_the_static_sag_at_rest(seam_runs, rx90b):
    """At rest before the motion the link-side path error is ~0 though the arm sags by over 0.5 mm."""
    run = seam_runs["flexible", 0.5]
    s, table = run.summary, run.table
    assert s["flexible"] is True and s["method"] == "nonlinear"
    np.testing.assert_allclose(s["joint_stiffness_Nm_per_rad"], rx90b.flexibility()[0])
    assert s["static_sag"]["max_abs_z_mm"] > 0.5  # measured 1.28 mm
    assert {"resolver_error_y", "resolver_error_z", "q_motor1", "q_motor6"} <= set(table.columns)
    rest = (table["t"] < 0.5).to_numpy()
    assert table["distance"].to_numpy()[rest].max() == 0.0  # the motion starts at 1 s
    assert _max_yz(table, rest) < 2e-6  # measured 0.14 µm
    # the sag is really there at those rows: link focal point against the motors'
    q_link = table[[f"q{j}" for j in range(1, 7)]].to_numpy()[rest]
    q_motor = table[[f"q_motor{j}" for j in range(1, 7)]].to_numpy()[rest]
    sag = np.linalg.norm(rx90b.fk(q_link)[:, :3, 3] - rx90b.fk(q_motor)[:, :3, 3], axis=1)
    assert sag.min() > 0.5e-3


def test_stiff_joints_tend_to_the_rigid_path_error(seam_runs, rx90b, line):
    """The elastic path error departs from the rigid one as 1/k: x10 stiffness -> /10; x50 -> within 3 µm.

    (x50 stiffness: the locked-rotor mode at 70 Hz, the stiffest the 4 kHz step takes without
    substeps, see the next test; damping scaled by sqrt of the stiffness factor keeps zeta.)
    """
    k, d = rx90b.flexibility()
    rigid = seam_runs["rigid", 0.5].table

    def gap(table):
        assert len(table) == len(rigid)  # ran to the end (no emergency stop)
        return max(np.abs(table[f"error_{a}"] - rigid[f"error_{a}"]).max() for a in "yz")

    gaps = {1: gap(seam_runs["flexible", 0.5].table)}
    for factor in (10, 50):
        run = run_one(rx90b, line, speed=0.5, flexibility=(k * factor, d * math.sqrt(factor)), taught=True)
        assert run.summary["emergency_stop"] is None
        gaps[factor] = gap(run.table)
    assert gaps[1] > 20e-6  # measured 45 µm: elasticity is visible at all
    assert 0.05 < gaps[10] / gaps[1] < 0.2  # measured 0.10 (~1/k)
    assert gaps[50] < 3e-6  # about 1 µm of elasticity over the resolvers' 1.8 µm quantisation floor


def test_a_transmission_too_stiff_for_the_step_is_refused_before_simulating(rx90b, line):
    """x300 stiffness puts the rotor-spring mode at omega h = 0.9 (unstable, it e-stopped): a clear error instead."""
    from rx90.model.closed_loop import transmission_substeps

    k, d = rx90b.flexibility()
    with pytest.raises(Rx90Error, match=r"joint 2's transmission is too stiff.*substeps >= 2"):
        run_one(rx90b, line, speed=0.5, flexibility=(k * 300, d * math.sqrt(300)))
    assert transmission_substeps(rx90b, k, np.zeros(6)) == 1
    assert transmission_substeps(rx90b, k * 300, np.zeros(6)) == 2


def test_elastic_link_error_grows_with_speed_where_the_resolvers_do_not(seam_runs):
    """Joint 2/3/5 reversal (300-550 mm): the link error grows 100 -> 500 mm/s, the resolver side stays rigid-like."""
    err = {}
    for speed in (0.1, 0.5):
        flexible, rigid = seam_runs["flexible", speed].table, seam_runs["rigid", speed].table
        assert np.array_equal(flexible["t"].to_numpy(), rigid["t"].to_numpy())
        w = _window(flexible)
        assert w.sum() > 100
        err[speed] = _max_yz(flexible, w)
        # what the motor-side log shows follows the rigid model
        for a in "yz":
            assert np.abs(flexible[f"resolver_error_{a}"] - rigid[f"error_{a}"]).max() < 10e-6
        err["excess", speed] = max(np.abs(flexible[f"error_{a}"].to_numpy()[w] - rigid[f"error_{a}"].to_numpy()[w]).max()
                                   for a in "yz")
    # measured: 0.036 -> 0.056 mm; link minus rigid 4.4 -> 28 µm
    assert err[0.5] > 1.3 * err[0.1] and err[0.5] - err[0.1] > 10e-6
    assert err["excess", 0.5] > 15e-6 and err["excess", 0.5] > 3.0 * err["excess", 0.1]
    assert seam_runs["rigid", 0.5].summary["flexible"] is False
    assert "resolver_error_y" not in seam_runs["rigid", 0.5].table


def test_ltv_flexible_seam_agrees_with_the_nonlinear_one(rx90b, line):
    """The perturbation method with elastic joints: path error within 1 µm of the nonlinear arm's at 300 mm/s."""
    flexibility = rx90b.flexibility()
    nonlinear = run_one(rx90b, line, speed=0.3, flexibility=flexibility)
    ltv = run_one(rx90b, line, speed=0.3, method="ltv", flexibility=flexibility)
    assert ltv.summary["method"] == "ltv" and ltv.summary["flexible"] is True
    assert "linearisation_warnings" not in ltv.summary
    a, b = nonlinear.table, ltv.table
    assert len(a) == len(b)
    assert max(np.abs(a[f"error_{x}"] - a[f"error_{x}"].mean()).max() for x in "yz") > 20e-6  # something to agree on
    for x in "xyz":
        assert np.abs(a[f"error_{x}"] - b[f"error_{x}"]).max() < 1e-6, x  # measured 0.12 µm
    for x in "yz":
        assert np.abs(a[f"resolver_error_{x}"] - b[f"resolver_error_{x}"]).max() < 1e-6, x


# ------------------------------------------------------------------------------------------ CLI


def test_simulate_flexible_without_a_flexibility_section_exits_2(tmp_path):
    """--flexible on a robot config without 'flexibility': exit 2 naming the file and the section, nothing written."""
    data = yaml.safe_load(RX90B.read_text())
    assert "flexibility" in data
    data.pop("flexibility")
    robot = tmp_path / "rx90b_rigid.yaml"
    robot.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "o"
    result = runner.invoke(app, ["simulate", "--seam", str(LINE), "--flexible", "--robot", str(robot), "--out", str(out)])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "rx90b_rigid.yaml" in lines[0] and "flexibility" in lines[0], result.stderr
    assert not out.exists() or not any(out.iterdir())


def test_fit_flexibility_refuses_a_measurement_that_is_not_a_tap_test(tmp_path, rx90b):
    """A seam measurement/1 given to fit-flexibility: exit 2 naming the file and 'experiment'."""
    n = 50
    t = np.arange(n) / 250.0
    frame = {"t": t}
    frame.update({f"q{j}": np.full(n, 0.1 * j) for j in range(1, 7)})
    frame.update({f"tau{j}": np.zeros(n) for j in range(1, 7)})
    path = tmp_path / "seam_line.parquet"
    save_table(path, pd.DataFrame(frame), Provenance.new("measurement/1", "test", {}, extra={
        "experiment": "seam", "robot": rx90b.name, "sample_rate_hz": 250.0}))
    out = tmp_path / "o"
    result = runner.invoke(app, ["fit-flexibility", "--data", str(path), "--robot", str(RX90B), "--out", str(out)])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "seam_line.parquet" in lines[0] and "experiment" in lines[0], result.stderr
    assert "'seam'" in lines[0]
    assert not (out / "flexibility.json").exists()


@pytest.mark.parametrize("kind", ["other schema", "no provenance", "negative stiffness"])
def test_simulate_refuses_a_file_that_is_not_flexibility_1(tmp_path, kind):
    """--flexibility needs a valid flexibility/1 (6 stiffnesses and dampings >= 0): else exit 2, one line."""
    path = tmp_path / "flex.json"
    good = {"stiffness_Nm_per_rad": [0, 1e5, 2e4, 0, 0, 0], "damping_Nm_s_per_rad": [0, 50, 10, 0, 0, 0]}
    if kind == "other schema":
        save_json(path, good, Provenance.new("simulation/1", "test", {}))
    elif kind == "no provenance":
        path.write_text(json.dumps(good))
    else:
        save_json(path, {**good, "stiffness_Nm_per_rad": [0, -1e5, 2e4, 0, 0, 0]}, Provenance.new("flexibility/1", "test", {}))
    out = tmp_path / "o"
    result = runner.invoke(app, ["simulate", "--seam", str(LINE), "--flexibility", str(path), "--out", str(out)])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "flex.json" in lines[0], result.stderr
    expected = {"other schema": "flexibility/1", "no provenance": "rx90.schema", "negative stiffness": "stiffness_Nm_per_rad"}
    assert expected[kind] in lines[0], lines[0]
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_simulate_with_the_identified_flexibility(elastic_tap, tmp_path):
    """rx90 simulate --flexibility flexibility.json runs the seam with the fitted stiffness (link side, sag apart)."""
    _, _, fit = elastic_tap
    data = yaml.safe_load(LINE.read_text())
    data["points"][1] = ["0 mm", "300 mm", "0 mm"]
    data["profile"] = {"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"}
    seam = tmp_path / "line.yaml"
    seam.write_text(yaml.safe_dump(data))
    result = runner.invoke(app, ["simulate", "--seam", str(seam), "--robot", str(RX90B), "--flexibility", str(fit.path),
                                 "--out", str(tmp_path / "o"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["flexible"] is True
    np.testing.assert_allclose(summary["joint_stiffness_Nm_per_rad"], fit.summary["stiffness_Nm_per_rad"])
    assert "identified" in summary["model"] and summary["static_sag"]["max_abs_z_mm"] > 0.5


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_fitted_flexibility_predicts_the_corner_of_an_elastic_robot(elastic_tap, tmp_path, rx90b):
    """Arc corner welded by the elastic virtual robot: its true focal point (the tracker, the verdict's view)
    is predicted with the fit far better than rigid, and as well as with the truth's own flexibility.

    The soft joints sag and ring: the rigid priors miss the true corner by 1.7 mm lateral, 0.9 mm
    vertical; the fitted flexibility by 0.64 and 0.47 mm, the truth's (same priors model) by 0.68 and
    0.47 mm: what is left is the priors' (inertia, cabinet, friction, kinematics), not elasticity. The
    resolver-logged view does not tell on this robot (the old near-prior robot's premise: rigid 0.11 mm,
    flexible 0.03 mm vertical): the rigid priors miss it by 0.064 mm vertical, the fit by 0.066, the
    truth's flexibility by 0.071 (the drawn cabinet's and friction's share of the motor-side error).
    """
    from rx90.pipeline.measure import run_measure_seam
    from rx90.pipeline.simulate import run_simulate

    _, tap, fit = elastic_tap
    truth = load_json(tap.truth_path)
    k_true = _truth_stiffness(truth).copy()
    d_true = np.asarray(truth["effect_details"]["elasticity"]["damping_Nms_per_rad"]).copy()
    k_true[4:], d_true[4:] = 0.0, 0.0  # the model cannot make the coupled wrist elastic alone
    truth_flexibility = tmp_path / "truth_flexibility.json"
    save_json(truth_flexibility, {"stiffness_Nm_per_rad": k_true.tolist(), "damping_Nm_s_per_rad": d_true.tolist()},
              Provenance.new("flexibility/1", "test", {}))
    seam = SEAMS / "corner_follow.yaml"
    measured = run_measure_seam(robot=RX90B, seam=seam, out=tmp_path / "measure", effects={"elasticity": 10.0}, seed=4)
    true, logged = {}, {}
    for name, flexibility in (("rigid", None), ("flexible", fit.path), ("truth", truth_flexibility)):
        result = run_simulate(seam_path_file=seam, robot_path=RX90B, out=tmp_path / name, compare=measured.measurement_path,
                              flexibility=flexibility)
        comparison = result.runs[0].summary["comparison"]
        true[name], logged[name] = np.asarray(comparison["true_max_abs_difference_mm"]), comparison["max_abs_difference_mm"]
    assert np.all(true["rigid"] > 0.6)  # measured 1.72, 0.91 mm: the elastic robot's corner is not the rigid one's
    assert true["flexible"][0] < 0.5 * true["rigid"][0]  # measured 0.64 mm (x0.37)
    assert true["flexible"][1] < 0.65 * true["rigid"][1]  # measured 0.47 mm (x0.51)
    # as good as the truth's own flexibility: measured 0.044 and 0.006 mm apart, of the 1.1 and 0.44 mm the
    # elasticity moves the rigid prediction by
    assert np.all(np.abs(true["flexible"] - true["truth"]) < 0.1), (true["flexible"], true["truth"])
    assert logged["rigid"][1] < 0.1 and logged["flexible"][1] < 0.1  # measured 0.064, 0.066 mm (see above)


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_joint_4s_stiff_transmission_above_the_band_is_left_rigid_at_a_small_cost(elastic_tap, rx90b):
    """Joint 4's own transmission carries the head; on robot 9017 it is stiff (95 Hz stretched, 46 Hz with the
    wrist bent at the tap pose: above the band), so the fit leaves it rigid and keeps its fitted stiffness
    apart. On the arc corner at 500 mm/s the link-side path error with the fitted joints 1-3 is within a
    few µm of the same model given the truth's stiffness and damping (joint 4's compliance included),
    against 89 µm for the rigid model; joint 4's fitted stiffness added closes part of that gap.
    (The old robot's joint 4 at 60 Hz rang in the band and dropping it cost 21 µm.)"""
    _, measured, fit = elastic_tap
    truth = load_json(measured.truth_path)
    k_true = _truth_stiffness(truth).copy()
    d_true = np.asarray(truth["effect_details"]["elasticity"]["damping_Nms_per_rad"]).copy()
    k_true[4:], d_true[4:] = 0.0, 0.0  # the model cannot make the coupled wrist elastic alone
    truth_robot = _truth_robot(rx90b, truth)
    assert 4 not in _in_band_joints(truth_robot, _truth_stiffness(truth))  # this robot's premise
    s = fit.summary
    k_fit, d_fit = (np.asarray(s[key]) for key in ("stiffness_Nm_per_rad", "damping_Nm_s_per_rad"))
    assert k_fit[3] == 0.0 and s["candidate_mode_hz"][3] > MAX_MODE_HZ
    k4 = np.asarray(s["fitted_stiffness_Nm_per_rad"])[3]
    assert k4 == pytest.approx(k_true[3], rel=0.15)  # measured -3.5 %
    M_candle = np.diag(rx90b.mass_matrix(np.zeros(6)) - rx90b.rotor_inertia())
    with_4 = k_fit.copy(), d_fit.copy()
    with_4[0][3], with_4[1][3] = k4, 2.0 * DAMPING_PRIOR * math.sqrt(k4 * M_candle[3])
    seam = load_seam_config(SEAMS / "corner_follow.yaml")
    reference = run_one(rx90b, seam, speed=0.5, flexibility=(k_true, d_true), taught=True).table

    def miss(flexibility):
        table = run_one(rx90b, seam, speed=0.5, flexibility=flexibility, taught=True).table
        return max(float(np.abs(table[f"error_{a}"] - reference[f"error_{a}"]).max()) for a in "yz")

    fitted, kept, rigid = miss((k_fit, d_fit)), miss(with_4), miss(None)
    assert rigid > 50e-6  # measured 89 µm: the soft joints 1-3 matter
    assert fitted < 12e-6 and fitted < 0.15 * rigid  # measured 7.6 µm (the truth without joint 4: 8.6 µm)
    assert kept < 0.85 * fitted  # measured 5.3 µm: joint 4's compliance is real, if small here


@pytest.mark.slow
def test_a_blow_that_saturates_a_drive_is_struck_again_softer():
    """Issue 29: a hammer blow under which a drive reaches its current limit is repeated softer; the
    log's force column and its metadata say the force used, and the last blow left no drive at its limit."""
    from dataclasses import replace

    from rx90.config import load_robot_config
    from rx90.virtual.effects import VirtualRobot
    from rx90.virtual.experiments import run_tap

    # with the commissioned cabinet (lower velocity gains on joints 1-3) a 500 N blow no longer saturates a
    # drive of robot 9017; 1000 N does and is struck again at 360 N (measured)
    settings = replace(TapSettings().quick(), directions=("z",), record_s=0.4, peak_force=1000.0)
    virtual = VirtualRobot(load_robot_config(RX90B), {}, seed=0, accelerometer=True)
    result = run_tap(virtual, settings, seed=0)
    tap = result.meta["taps"][0]
    assert tap["peak_force_N"] < 1000.0 and tap["drives_at_current_limit"] == []
    assert result.table["force"].max() == pytest.approx(tap["peak_force_N"], rel=0.01)
