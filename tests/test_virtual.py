"""The virtual robot and ``rx90 measure`` (issues 5, 17): this robot, hidden effects, experiments.

Physics, not snapshots: this robot differs from its data sheet by the documented draws; every
hidden effect switched on alone changes what the sensors show the way its mechanism says (and
only then); the Stribeck measurement fitted by the existing ``fit-friction`` stage gives back this
robot's friction curve; the excitation measurement loads with the identification reader and
agrees with the inverse dynamics of the true parameters; runs are reproducible; no measurement
file carries the truth. The plant itself (MuJoCo against Pinocchio, energy, GMS, cabinet) is
tested in ``test_virtual_plant.py``, the separation from the model in ``test_virtual_separation.py``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pinocchio as pin
import pyarrow.parquet as pq
import pytest

from rx90.artefacts import Provenance, load_json, load_table, read_provenance, save_table
from rx90.config import load_robot_config
from rx90.errors import Rx90Error
from rx90.pipeline.fit_friction import run_fit_friction
from rx90.pipeline.measure import (
    list_effects,
    run_measure_excitation,
    run_measure_seam,
    run_measure_stribeck,
)
from rx90.pipeline.measurements import load_measurement, to_samples
from rx90.virtual import experiments as ex
from rx90.virtual.effects import CATALOGUE, VirtualRobot, parse_effects
from rx90.virtual.gms import vogel_factor
from rx90.virtual.hidden import COGGING_ORDER, draw_effects
from rx90.virtual.arm import ArmSpec
from rx90.virtual.robot import ROBOT_SEED, draw_robot

from conftest import RX90B, ROOT

SEAMS = ROOT / "configs" / "seams"
SP = ex.SETPOINT_PERIOD
CONFIG = load_robot_config(RX90B)


def virtual(effects=None, **kwargs):
    return VirtualRobot(CONFIG, effects or {}, **kwargs)


def sweep(vr, joint, v, half, centre=None, seed=0, settle=0.3, window=1.0):
    """One plateau run of one joint (+v then -v over the same positions): the run and its windows."""
    d = np.zeros(6)
    d[joint] = 1.0
    group = ex.PlateauGroup("test", d, np.zeros(6) if centre is None else np.asarray(centre, float), half, 5.0, v)
    settings = ex.StribeckSettings(settle_s=settle, window_s=window)
    t, q, qd, windows = ex._plateau_reference(group, ex._plateau(group, v, settings), settings)
    return ex.run_reference(vr, t_ref=t, q_ref=q, qd_ref=qd, seed=seed), windows


def window_means(run, windows, joint):
    """Mean measured torque in the +v and -v windows -> (odd part = friction, even part = position-dependent)."""
    m = [run.tau[(run.t >= a) & (run.t <= b), joint].mean() for a, b in windows]
    return 0.5 * (m[0] - m[1]), 0.5 * (m[0] + m[1])


def move_and_hold(vr, q_a, q_b, *, move=2.0, hold=1.0, seed=0):
    """Move from rest at q_a to q_b (ramped sine), hold; the mean measured torque over the hold's end."""
    t = np.arange(int(round((0.2 + move + hold) / SP)) + 1) * SP
    s, sd, _ = ex.ramped_sine_profile(t, length=1.0, speed=1.0 / (move - 0.8), acceleration_time=0.8, start_time=0.2)
    q_a, q_b = np.asarray(q_a, float), np.asarray(q_b, float)
    run = ex.run_reference(vr, t_ref=t, q_ref=q_a + np.outer(s, q_b - q_a), qd_ref=np.outer(sd, q_b - q_a), seed=seed)
    assert run.emergency_stop is None
    return run.tau[run.t >= t[-1] - 0.8 * hold].mean(axis=0)


def amplitude_spectrum(x, dt):
    x = np.asarray(x, float) - np.mean(x)
    w = np.hanning(x.size)
    return np.fft.rfftfreq(x.size, dt), np.abs(np.fft.rfft(x * w)) * 2.0 / w.sum()


# ------------------------------------------------------------------------------------- this robot


def test_this_robot_is_a_physical_arm_in_the_models_parameter_order(rx90b):
    """The drawn robot's truth is the model's 82 parameters in its order, reproducible from the seed,
    another seed another robot, and physical: a positive definite mass matrix anywhere."""
    robot = draw_robot(CONFIG)
    truth = robot.truth_parameters()
    assert list(truth) == rx90b.parameter_names
    again, other = draw_robot(CONFIG), draw_robot(CONFIG, ROBOT_SEED + 1)
    assert again.truth_parameters() == truth and other.truth_parameters()["m2"] != truth["m2"]
    true_model = rx90b.with_parameters(np.array([truth[n] for n in rx90b.parameter_names]))
    rng = np.random.default_rng(0)
    for _ in range(10):
        assert np.linalg.eigvalsh(true_model.mass_matrix(rng.uniform(-2, 2, 6))).min() > 0


