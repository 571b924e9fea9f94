"""The virtual robot and ``rx90 measure`` (issue 5): truth plant, hidden effects, experiments.

Physics, not snapshots: every hidden effect switched on alone changes what the sensors show the
way its mechanism says (and only then), the Stribeck measurement fitted by the existing
``fit-friction`` stage gives back the truth's friction, the excitation measurement loads with the
identification reader and agrees with the truth's inverse dynamics, runs are reproducible, and no
measurement file carries the truth. The elastic transmissions added to the engine converge under
step halving and approach the rigid arm as the stiffness grows.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pinocchio as pin
import pytest
import pyarrow.parquet as pq

from rx90.artefacts import Provenance, load_json, load_table, read_provenance, save_table
from rx90.errors import Rx90Error
from rx90.model.cartesian import ramped_sine_profile
from rx90.model.closed_loop import simulate
from rx90.pipeline.fit_friction import run_fit_friction
from rx90.pipeline.measure import (
    list_effects,
    run_measure_excitation,
    run_measure_seam,
    run_measure_stribeck,
)
from rx90.pipeline.measurements import load_measurement, to_samples
from rx90.virtual import experiments as ex
from rx90.virtual.effects import BETA_K, CATALOGUE, REFERENCE_DEGC, VirtualRobot, elastic_stiffness, parse_effects
from rx90.virtual.truth import truth_plant

from conftest import RX90B, ROOT

SEAMS = ROOT / "configs" / "seams"
SP = ex.SETPOINT_PERIOD


@pytest.fixture(scope="module")
def truth(rx90b):
    return truth_plant(rx90b)


def virtual(truth, effects=None, **kwargs):
    return VirtualRobot(truth, effects or {}, **kwargs)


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


def move_and_hold(vr, q_a, q_b, *, move=2.5, hold=1.5, seed=0):
    """Move from rest at q_a to q_b (ramped sine), hold; the mean measured torque over the hold's end."""
    t = np.arange(int(round((0.2 + move + hold) / SP)) + 1) * SP
    s, sd, _ = ramped_sine_profile(t, length=1.0, speed=1.0 / (move - 0.8), acceleration_time=0.8, start_time=0.2)
    q_a, q_b = np.asarray(q_a, float), np.asarray(q_b, float)
    run = ex.run_reference(vr, t_ref=t, q_ref=q_a + np.outer(s, q_b - q_a), qd_ref=np.outer(sd, q_b - q_a), seed=seed)
    assert run.emergency_stop is None
    return run.tau[run.t >= t[-1] - 0.8 * hold].mean(axis=0)


def amplitude_spectrum(x, dt):
    x = np.asarray(x, float) - np.mean(x)
    w = np.hanning(x.size)
    return np.fft.rfftfreq(x.size, dt), np.abs(np.fft.rfft(x * w)) * 2.0 / w.sum()


# ------------------------------------------------------------------------------------- truth plant


def test_truth_plant_deviates_from_the_priors_as_documented(rx90b, truth):
    names = rx90b.parameter_names
    prior = dict(zip(names, rx90b.p_prior))
    p = truth.parameters_by_name
    for k in range(1, 7):
        assert p[f"Jm{k}"] == pytest.approx(1.3 * prior[f"Jm{k}"])  # thesis 4.4.2: underestimated
    # laser head: documented 4.12 kg, link 6 mass = 0.95 x 0.30 + 4.12; its com/inertia not the CAD's
    assert p["m6"] == pytest.approx(0.95 * 0.30 + 4.12)
    assert p["msz6"] != pytest.approx(prior["msz6"], rel=0.02)
    masses = np.array([p[f"m{k}"] / prior[f"m{k}"] for k in range(1, 6)])
    assert np.all(np.abs(masses - 1) >= 0.02) and np.all(np.abs(masses - 1) <= 0.07)
    for name in ("Jyy2", "Jzz2", "Jxx3", "Jzz4"):
        assert 0.03 < abs(p[name] / prior[name] - 1) < 0.25
    assert p["sigma0"] == pytest.approx(1.05 * prior["sigma0"]) and p["k_c"] == pytest.approx(0.96 * prior["k_c"])
    for key, model in truth.robot.friction.models.items():  # magnitudes and nonlinear parameters all differ
        nominal = rx90b.friction.models[key]
        assert np.all(np.abs(model.linear_values / nominal.linear_values - 1) >= 0.079)
        assert model.qd_s != pytest.approx(nominal.qd_s, rel=0.1)
    # a physical body: mass matrix positive definite anywhere
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-2, 2, 6)
        assert np.linalg.eigvalsh(truth.robot.mass_matrix(q)).min() > 0


def test_effect_catalogue_and_parsing():
    names = [e["name"] for e in list_effects()]
    assert names == ["thermal", "load_friction", "coulomb", "presliding_stiffness", "elasticity", "payload_error",
                     "motor_constant", "ripple"]
    assert all(e["unit"] and e["mechanism"] for e in list_effects())
    assert parse_effects("thermal, ripple=0.3") == {"thermal": CATALOGUE["thermal"].default, "ripple": 0.3}
    assert parse_effects(["coulomb=0.02", "elasticity"]) == {"coulomb": 0.02, "elasticity": 10.0}
    assert parse_effects(None) == {} and parse_effects("") == {}
    for bad, words in (("thermo", "unknown effect"), ("ripple=abc", "must be a number"), ("ripple,ripple", "twice"),
                       ("coulomb=0.9", "out of range"), ("ripple=nan", "finite")):
        with pytest.raises(Rx90Error, match=words):
            parse_effects(bad)


# ---------------------------------------------------------------------------- the hidden effects


def test_thermal_viscous_torque_drifts_down_as_the_joints_warm(truth):
    """Repeated 1 rad/s plateaus of joint 1: the joint warms (its sensor says so) and the friction
    falls by exactly the viscosity law at the logged temperature (thesis 3.66, 3.67)."""
    vr = virtual(truth, {"thermal": 20.0}, thermal_time_constant=20.0)
    friction, temperature = [], []
    for k in range(6):
        run, windows = sweep(vr, 0, 1.0, 2.6, seed=k)
        friction.append(window_means(run, windows, 0)[0])
        temperature.append(np.mean([run.temperature[(run.t >= a) & (run.t <= b), 0].mean() for a, b in windows]))
    friction, temperature = np.array(friction), np.array(temperature)
    assert temperature[0] == pytest.approx(REFERENCE_DEGC, abs=3.0) and np.all(np.diff(temperature) > 0.2)
    assert np.all(np.diff(friction) < 0) and friction[-1] < 0.85 * friction[0]
    model = truth.robot.friction.models["1"]
    factor = np.exp(BETA_K * (1 / (temperature + 273.15) - 1 / (REFERENCE_DEGC + 273.15)))
    predicted = model.T_aBL * math.exp(-((1.0 / model.qd_s) ** model.delta_a)) + model.c_v * factor
    np.testing.assert_allclose(friction, predicted, rtol=0.01)
    # off: constant temperature, constant friction
    cold = virtual(truth)
    values = [window_means(*sweep(cold, 0, 1.0, 2.6, seed=k), 0)[0] for k in range(2)]
    assert values[1] == pytest.approx(values[0], rel=2e-3)
    run, _ = sweep(cold, 0, 1.0, 2.6)
    assert np.all(run.temperature == REFERENCE_DEGC)


def test_coulomb_adds_a_constant_offset_at_all_speeds(truth):
    settings = ex.StribeckSettings.quick(groups=("joint1", "joint4"), velocities=5, warmup_cycles=0)
    base = ex.run_stribeck(virtual(truth), settings=settings, seed=1).table
    with_coulomb = ex.run_stribeck(virtual(truth, {"coulomb": 0.01}), settings=settings, seed=1).table
    offset = (with_coulomb["tau"] - base["tau"]) * np.sign(base["qd"])
    for joint, t_max in ((1, 318.0), (4, 34.0)):
        rows = (base["joint"] == joint) & (base["qd"].abs() > 2e-3)  # past the slowest bristle transient
        np.testing.assert_allclose(offset[rows], 0.01 * t_max, rtol=0.01)


def test_load_friction_makes_the_wrist_friction_larger_under_load(truth):
    """Slow joint-5 plateaus with the payload above the wrist (no load) and beside it (~8 N·m)."""
    results = {}
    for name, effects in (("off", {}), ("on", {"load_friction": 3.0})):
        vr = virtual(truth, effects)
        for pose, q5 in (("unloaded", 0.0), ("loaded", 1.5)):
            run, windows = sweep(vr, 4, 0.02, 0.1, centre=[0, 0, 0, 0, q5, 0])
            results[name, pose] = window_means(run, windows, 4)
    assert abs(results["off", "loaded"][1]) > 5.0  # gravity load on joint 5
    assert results["off", "loaded"][0] == pytest.approx(results["off", "unloaded"][0], rel=0.02)
    assert results["on", "unloaded"][0] == pytest.approx(results["off", "unloaded"][0], rel=0.1)
    assert results["on", "loaded"][0] > 1.3 * results["off", "loaded"][0]