def test_a_fleet_is_as_far_from_the_priors_as_real_arms_are(rx90b):
    """Issue 29: over 40 robot seeds the wrist links' inertias (about their centres of mass, as the plant
    builds them) miss the CAD priors by tens of per cent both ways, the friction levels spread beyond
    x0.75-1.35 between units, and every robot's true parameters are physical."""
    prior = [np.trace(ArmSpec.from_config(CONFIG).link_inertia[j]) for j in range(6)]
    wrist, level = [], []
    for seed in range(40):
        robot = draw_robot(CONFIG, 1000 + seed)
        wrist.append([np.trace(robot.arm.link_inertia[j]) / prior[j] for j in (3, 4, 5)])
        level.append([site.static_torque / CONFIG.friction.models[w.key].T_aBL
                      for site, w in zip(robot.sites, robot.site_maps)])
        truth = robot.truth_parameters()
        model = rx90b.with_parameters(np.array([truth[n] for n in rx90b.parameter_names]))
        assert np.linalg.eigvalsh(model.mass_matrix(np.zeros(6))).min() > 0
    wrist, level = np.array(wrist), np.array(level)
    assert np.all(np.quantile(wrist, 0.1, axis=0) < 0.8) and np.all(np.quantile(wrist, 0.9, axis=0) > 1.25)
    assert np.quantile(level, 0.05) < 0.75 and np.quantile(level, 0.95) > 1.35


def test_the_cabinet_is_tuned_on_the_arm_not_read_from_the_config():
    """The plant's gains and filters do not move when the config's controller section does (the model's
    values never reach the plant); the data sheet's current limits do."""
    controller = {name: [3.0 * x for x in getattr(CONFIG.controller, name)]
                  for name in ("kp", "ki", "kv", "tau_in", "tau_fb", "tau_out", "tau_ff", "k_af")}
    changed = CONFIG.model_copy(update={
        "controller": CONFIG.controller.model_copy(update=controller),
        "drive": CONFIG.drive.model_copy(update={"max_current": [1.1 * x for x in CONFIG.drive.max_current]})})
    mine, theirs = draw_robot(CONFIG).cabinet, draw_robot(changed).cabinet
    for name in ("kp", "ki", "kv", "tau_in", "tau_fb", "tau_out", "tau_ff", "k_af", "current_bandwidth_hz"):
        np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name), err_msg=name)
    np.testing.assert_allclose(theirs.max_current, 1.1 * mine.max_current)


def test_the_kinematic_errors_are_in_the_plants_true_focal_point():
    """The drawn kinematic errors live in the arm the plant is built from: its focal point differs from
    the data sheet's by calibration size (0.05-3 mm over a few poses), and a robot drawn with the same
    seed but without them (the data sheet's DH and tool) puts the focal point back on the data sheet's."""
    from rx90.virtual.plant import Plant
    from rx90.virtual.robot import nominal_robot

    robot, sheet = draw_robot(CONFIG, 4242), nominal_robot(CONFIG)
    q = np.random.default_rng(1).uniform(-1.0, 1.0, (5, 6))
    drawn = Plant(robot).tcp_positions(q)
    nominal = Plant(sheet).tcp_positions(q)
    gap = np.linalg.norm(drawn - nominal, axis=1)
    assert np.all(gap > 5e-5) and np.all(gap < 3e-3)
    base = sheet.arm
    undone = robot.arm.with_(a=base.a, d=base.d, alpha=base.alpha, theta_offset=base.theta_offset,
                             T_flange_tool=base.T_flange_tool)
    from dataclasses import replace

    back = Plant(replace(robot, arm=undone)).tcp_positions(q)
    np.testing.assert_allclose(back, nominal, atol=1e-9)


def test_effect_catalogue_parsing_and_drawn_magnitudes():
    names = [e["name"] for e in list_effects()]
    assert names == ["thermal", "load_friction", "coulomb", "presliding_stiffness", "elasticity", "payload_error",
                     "motor_constant", "ripple", "backlash", "cogging", "gear_friction"]
    outside = [e["name"] for e in list_effects() if not e["describable_by_diagnosis"]]
    assert outside == ["backlash", "cogging", "gear_friction"]
    assert all(e["unit"] and e["mechanism"] for e in list_effects())
    assert parse_effects("thermal, ripple=0.3") == {"thermal": None, "ripple": 0.3}
    assert parse_effects(["coulomb=0.02", "elasticity"]) == {"coulomb": 0.02, "elasticity": None}
    assert parse_effects(None) == {} and parse_effects("") == {}
    for bad, words in (("thermo", "unknown effect"), ("ripple=abc", "must be a number"), ("ripple,ripple", "twice"),
                       ("coulomb=0.9", "out of range"), ("ripple=nan", "finite"), ("backlash=1", "out of range")):
        with pytest.raises(Rx90Error, match=words):
            parse_effects(bad)
    # a name alone: drawn around the default with the seed (reproducible, per seed another value)
    draws = [draw_effects({"coulomb": None, "ripple": 0.3}, seed)["coulomb"] for seed in range(20)]
    assert all(0.6 * 0.01 <= d <= 1.5 * 0.01 for d in draws) and len(set(draws)) == 20
    assert draw_effects({"coulomb": None}, 3) == draw_effects({"coulomb": None}, 3)
    assert draw_effects({"ripple": 0.3}, 3) == {"ripple": 0.3}