def test_presliding_stiffness_changes_the_torque_rise_at_reversals(truth):
    """After a slow reversal the torque crosses zero after a displacement ~ T ln2 / c0 (thesis 3.78)."""
    displacement = {}
    for factor in (1.0, 0.25):
        run, windows = sweep(virtual(truth, {"presliding_stiffness": factor}), 0, 0.005, 0.1, window=0.5)
        after = run.t >= windows[0][1]
        q, tau = run.q[after, 0], run.tau[after, 0]
        turn = int(np.argmax(q))  # the reversal
        crossing = turn + int(np.argmax(tau[turn:] < 0.0))
        displacement[factor] = q[turn] - q[crossing]
    ratio = displacement[0.25] / displacement[1.0]
    assert 2.5 < ratio < 5.0  # softer bristles by 4: about 4 times the displacement
    level = truth.robot.friction.models["1"].asperity_torque(0.005)
    assert displacement[1.0] == pytest.approx(level * math.log(2) / 1e5, rel=0.5)


def test_elasticity_rings_at_about_10_hz(truth):
    """A quick joint-2 move and stop: the measured torque rings at the ~10 Hz locked-rotor mode."""
    t = np.arange(int(round(2.5 / SP)) + 1) * SP
    s, sd, _ = ramped_sine_profile(t, length=0.3, speed=0.3 / 0.45, acceleration_time=0.15, start_time=0.2)
    d = np.array([0.0, 1.0, 0, 0, 0, 0])
    power = {}
    for name, effects in (("rigid", {}), ("elastic", {"elasticity": 10.0})):
        run = ex.run_reference(virtual(truth, effects), t_ref=t, q_ref=np.outer(s, d), qd_ref=np.outer(sd, d))
        assert run.emergency_stop is None
        after = (run.t > 0.85) & (run.t < 2.35)
        f, amplitude = amplitude_spectrum(run.tau[after, 1], run.t[1] - run.t[0])
        band = (f > 3) & (f < 40)
        power[name] = np.sum(amplitude[band] ** 2)
        if name == "elastic":
            assert 8.0 < f[band][np.argmax(amplitude[band])] < 12.0
            link_error = np.abs(run.result.joint_error[after, 1]).max()
    assert power["elastic"] > 100 * power["rigid"]
    assert link_error > 5e-4  # the link swings; the resolver sees the motor
    k, _ = elastic_stiffness(truth.robot, 10.0)
    assert k[1] > 0 and k[2] > 0 and np.all(k[[0, 3, 4, 5]] == 0)


def test_payload_error_changes_gravity_torques_in_proportion_to_the_mass(truth):
    q_a, q_b = np.zeros(6), np.array([0.3, 0.6, 0.9, 0.2, -0.8, 0.4])
    base = move_and_hold(virtual(truth), q_a, q_b)
    gravity = lambda robot: pin.computeGeneralizedGravity(robot.model, robot.data, q_b)  # noqa: E731
    changes = {}
    for error in (0.1, 0.2):
        vr = virtual(truth, {"payload_error": error})
        changes[error] = move_and_hold(vr, q_a, q_b) - base
        expected = gravity(vr.robot) - gravity(truth.robot)
        np.testing.assert_allclose(changes[error][1:3], expected[1:3], rtol=0.02)
    np.testing.assert_allclose(changes[0.2][1:4], 2 * changes[0.1][1:4], rtol=0.03)


def test_motor_constant_error_scales_the_measured_torque_of_that_joint(truth):
    centre = [0, 0, 0.9, 0, 0, 0]
    base = sweep(virtual(truth), 1, 0.1, 0.3, centre=centre)
    off = sweep(virtual(truth, {"motor_constant": -0.05}), 1, 0.1, 0.3, centre=centre)
    for part in (0, 1):  # friction (odd) and gravity (even) both read 1/0.95 too high
        assert window_means(*off, 1)[part] / window_means(*base, 1)[part] == pytest.approx(1 / 0.95, rel=2e-3)
    # the other joints' torques are unchanged
    for joint in (0, 2, 3):
        np.testing.assert_allclose(off[0].tau[:, joint].mean(), base[0].tau[:, joint].mean(), atol=0.05)


def test_ripple_is_a_torque_at_the_motor_angle_frequency(truth):
    v = 0.2
    expected = 3 * 101.0 * v / (2 * math.pi)  # 3 periods per motor revolution, gear ratio 101
    amplitude_at = {}
    for name, effects in (("off", {}), ("on", {"ripple": 0.2})):
        run, windows = sweep(virtual(truth, effects), 0, v, 2.0, window=2.0)
        log = ex.log_samples(run)
        inside = (log["t"] >= windows[0][0]) & (log["t"] <= windows[0][1])
        f, amplitude = amplitude_spectrum(log["tau"][inside, 0], SP)
        near = np.abs(f - expected) < 1.0
        amplitude_at[name] = amplitude[near].max()
        if name == "on":
            assert abs(f[np.argmax(amplitude[1:]) + 1] - expected) < 0.6
    A = 0.2 * truth.robot.friction.models["1"].T_aBL
    assert amplitude_at["on"] == pytest.approx(A, rel=0.2)
    assert amplitude_at["off"] < 0.05 * A


# ---------------------------------------------------------------------- engine: elastic joints


def _motion():
    t = np.arange(751) * SP
    s, sd, _ = ramped_sine_profile(t, length=1.0, speed=1 / 1.2, acceleration_time=0.5, start_time=0.2)
    d = np.array([0.2, 0.4, -0.5, 0.3, 0.3, 0.5])
    return t, np.outer(s, d), np.outer(sd, d)


def test_elastic_joints_converge_under_step_halving(truth):
    k, d = elastic_stiffness(truth.robot, 10.0)
    t, q, qd = _motion()
    errors = [simulate(robot=truth.robot, q_ref=q, t_ref=t, qd_ref=qd, joint_stiffness=k, joint_damping=d,
                       substeps=n, quantisation=False).joint_error for n in (1, 2, 4)]
    assert np.abs(errors[0] - errors[2]).max() < 1e-7
    assert np.abs(errors[1] - errors[2]).max() < 0.3 * np.abs(errors[0] - errors[2]).max()  # second order


def test_elastic_joints_approach_the_rigid_arm_as_the_stiffness_grows(rx90b):
    t, q, qd = _motion()
    rigid = simulate(robot=rx90b, q_ref=q, t_ref=t, qd_ref=qd, quantisation=False)
    gaps = []
    for k in (1e5, 1e6):
        K = np.array([0, k, k, 0, 0, 0])
        D = 2 * 0.05 * np.sqrt(K * np.array([0, 15, 3, 0, 0, 0]))
        elastic = simulate(robot=rx90b, q_ref=q, t_ref=t, qd_ref=qd, joint_stiffness=K, joint_damping=D,
                           quantisation=False)
        assert elastic.emergency_stop is None
        gaps.append(np.abs(rigid.joint_error - elastic.joint_error).max())
        deflection = elastic["q_motor"][0] - elastic.q[0]  # at rest: k (theta - q) holds gravity + spring
        held = pin.computeGeneralizedGravity(rx90b.model, rx90b.data, elastic.q[0]) + rx90b.spring_torque(elastic.q[0])
        np.testing.assert_allclose(k * deflection[1:3], held[1:3], rtol=1e-6, atol=1e-9)
    assert gaps[1] < 0.2 * gaps[0]  # ~1/k
    with pytest.raises(Rx90Error, match="coupled"):
        simulate(robot=rx90b, q_ref=q, t_ref=t, qd_ref=qd, joint_stiffness=[0, 0, 0, 0, 1e5, 0])


# ------------------------------------------------------------------------------- the experiments


def test_stribeck_measurement_fitted_by_fit_friction_gives_back_the_truth(tmp_path, truth):
    result = run_measure_stribeck(robot=RX90B, out=tmp_path, quick=True, seed=2)
    table, provenance = load_table(result.measurement_path, "stribeck/1")
    assert {"joint", "qd", "tau", "qd5", "qd6", "repeat", "tau_std", "temperature"} <= set(table.columns)
    assert sorted(table["joint"].unique()) == [1, 2, 3, 4, 5, 6]
    wrist = table["joint"].isin([5, 6])
    opposite = wrist & np.isclose(table["qd5"], -table["qd6"])
    assert np.all(np.sign(table.loc[~opposite, "qd"]) * table.loc[~opposite, "tau"] > 0)  # friction opposes
    assert np.allclose(np.abs(table.loc[wrist, "qd5"]), np.abs(table.loc[wrist, "qd6"]))  # thesis (3.53)
    fit = run_fit_friction(data=result.measurement_path, out=tmp_path / "friction", robot=RX90B)
    for key, entry in fit.summary["models"].items():
        model = fit.fits[key]["fit"].model_
        true_model = truth.robot.friction.models[key]
        speeds = np.geomspace(1e-3, 1.0, 60)
        log_error = np.log(model.sliding(speeds) / true_model.sliding(speeds))
        limit = 0.02 if key in "1234" else 0.05
        assert np.sqrt(np.mean(log_error**2)) < limit, key
        assert np.abs(log_error).max() < 3 * limit, key
        if key in "1234":
            assert entry["T_aBL"] == pytest.approx(true_model.T_aBL, rel=0.03)
            assert entry["c_v"] == pytest.approx(true_model.c_v, rel=0.03)