# ---------------------------------------------------------------------------- the hidden effects


def test_thermal_viscous_torque_drifts_down_as_the_joints_warm():
    """Repeated 1 rad/s plateaus of joint 1: the joint warms (its sensor says so) and the friction falls;
    the fall is the viscous part's Vogel factor at the logged temperature (gms.vogel_factor)."""
    vr = virtual({"thermal": 25.0}, thermal_time_constant=15.0)
    site = vr.robot.sites[0]
    friction, temperature = [], []
    for k in range(4):
        run, windows = sweep(vr, 0, 1.0, 2.6, seed=k, window=0.6)
        friction.append(window_means(run, windows, 0)[0])
        temperature.append(np.mean([run.temperature[(run.t >= a) & (run.t <= b), 0].mean() for a, b in windows]))
    friction, temperature = np.array(friction), np.array(temperature)
    assert np.all(np.diff(temperature) > 0.5)
    assert np.all(np.diff(friction) < 0)
    viscous = float(site.viscous_torque(1.0))
    asperity = float(site.steady_torque(1.0)) - viscous
    predicted_drop = viscous * (vogel_factor(temperature[0]) - vogel_factor(temperature[-1])) \
        + asperity * site.asperity_temperature * (temperature[-1] - temperature[0])
    assert friction[0] - friction[-1] == pytest.approx(predicted_drop, rel=0.15)
    # off: constant temperature
    run, _ = sweep(virtual(), 0, 1.0, 2.6, window=0.6)
    assert np.all(run.temperature == 20.0)


def test_coulomb_adds_a_constant_offset_at_all_speeds():
    """The plain Coulomb block adds VALUE x T_max to the odd torque at every plateau speed."""
    results = {}
    for name, effects in (("off", {}), ("on", {"coulomb": 0.01})):
        vr = virtual(effects)
        results[name] = [window_means(*sweep(vr, 3, v, 1.2, window=0.5), 3)[0] for v in (0.02, 0.5)]
    np.testing.assert_allclose(np.subtract(results["on"], results["off"]), 0.01 * 34.0, rtol=0.1)


def test_load_friction_makes_the_wrist_friction_larger_under_load():
    """Slow joint-5 plateaus with the head above the wrist (no load) and beside it (gravity load)."""
    results = {}
    for name, effects in (("off", {}), ("on", {"load_friction": 3.0})):
        vr = virtual(effects)
        for pose, q5 in (("unloaded", 0.0), ("loaded", 1.5)):
            run, windows = sweep(vr, 4, 0.05, 0.1, centre=[0, 0, 0, 0, q5, 0], window=0.5)
            results[name, pose] = window_means(run, windows, 4)
    load = abs(results["off", "loaded"][1])
    assert load > 3.0  # gravity load on joint 5, carried by its transmission
    assert results["on", "unloaded"][0] == pytest.approx(results["off", "unloaded"][0], rel=0.1)
    # the worm site a (joint 5's own): slip limits x (1 + kappa (|tau| / T_max)^1.5), kappa 3 instead of
    # this robot's drawn one; the increase of the odd torque follows from the site's level at 0.05 rad/s
    robot = draw_robot(CONFIG)
    a = [s for s, w in zip(robot.sites, robot.site_maps) if w.key == "a"][0]
    level = a.static_torque * float(a.stribeck(0.05))
    expected = level * (3.0 - a.load_gain) * (load / a.max_torque) ** 1.5
    increase = results["on", "loaded"][0] - results["off", "loaded"][0]
    assert increase == pytest.approx(expected, rel=0.3)


def test_presliding_stiffness_changes_the_torque_rise_at_reversals():
    """After a slow reversal the torque crosses zero after a displacement ~ W / K (elements' reach):
    softer elements by 4 need about 4 times the displacement."""
    displacement = {}
    for factor in (1.0, 0.25):
        run, windows = sweep(virtual({"presliding_stiffness": factor}), 0, 0.005, 0.05, window=0.3)
        after = run.t >= windows[0][1]
        q, tau = run.q[after, 0], run.tau[after, 0]
        turn = int(np.argmax(q))
        crossing = turn + int(np.argmax(tau[turn:] < run.tau[:, 0].mean()))
        displacement[factor] = q[turn] - q[crossing]
    assert 2.0 < displacement[0.25] / displacement[1.0] < 6.0


def test_elasticity_rings_at_its_frequency():
    """A quick joint-2 move and stop: the link rings at the drawn locked-rotor mode (VALUE Hz) while the
    resolver (motor side) barely moves; without the effect the transmissions are 60-110 Hz stiff."""
    t = np.arange(int(round(2.0 / SP)) + 1) * SP
    s, sd, _ = ex.ramped_sine_profile(t, length=0.3, speed=0.3 / 0.45, acceleration_time=0.15, start_time=0.2)
    d = np.array([0.0, 1.0, 0, 0, 0, 0])
    swing = {}
    for name, effects in (("stiff", {}), ("elastic", {"elasticity": 9.3})):
        vr = virtual(effects)
        run = ex.run_reference(vr, t_ref=t, q_ref=np.outer(s, d), qd_ref=np.outer(sd, d))
        assert run.emergency_stop is None
        after = (run.t > 0.85) & (run.t < 1.95)
        link_minus_motor = run.plant.q[after, 1] - run.q[after, 1]
        f, amplitude = amplitude_spectrum(link_minus_motor, run.t[1] - run.t[0])
        band = (f > 3) & (f < 40)
        swing[name] = np.ptp(link_minus_motor - link_minus_motor.mean())
        if name == "elastic":
            details = vr.truth_record()["effect_details"]["elasticity"]
            assert details["lowest_locked_rotor_hz"] == pytest.approx(9.3, rel=1e-4)
            assert 7.5 < f[band][np.argmax(amplitude[band])] < 13.0
    assert swing["elastic"] > 5 * swing["stiff"]


def test_payload_error_changes_gravity_torques_in_proportion_to_the_mass(rx90b):
    # a pose whose joint-3 holding torque leaves room for a 20 % heavier head within T_max3 = 76 N·m
    q_a, q_b = np.zeros(6), np.array([0.3, 0.5, 0.6, 0.2, -0.8, 0.4])
    base = move_and_hold(virtual(), q_a, q_b)
    changes = {}
    for error in (0.1, 0.2):
        vr = virtual({"payload_error": error})
        changes[error] = move_and_hold(vr, q_a, q_b) - base
        truth = vr.truth_record()
        p = np.array([truth["parameters"][n] for n in rx90b.parameter_names])
        p0 = np.array([truth["parameters_without_effects"][n] for n in rx90b.parameter_names])
        heavy, light = rx90b.with_parameters(p), rx90b.with_parameters(p0)
        expected = pin.computeGeneralizedGravity(heavy.model, heavy.data, q_b) \
            - pin.computeGeneralizedGravity(light.model, light.data, q_b)
        np.testing.assert_allclose(changes[error][1:3], expected[1:3], rtol=0.05, atol=0.1)
    np.testing.assert_allclose(changes[0.2][1:3], 2 * changes[0.1][1:3], rtol=0.05)


def test_motor_constant_error_scales_the_measured_torque_of_that_joint():
    q = np.array([0.0, 0.4, 0.9, 0.0, 0.5, 0.0])
    base = move_and_hold(virtual(), np.zeros(6), q)
    off = move_and_hold(virtual({"motor_constant": -0.05}), np.zeros(6), q)
    assert off[1] / base[1] == pytest.approx(1 / 0.95, rel=5e-3)  # the current reads 1/0.95 too high
    np.testing.assert_allclose(off[[0, 2, 3]], base[[0, 2, 3]], atol=0.05)


def _constant_speed_spectrum(effects, joint, v):
    run, windows = sweep(virtual(effects), joint, v, 1.0, window=1.5)
    log = ex.log_samples(run) if v * 101 * 40 < 2 * math.pi * 100 else None
    inside = (run.t >= windows[0][0]) & (run.t <= windows[0][1])
    return amplitude_spectrum(run.tau[inside, joint], run.t[1] - run.t[0]), log


def test_ripple_is_a_torque_at_three_and_six_periods_per_motor_revolution():
    v = 0.2
    n = CONFIG.drive.gear_ratio[0]
    expected = 3 * n * v / (2 * math.pi)
    vr = virtual({"ripple": 0.2})
    details = vr.truth_record()["effect_details"]["ripple"]
    amplitude_at = {}
    for name, effects in (("off", {}), ("on", {"ripple": 0.2})):
        (f, amplitude), _ = _constant_speed_spectrum(effects, 0, v)
        amplitude_at[name] = (amplitude[np.abs(f - expected) < 1.0].max(), amplitude[np.abs(f - 2 * expected) < 1.0].max())
    # joint-side amplitude n x motor amplitude (through the stiff transmission, well below its 60-110 Hz)
    assert amplitude_at["on"][0] == pytest.approx(n * details["motor_amplitude_Nm"][0], rel=0.25)
    assert amplitude_at["on"][1] == pytest.approx(n * details["second_amplitude_Nm"][0], rel=0.35)
    assert amplitude_at["off"][0] < 0.1 * amplitude_at["on"][0]


def test_cogging_is_outside_the_ripple_orders():
    """Cogging at 36 periods per motor revolution (the candidates stop at 12): visible at 36 n v / 2 pi."""
    v = 0.05
    n = CONFIG.drive.gear_ratio[0]
    expected = COGGING_ORDER * n * v / (2 * math.pi)
    (f, on), _ = _constant_speed_spectrum({"cogging": 0.3}, 0, v)
    (_, off), _ = _constant_speed_spectrum({}, 0, v)
    near = np.abs(f - expected) < 1.5
    assert on[near].max() > 10 * off[near].max()
    assert COGGING_ORDER > 12