def test_excitation_measurement_loads_with_the_identification_reader(tmp_path, rx90b, truth):
    result = run_measure_excitation(robot=RX90B, out=tmp_path, repeats=2, seed=5)
    m = load_measurement(result.measurement_path, robot=rx90b)
    assert m.sample_rate_hz == 250.0 and m.period_s == pytest.approx(8.0)
    assert set(np.unique(m.period_index)) == {0, 1, 2, 3} and set(np.unique(m.repeat)) == {0, 1}
    assert m.meta["fourier"]["harmonics"] == 5 and m.meta["fourier"]["omega0"] == pytest.approx(math.pi / 4)
    assert {f"qr{j}" for j in range(1, 7)} <= set(m.frame.columns)
    assert {f"temperature{j}" for j in range(1, 7)} <= set(m.frame.columns)
    samples = to_samples(m)
    assert len(samples) == 2000 and samples.n_averaged == 4 and samples.method.startswith("fourier")
    # the "measured" torque is the truth's inverse dynamics plus friction transients and noise
    predicted = truth.robot.inverse_dynamics(samples.q, samples.qd, samples.qdd)
    residual = np.sqrt(np.mean((samples.tau - predicted) ** 2, axis=0))
    assert np.all(residual < 0.08 * np.sqrt(np.mean(samples.tau**2, axis=0)))


def test_excitation_runs_a_trajectory_file(tmp_path, rx90b):
    period, n_periods, omega0 = 2.0, 4, math.pi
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
    np.testing.assert_allclose(m.frame[[f"qr{j}" for j in range(1, 7)]].to_numpy(), q[:-1])
    assert np.abs(m.q - q[:-1]).max() < 2e-3
    # bad trajectories: another rate, no period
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


def test_seam_measurement_has_the_measured_tcp_path(tmp_path, rx90b):
    result = run_measure_seam(robot=RX90B, seam=SEAMS / "corner_follow.yaml", out=tmp_path)
    m = load_measurement(result.measurement_path, robot=rx90b)
    assert m.meta["experiment"] == "seam" and m.meta["emergency_stop"] is None
    tcp = m.frame[["tcp_x", "tcp_y", "tcp_z"]].to_numpy()
    np.testing.assert_allclose(tcp, rx90b.fk(m.q)[:, :3, 3])
    error = m.frame[["path_error_y", "path_error_z"]].to_numpy()
    # r = 100 mm at 100 mm/s with the head following the seam: above the +-0.1 mm tolerance in the
    # corner (thesis 5.5.2: "already just above the threshold"; here about 0.3 mm), but not wild
    assert 1e-4 < np.abs(error).max() < 1e-3
    assert result.summary["max_abs_path_error_mm"]["lateral"] == pytest.approx(np.abs(error[:, 0]).max() * 1e3)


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
        result = run_measure_seam(robot=RX90B, seam=SEAMS / "corner_follow.yaml", out=tmp_path, seed=seed,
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
    assert truth_document["effects"] == {"thermal": 20.0, "ripple": 0.3, "coulomb": 0.01, "payload_error": 0.1}
    assert truth_document["seed"] == 3 and truth_document["measurement"] == result.measurement_path.name
    assert truth_document["parameters"]["m6"] > truth_document["parameters_without_effects"]["m6"]
    assert len(truth_document["parameters"]) == 82
    json.dumps(truth_document)  # plain JSON


def test_measure_skips_when_up_to_date_and_reruns_for_other_effects(tmp_path):
    first = run_measure_seam(robot=RX90B, seam=SEAMS / "corner_follow.yaml", out=tmp_path)
    again = run_measure_seam(robot=RX90B, seam=SEAMS / "corner_follow.yaml", out=tmp_path)
    assert not first.skipped and again.skipped
    assert again.summary == {k: v for k, v in first.summary.items() if k != "wall_s"}
    other = run_measure_seam(robot=RX90B, seam=SEAMS / "corner_follow.yaml", out=tmp_path, effects="coulomb")
    assert not other.skipped and other.summary["effects"] == {"coulomb": 0.01}
    with pytest.raises(Rx90Error, match="unknown effect"):
        run_measure_seam(robot=RX90B, seam=SEAMS / "corner_follow.yaml", out=tmp_path, effects="gremlins")