def test_gear_friction_follows_the_output_position():
    """Joint 1 sliding at 0.2 rad/s over 0.6 rad: the friction with gear_friction minus without is its
    slip limits' modulation, VALUE x (steady - viscous torque) x sin(k q + phase), k and phase from the
    truth's details (15-25 periods per output revolution), and averages out over the periods."""
    v, value = 0.2, 0.3
    vr = virtual({"gear_friction": value})
    details = vr.truth_record()["effect_details"]["gear_friction"]
    k, phase = details["orders_per_output_rev"][0], details["phase_rad"][0]
    assert 15.0 <= k <= 25.0 and details["joints"] == [1, 2, 3]
    torque = {}
    for name, effects in (("off", {}), ("on", {"gear_friction": value})):
        run, windows = sweep(virtual(effects), 0, v, 0.6, window=2.5)
        inside = (run.t >= windows[0][0]) & (run.t <= windows[0][1])
        torque[name], q = run.tau[inside, 0], run.q[inside, 0]
    site = vr.robot.sites[0]
    asperity = float(site.steady_torque(v)) - float(site.viscous_torque(v))
    shape = np.sin(k * q + phase)
    difference = torque["on"] - torque["off"]
    amplitude = float(shape @ difference / (shape @ shape))
    assert amplitude == pytest.approx(value * asperity, rel=0.2)
    assert np.corrcoef(shape, difference)[0, 1] > 0.8


def test_backlash_lets_the_link_lag_the_motor_by_the_gap():
    """Joint 1 accelerated and braked hard (10 rad/s², inertia torque well above its friction): the motor
    pushes the link on one flank of the dead zone while it accelerates it and on the other while it
    brakes it, so the motor's lead over the link (resolver angle minus true link angle) differs between
    the two phases by the gap plus the elastic part, which the run without backlash measures alone.
    (Braking gently, friction alone decelerates the link and the motor stays on the first flank; at
    constant speed the free link may float anywhere in the gap.)"""
    gap = 4e-4
    flank = {}
    t = np.arange(int(round(1.6 / SP)) + 1) * SP
    s, sd, _ = ex.ramped_sine_profile(t, length=0.4, speed=1.0, acceleration_time=0.2, start_time=0.2)
    d = np.eye(6)[0]
    for name, effects in (("off", {}), ("on", {"backlash": gap})):
        run = ex.run_reference(virtual(effects), t_ref=t, q_ref=np.outer(s, d), qd_ref=np.outer(sd, d), seed=0)
        lead = run.q[:, 0] - run.plant.q[:, 0]
        acceleration = np.gradient(run.plant.qd[:, 0], run.t)
        strong = 0.5 * np.abs(acceleration).max()
        flank[name] = lead[acceleration > strong].mean() - lead[acceleration < -strong].mean()
    assert flank["on"] - flank["off"] == pytest.approx(gap, rel=0.1)


# ------------------------------------------------------------------------------- the experiments


@pytest.mark.slow
def test_stribeck_measurement_fitted_by_fit_friction_follows_the_true_curve(tmp_path):
    """fit-friction (the thesis's sliding law) on the plateaus against this robot's steady GMS curve:
    the model's form cannot follow a Maxwell-slip Stribeck curve exactly, so the check is the curve,
    on the plateau speeds, within 10 % rms in log (joints 1-4) and 20 % (wrist)."""
    result = run_measure_stribeck(robot=RX90B, out=tmp_path, quick=True, seed=2)
    table, _ = load_table(result.measurement_path, "stribeck/1")
    assert {"joint", "qd", "tau", "qd5", "qd6", "repeat", "tau_std", "temperature"} <= set(table.columns)
    assert sorted(table["joint"].unique()) == [1, 2, 3, 4, 5, 6]
    wrist = table["joint"].isin([5, 6])
    opposite = wrist & np.isclose(table["qd5"], -table["qd6"])
    assert np.all(np.sign(table.loc[~opposite, "qd"]) * table.loc[~opposite, "tau"] > 0)  # friction opposes
    fit = run_fit_friction(data=result.measurement_path, out=tmp_path / "friction", robot=RX90B, figures=False)
    robot = draw_robot(CONFIG)
    sites = {w.key: s for s, w in zip(robot.sites, robot.site_maps)}
    for key in "1234":
        model = fit.fits[key]["fit"].model_
        speeds = np.geomspace(3e-3, 1.0, 40)
        log_error = np.log(model.sliding(speeds) / sites[key].steady_torque(speeds))
        assert np.sqrt(np.mean(log_error**2)) < 0.10, key


def test_excitation_measurement_loads_with_the_identification_reader(tmp_path, rx90b):
    """The measured torque is the true parameters' inverse dynamics plus what the model's form lacks
    (GMS vs the sliding law, rotor gyroscopics, elastic transmissions, kinematic errors, the spring's
    attachment points off the data sheet's geometry) and noise, once the log's nominal motor constants
    are undone: within 15 % of the torque rms on joints 1-3, 20 % on the wrist (small torques,
    friction-dominated). (Issue 29 widened the robot's friction to x0.6-1.8 and its spring's geometry:
    the demo robot's gap grew from under 8 % to 11-12 % on joints 1 and 2 and 15 % on joint 6.)"""
    result = run_measure_excitation(robot=RX90B, out=tmp_path, repeats=1, seed=5)
    m = load_measurement(result.measurement_path, robot=rx90b)
    assert m.sample_rate_hz == 250.0 and m.period_s == pytest.approx(8.0)
    assert set(np.unique(m.period_index)) == {0, 1, 2, 3} and set(np.unique(m.repeat)) == {0}
    assert m.meta["fourier"]["harmonics"] == 5 and m.meta["fourier"]["omega0"] == pytest.approx(math.pi / 4)
    assert {f"qr{j}" for j in range(1, 7)} <= set(m.columns)
    samples = to_samples(m)
    truth = load_json(result.truth_path, "truth/1")
    robot = rx90b.with_parameters(np.array([truth["parameters"][n] for n in rx90b.parameter_names]))
    predicted = robot.inverse_dynamics(samples.q, samples.qd, samples.qdd)
    # the log converts currents with the data sheet's motor constants, the motors have their own:
    # tau_log = T^T K_nominal K_true^-1 T^-T tau (thesis 2.6)
    T = np.diag(np.asarray(CONFIG.drive.gear_ratio, float))
    T[5, 4] = CONFIG.drive.n56
    K = np.asarray(truth["nominal_motor_constant"]) / np.asarray(truth["motor_constant"])
    predicted = predicted @ (T.T @ np.diag(K) @ np.linalg.inv(T.T)).T
    residual = np.sqrt(np.mean((samples.tau - predicted) ** 2, axis=0))
    scale = np.sqrt(np.mean(samples.tau**2, axis=0))
    assert np.all(residual[:3] < 0.15 * scale[:3]) and np.all(residual[3:] < 0.20 * scale[3:]), residual / scale


def test_excitation_runs_a_trajectory_file(tmp_path, rx90b):
    period, n_periods, omega0 = 2.0, 2, math.pi
    t = np.arange(int(n_periods * period / SP) + 1) * SP
    w = np.clip(np.minimum(t, n_periods * period - t) / period, 0, 1)
    amplitude = np.array([0.2, 0.1, 0.15, 0.3, 0.2, 0.3])
    offset = np.array([0.0, 0.1, 0.5, 0.0, 0.8, 0.0])
    window = w**2 * (3 - 2 * w)
    q = offset + np.outer(window * np.sin(omega0 * t) ** 2, amplitude)
    qd = np.gradient(q, t, axis=0)
    df = pd.DataFrame(np.column_stack([t, q, qd, np.gradient(qd, t, axis=0)]),
                      columns=["t"] + [f"{n}{j}" for n in ("q", "qd", "qdd") for j in range(1, 7)])
    extra = {"robot": "rx90b", "omega0": omega0, "harmonics": 2, "period": period, "n_periods": n_periods,
             "fourier": {"offset": offset.tolist()}}
    path = save_table(tmp_path / "trajectory.parquet", df, Provenance.new("trajectory/1", "test", {}, extra=extra))
    result = run_measure_excitation(robot=RX90B, out=tmp_path / "m", trajectory=path, repeats=1)
    m = load_measurement(result.measurement_path, robot=rx90b)
    assert m.t.size == n_periods * period / SP and m.period_s == period
    np.testing.assert_allclose(m.read([f"qr{j}" for j in range(1, 7)]), q[:-1])
    assert np.abs(m.q - q[:-1]).max() < 2e-3
    bad = df.copy()
    bad["t"] = bad["t"] * 2
    save_table(tmp_path / "slow.parquet", bad, Provenance.new("trajectory/1", "test", {}, extra=extra))
    with pytest.raises(Rx90Error, match="250 Hz"):
        run_measure_excitation(robot=RX90B, out=tmp_path / "x", trajectory=tmp_path / "slow.parquet")
    save_table(tmp_path / "aperiodic.parquet", df, Provenance.new("trajectory/1", "test", {}, extra={}))
    with pytest.raises(Rx90Error, match="periodic"):
        run_measure_excitation(robot=RX90B, out=tmp_path / "x", trajectory=tmp_path / "aperiodic.parquet")
    with pytest.raises(Rx90Error, match="repeat"):
        run_measure_excitation(robot=RX90B, out=tmp_path / "x", repeats=0)


def test_a_slowed_excitation_is_the_same_path_at_a_lower_speed(rx90b):
    reference = ex.ExcitationReference.default(CONFIG)
    slow = reference.slowed(1.25)
    assert slow.period == pytest.approx(1.25 * reference.period) and slow.n_periods == reference.n_periods
    assert slow.t[-1] == pytest.approx(1.25 * reference.t[-1]) and slow.fourier["omega0"] == pytest.approx(math.pi / 5)
    # every 5th slowed set-point is every 4th of the original (1.25 = 5/4): the same pose, rates / 1.25
    np.testing.assert_allclose(slow.q[::5], reference.q[::4], atol=1e-12)
    np.testing.assert_allclose(slow.qd[::5], reference.qd[::4] / 1.25, atol=1e-12)
    assert reference.slowed(1.0) is reference
    with pytest.raises(Rx90Error, match="factor >= 1"):
        reference.slowed(0.8)


def test_an_excitation_the_robot_cannot_follow_is_run_slower(tmp_path, rx90b):
    """Issue 29 item 4, the excitation: a drawn robot (diagnosis study seed 64187256, run 4: robot
    247623626) whose joint 3 sits at its current limit for 0.3 s of the default trajectory and stops on
    its following error at t = 13.263 s. The stage runs it x1.25 slower, says so, and the log is the
    slowed trajectory (period 10 s). Measured: peak torque share of joint 3 0.985 at x1.25."""
    result = run_measure_excitation(robot=RX90B, out=tmp_path, repeats=1, seed=1449099551, robot_seed=247623626)
    s = result.summary
    assert s["slowed"] == 1.25 and "joint 3" in s["adapted"]["text"] and "x1.25 slower" in s["adapted"]["text"]
    m = load_measurement(result.measurement_path, robot=rx90b)
    assert m.period_s == pytest.approx(10.0) and set(np.unique(m.period_index)) == {0, 1, 2, 3}
    slow = ex.ExcitationReference.default(CONFIG).slowed(1.25)
    np.testing.assert_allclose(m.read([f"qr{j}" for j in range(1, 7)]), slow.q[: m.t.size], atol=1e-12)
    with pytest.raises(Rx90Error, match="factor >= 1"):
        run_measure_excitation(robot=RX90B, out=tmp_path / "x", repeats=1, slowed=0.5)
    assert not (tmp_path / "x").exists()


def test_seam_measurement_has_the_measured_and_the_tracked_tcp_path(tmp_path, rx90b):
    result = run_measure_seam(robot=RX90B, seam=SEAMS / "corner_follow.yaml", out=tmp_path)
    m = load_measurement(result.measurement_path, robot=rx90b)
    assert m.meta["experiment"] == "seam" and m.meta["emergency_stop"] is None
    tcp = m.read(["tcp_x", "tcp_y", "tcp_z"])
    np.testing.assert_allclose(tcp, rx90b.fk(m.q)[:, :3, 3])  # the controller's view: data-sheet fk
    error = m.read(["path_error_y", "path_error_z"])
    # r = 100 mm at 100 mm/s with the head following the seam: above the +-0.1 mm tolerance in the
    # corner (thesis 5.5.2: "already just above the threshold"), but not wild
    assert 1e-4 < np.abs(error).max() < 1e-3
    assert result.summary["max_abs_path_error_mm"]["lateral"] == pytest.approx(np.abs(error[:, 0]).max() * 1e3)
    # the tracker sees the real arm: its kinematic errors (tenths of mm, hundredths of a degree) as a
    # near-constant offset from the controller's view, sub-millimetre
    tracker = m.read(["tracker_x", "tracker_y", "tracker_z"])
    offset = np.linalg.norm(tracker - tcp, axis=1)
    assert 1e-5 < np.median(offset) < 1e-3


def test_seam_emergency_stop_is_recorded(tmp_path):
    result = run_measure_seam(robot=RX90B, seam=SEAMS / "corner_follow.yaml", out=tmp_path, speed=0.5)
    stop = result.summary["emergency_stop"]
    assert stop is not None and stop["joint"] == 4  # joint 4 turns the tilted head (thesis 5.5.2)
    provenance = read_provenance(result.measurement_path)
    assert provenance.extra["emergency_stop"] == stop
    table, _ = load_table(result.measurement_path, "measurement/1")
    assert table["t"].iloc[-1] == pytest.approx(stop["t"], abs=0.005)


def test_same_seed_gives_identical_files_and_another_seed_other_noise(tmp_path, monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")

    def measure(seed):
        result = run_measure_seam(robot=RX90B, seam=SEAMS / "line.yaml", out=tmp_path, seed=seed,
                                  effects="ripple", force=True)
        return result.measurement_path.read_bytes(), result.truth_path.read_bytes(), result.measurement_path

    first, second, other = measure(7), measure(7), measure(8)
    assert first[0] == second[0] and first[1] == second[1]
    assert first[0] != other[0]
    c, _ = load_table(other[2], "measurement/1")
    a = pd.read_parquet(__import__("io").BytesIO(first[0]))
    assert not np.allclose(a["tau1"], c["tau1"])
    np.testing.assert_allclose(a["q1"], c["q1"], atol=1e-4)


def test_measurement_records_no_truth_and_the_truth_file_does(tmp_path):
    effects = "thermal,ripple=0.3,coulomb,payload_error"
    result = run_measure_seam(robot=RX90B, seam=SEAMS / "line.yaml", out=tmp_path, effects=effects, seed=3)
    provenance = read_provenance(result.measurement_path)
    metadata = pq.read_schema(result.measurement_path).metadata
    text = b" ".join(metadata.values()).decode().lower() + " ".join(pq.read_schema(result.measurement_path).names)
    for word in [*CATALOGUE, "effect", "truth", "hidden"]:
        assert word not in text, word
    assert "effects" not in provenance.arguments and "effects" not in provenance.extra
    truth_document = load_json(result.truth_path, "truth/1")
    assert truth_document["requested_effects"] == {"thermal": None, "ripple": 0.3, "coulomb": None, "payload_error": None}
    # the magnitudes are this robot's (robot seed), not the experiment's
    assert truth_document["effects"] == draw_effects(truth_document["requested_effects"], ROBOT_SEED)
    assert truth_document["effects"]["ripple"] == 0.3
    assert truth_document["seed"] == 3 and truth_document["measurement"] == result.measurement_path.name
    assert truth_document["parameters"]["m6"] > truth_document["parameters_without_effects"]["m6"]
    assert len(truth_document["parameters"]) == 82
    json.dumps(truth_document)  # plain JSON


def test_measure_skips_when_up_to_date_and_reruns_for_other_effects(tmp_path):
    first = run_measure_seam(robot=RX90B, seam=SEAMS / "line.yaml", out=tmp_path)
    again = run_measure_seam(robot=RX90B, seam=SEAMS / "line.yaml", out=tmp_path)
    assert not first.skipped and again.skipped
    assert again.summary == {k: v for k, v in first.summary.items() if k != "wall_s"}
    other = run_measure_seam(robot=RX90B, seam=SEAMS / "line.yaml", out=tmp_path, effects="coulomb=0.01")
    assert not other.skipped and other.summary["effects"] == {"coulomb": 0.01}
    with pytest.raises(Rx90Error, match="unknown effect"):
        run_measure_seam(robot=RX90B, seam=SEAMS / "line.yaml", out=tmp_path, effects="gremlins")


def test_any_robot_by_seed_from_the_config_or_the_command_line(tmp_path):
    """Issue 29: `virtual.robot_seed` in the config or `--robot-seed` (which wins) picks the robot; the
    measurement's metadata records the seed, the truth sidecar that robot's truth, and another seed
    measures another arm."""
    import yaml
    from typer.testing import CliRunner

    from rx90.cli import app

    data = yaml.safe_load(RX90B.read_text())
    data["virtual"] = {"robot_seed": 4242}
    config = tmp_path / "rx90b.yaml"
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    mine = run_measure_seam(robot=config, seam=SEAMS / "line.yaml", out=tmp_path / "config")
    provenance = read_provenance(mine.measurement_path)
    assert provenance.extra["robot_seed"] == 4242 and provenance.arguments["robot_seed"] == 4242
    truth = load_json(mine.truth_path, "truth/1")
    assert truth["this_robot"]["robot_seed"] == 4242
    assert truth["parameters_without_effects"] == draw_robot(load_robot_config(config), 4242).truth_parameters()
    result = CliRunner().invoke(app, ["measure", "seam", "--seam", str(SEAMS / "line.yaml"), "--robot", str(config),
                                      "--robot-seed", "77", "--out", str(tmp_path / "cli")])
    assert result.exit_code == 0, result.output
    other = tmp_path / "cli" / "seam_line.parquet"
    assert read_provenance(other).extra["robot_seed"] == 77
    a, _ = load_table(mine.measurement_path, "measurement/1")
    b, _ = load_table(other, "measurement/1")
    assert not np.allclose(a["tau2"], b["tau2"], rtol=0.01)
    bad = CliRunner().invoke(app, ["measure", "seam", "--seam", str(SEAMS / "line.yaml"), "--robot", str(config),
                                   "--robot-seed", "-3", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2


@pytest.mark.slow  # joint 3's Stribeck series on a fleet robot, one repeat (about 10 s)
def test_a_series_ended_at_a_drive_limit_is_filled_in_below_it():
    """Issue 29: on fleet robot 9189 (and 10355, 57578, 63839: 4 of the 12-robot fleet at 6223222) joint 3's
    series reaches its current limit at 1.22 rad/s, after one plateau (0.64 rad/s) at or above the 0.5 rad/s
    fit-friction needs two of. The series now tries plateaus between the last one reached and the one that
    failed (2/3 and 1/3 of the way in log v), as an engineer would, and fit-friction fits it."""
    from rx90.model.arm.robot import load_robot
    from rx90.pipeline.measure import neutral_pose, plateau_groups

    nominal = load_robot(RX90B)
    settings = ex.StribeckSettings.quick(groups=("joint3",))
    centre = neutral_pose(nominal, joints=(1, 2, 4))
    measured = ex.run_stribeck(virtual(robot_seed=9189), centre=centre,
                               groups=plateau_groups(nominal, centre, settings), settings=settings, seed=1)
    assert "current limit" in measured.ended["joint3"]["why"]
    planned = np.geomspace(settings.v_min, measured.groups[0].velocity_cap, settings.velocities)
    speeds = np.unique(np.round(np.abs(measured.table["qd"]), 9))
    fast = speeds[speeds >= ex.FAST_VELOCITY]
    assert fast.size >= ex.FAST_PLATEAUS, speeds  # measured: 0.639 and 0.984 rad/s (the failed one 1.22)
    filled = [v for v in speeds if not np.any(np.isclose(v, planned, rtol=1e-6))]
    assert len(filled) == 1 and planned[planned < filled[0]].max() < filled[0] < planned[planned > filled[0]].min()
    assert measured.ended["joint3"]["fastest_rad_s"] == pytest.approx(fast.max())
