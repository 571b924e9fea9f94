"""Perturbation method (thesis 5.3, 5.4.2): linearisation along the nominal trajectory, the LTV arm.

Identities, not snapshots: the LTV inverse dynamics and the output equation (5.11)-(5.13) agree
with the nonlinear model to second (third) order in the perturbation; the interpolated nominal
torque T0^(N) agrees with the inverse dynamics of the nominal motion between the points; and the
thesis's stated result (5.4.2) on the shipped seams: the LTV closed loop's path error differs
from the nonlinear one's by at most 10 µm (median 2 µm), the joint torques mostly by at most
0.1 % of T_max, and 300 points agree with 600 to 1 µm. Plus the ltv/2 file: written with its
provenance, reused when up to date, and refused when missing, stale or corrupt.
"""

from __future__ import annotations

import warnings

import h5py
import numpy as np
import pytest
import yaml

from rx90.artefacts import load_hdf5_attrs, read_provenance
from rx90.config import load_seam_config
from rx90.errors import Rx90Error
from rx90.model.ltv import perturbation as ltv
from rx90.model.closed_loop import simulate
from rx90.model.seam.geometry import seam_path
from rx90.pipeline.preprocess import (
    check_rows,
    compare_with_nonlinear,
    load_ltv,
    run_preprocess,
    seam_path_error,
    simulate_ltv,
)
from rx90.pipeline.simulate import joint_path

from conftest import ROOT, RX90B

SEAMS = ROOT / "configs" / "seams"


def _reference(robot, name):
    seam = load_seam_config(SEAMS / f"{name}.yaml")
    sp = seam_path(seam)
    q_ref, qd_ref = joint_path(robot, seam, sp)
    return seam, sp, q_ref, qd_ref


@pytest.fixture(scope="module")
def line(rx90b):
    return _reference(rx90b, "line")


@pytest.fixture(scope="module")
def corner(rx90b):
    return _reference(rx90b, "corner_follow")


@pytest.fixture(scope="module")
def line_model(rx90b, line):
    _, sp, q_ref, qd_ref = line
    return ltv.linearise_trajectory(rx90b, t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref)


@pytest.fixture(scope="module")
def corner_model(rx90b, corner):
    _, sp, q_ref, qd_ref = corner
    return ltv.linearise_trajectory(rx90b, t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref)


def _runs(robot, reference, model):
    _, sp, q_ref, qd_ref = reference
    with warnings.catch_warnings():
        warnings.simplefilter("error", ltv.LinearisationWarning)  # within range: no warning
        result = ltv.simulate_perturbation(robot=robot, ltv=model, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref)
    nonlinear = simulate(robot=robot, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref)
    return result, nonlinear


@pytest.fixture(scope="module")
def line_runs(rx90b, line, line_model):
    return _runs(rx90b, line, line_model)


@pytest.fixture(scope="module")
def corner_runs(rx90b, corner, corner_model):
    return _runs(rx90b, corner, corner_model)


# -------------------------------------------------------------------------------- preprocessing


def test_points_sit_on_set_points_and_crowd_where_the_motion_changes(line_model, line):
    _, sp, _, _ = line
    t = line_model.t
    assert line_model.n_points == ltv.DEFAULT_POINTS
    assert t[0] == sp.path.t[0] and t[-1] == sp.path.t[-1]
    knots = np.round((t - sp.path.t[0]) / 0.004)
    np.testing.assert_allclose(t, sp.path.t[knots.astype(int)], atol=0)
    spacing = np.diff(t)
    mid = t[:-1]
    ramp = spacing[(mid >= 1.0) & (mid < 1.25)].mean()  # the ramped-sine acceleration (thesis 5.4)
    cruise = spacing[(mid >= 3.0) & (mid < 4.5)].mean()  # constant speed
    rest = spacing[mid < 0.9].mean()
    assert ramp < cruise / 3 and cruise < rest


def test_state_space_matrices_are_those_of_thesis_5_9_to_5_13(line_model):
    m = line_model
    k = m.n_points // 2
    Minv = np.linalg.inv(m.mass[k])
    np.testing.assert_allclose(m.A_ss[k, :6, :6], 0.0)
    np.testing.assert_allclose(m.A_ss[k, :6, 6:], np.eye(6))
    np.testing.assert_allclose(m.A_ss[k, 6:, :6], -Minv @ m.stiffness[k], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(m.A_ss[k, 6:, 6:], -Minv @ m.damping[k], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(m.B_ss[k, 6:], Minv, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(m.C_ss[k, :, :6], m.tip_jacobian[k])
    np.testing.assert_allclose(m.G_ss[k, :, :6, :6], m.tip_hessian[k])
    assert not np.any(m.C_ss[k, :, 6:]) and not np.any(m.G_ss[k, :, 6:, :]) and not np.any(m.G_ss[k, :, :, 6:])


def _ltv_torque(model, t, q, qd, qdd):
    """The numba LTV inverse dynamics (rotor included back) at time t."""
    matrices, vectors, tau = np.zeros((3, 6, 6)), np.zeros((4, 6)), np.zeros(6)
    i = ltv._locate(model.t, t, 0)
    nominal = model.nominal
    ltv.ltv_interpolate(model.t, model.mass, model.damping, model.stiffness, model.T0, model.T0_rate,
                        nominal.coefficients, nominal.start, nominal.period, nominal.q_ref[0], nominal.q_ref[-1], i,
                        t, matrices, vectors)
    ltv.ltv_inverse_dynamics(matrices, vectors, q, qd, qdd, model.rotor_inertia, tau)
    return tau + model.rotor_inertia @ qdd, matrices


def test_ltv_inverse_dynamics_is_the_nonlinear_one_to_second_order(rx90b, corner_model):
    """(5.5): T0 + M0 dqdd + C0 dqd + K0 dq = T(q0 + dq, ...) + O(d²), at a linearisation point."""
    m = corner_model
    k = int(np.argmax(np.abs(m.qd0).sum(axis=1)))  # moving fast through the blend
    t, q0, qd0, qdd0 = m.t[k], m.q0[k], m.qd0[k], m.qdd0[k]
    rng = np.random.default_rng(3)
    direction = rng.standard_normal((3, 6))
    errors = []
    for scale in (1e-3, 5e-4):
        dq, dqd, dqdd = scale * direction[0], 10 * scale * direction[1], 100 * scale * direction[2]
        tau, matrices = _ltv_torque(m, t, q0 + dq, qd0 + dqd, qdd0 + dqdd)
        exact = rx90b.inverse_dynamics(q0 + dq, qd0 + dqd, qdd0 + dqdd, friction=False)
        errors.append(np.abs(tau - exact).max())
    np.testing.assert_allclose(matrices[0], m.mass[k], rtol=1e-12)
    assert errors[0] < 1e-3 * np.abs(exact).max()
    assert 3.0 < errors[0] / errors[1] < 5.0  # second order: halving d quarters the error


def test_interpolated_nominal_torque_and_tip_follow_the_nominal_motion(rx90b, corner_model, line_model):
    """Cubic Hermite T0^(N), x0^(E) between the points vs inverse dynamics / fk of q0(t) (thesis 5.3)."""
    for m in (corner_model, line_model):
        t = np.linspace(m.t[0], m.t[-1], 4001)
        q0, qd0, qdd0 = m.nominal.motion(t, 2)
        exact_torque = rx90b.inverse_dynamics(q0, qd0, qdd0, friction=False)
        interpolated = m.interpolate(t)
        torque_error = np.abs(interpolated["T0"] - exact_torque) / rx90b.max_joint_torque
        assert np.percentile(torque_error, 99) < 1e-3 and torque_error.max() < 5e-3
        tip_error = np.linalg.norm(interpolated["tcp_position"] - rx90b.fk(q0)[:, :3, 3], axis=1)
        assert tip_error.max() < 0.5e-6
        # the numba interpolation is the numpy one
        for j in (17, 2222):
            tau, _ = _ltv_torque(m, t[j], q0[j], qd0[j], qdd0[j])
            np.testing.assert_allclose(tau, interpolated["T0"][j], rtol=1e-10, atol=1e-9)


def test_output_equation_is_forward_kinematics_to_second_order(rx90b, corner_model):
    """(5.11)-(5.13): x0 + DF dq + 1/2 (D²F dq) dq = fk(q0 + dq) + O(dq³); first order alone is O(dq²)."""
    m = corner_model
    k = m.n_points // 3
    rng = np.random.default_rng(5)
    direction = rng.standard_normal(6)
    errors, first_order_errors = [], []
    for scale in (2e-2, 1e-2):
        q = m.q0[k] + scale * direction
        out = m.tip_output(np.array([m.t[k]]), q[None])
        T = rx90b.fk(q)
        errors.append(np.linalg.norm(out["T_world_tcp"][0, :3, 3] - T[:3, 3]))
        first = m.T_world_tcp[k, :3, 3] + m.tip_jacobian[k, :3] @ (scale * direction)
        first_order_errors.append(np.linalg.norm(first - T[:3, 3]))
        R_error = out["T_world_tcp"][0, :3, :3].T @ T[:3, :3]
        assert np.arccos(np.clip((np.trace(R_error) - 1) / 2, -1, 1)) < 5 * scale**3
    assert errors[0] < 0.05 * first_order_errors[0]
    assert 6.0 < errors[0] / errors[1] < 10.0  # third order
    assert 3.0 < first_order_errors[0] / first_order_errors[1] < 5.0


# -------------------------------------------------------------------------------- LTV versus nonlinear (5.4.2)


def _differences(robot, reference, runs):
    _, sp, _, _ = reference
    result, nonlinear = runs
    return compare_with_nonlinear(robot, sp, result, nonlinear)


@pytest.mark.parametrize("seam", ["line", "corner"])
def test_ltv_path_error_and_torques_match_the_nonlinear_model(rx90b, seam, request):
    reference = request.getfixturevalue(seam)
    result, nonlinear = runs = request.getfixturevalue(f"{seam}_runs")
    assert result.emergency_stop is None and nonlinear.emergency_stop is None
    d = _differences(rx90b, reference, runs)
    assert d["path_error_difference_max_um"] <= 10.0  # thesis 5.4.2: well below 10 µm
    assert d["path_error_difference_median_um"] <= 2.0  # and mostly less than 2 µm
    assert max(d["torque_difference_p95_percent_of_max"]) <= 0.1  # mostly within 0.1 % of T_max
    # the comparison is not trivially passed: the path error itself is tens of µm
    _, sp, _, _ = reference
    rows = check_rows(nonlinear)
    assert np.abs(seam_path_error(rx90b, sp, nonlinear, rows)).max() > 20e-6
    # the LTV TCP is the output equation, consistent with fk of the LTV joint angles
    tcp_fk = rx90b.fk(result.q[rows])[:, :3, 3]
    assert np.abs(result.tcp_position[rows] - tcp_fk).max() < 0.1e-6
    assert result.validity["perturbation_ratio"] < ltv.MAX_PERTURBATION_RATIO
    assert "spring_torque" not in result.signals and "motor_torque" in result.signals


@pytest.mark.parametrize("seam", ["line", "corner"])
def test_300_and_600_points_agree_within_1_um(rx90b, seam, request):
    reference = request.getfixturevalue(seam)
    result_300, _ = request.getfixturevalue(f"{seam}_runs")
    _, sp, q_ref, qd_ref = reference
    fine = ltv.linearise_trajectory(rx90b, t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref, n_points=600)
    result_600 = ltv.simulate_perturbation(robot=rx90b, ltv=fine, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref)
    rows = check_rows(result_300)
    difference = seam_path_error(rx90b, sp, result_300, rows) - seam_path_error(rx90b, sp, result_600, rows)
    assert np.linalg.norm(difference, axis=1).max() < 1e-6


def test_large_perturbations_warn(rx90b, line, line_model, monkeypatch):
    _, sp, q_ref, qd_ref = line
    short = slice(0, 400)  # the first 1.6 s (the model belongs to the whole line: use its arm directly)
    base = simulate(robot=rx90b, q_ref=q_ref[short], t_ref=sp.path.t[short], qd_ref=qd_ref[short],
                    arm=line_model.arm())
    result = ltv.LTVSimulationResult(t=base.t, signals=base.signals, emergency_stop=None, robot=rx90b, ltv=line_model)
    numbers = ltv.validity(result)
    assert 0 < numbers["perturbation_ratio"] < ltv.MAX_PERTURBATION_RATIO
    # a perturbation 100 times larger in the output equation: the second-order term grows linearly
    q0 = line_model.nominal.motion(result.t, 0)[0]
    big = line_model.tip_output(result.t, q0 + 100 * (result.q - q0))
    small = result.tip
    ratio_small = np.max(small["second_order"] / np.maximum(small["first_order"], 1e-30))
    ratio_big = np.max(big["second_order"] / np.maximum(big["first_order"], 1e-30))
    assert ratio_big > 50 * ratio_small
    monkeypatch.setattr(ltv, "MAX_PERTURBATION_RATIO", 0.1 * numbers["perturbation_ratio"])
    with pytest.warns(ltv.LinearisationWarning, match="range of the linearisation"):
        ltv.simulate_perturbation(robot=rx90b, ltv=line_model, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref,
                                  duration=float(sp.path.t[399]))


def test_the_ltv_arm_refuses_what_it_cannot_run(rx90b, line, line_model):
    _, sp, q_ref, qd_ref = line
    with pytest.raises(Rx90Error, match="extra-torque"):
        simulate(robot=rx90b, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, arm=line_model.arm(),
                 extra_torque=lambda t, q, qd: np.zeros(6))
    with pytest.raises(Rx90Error, match="another nominal trajectory"):
        ltv.simulate_perturbation(robot=rx90b, ltv=line_model, q_ref=q_ref[:-1], t_ref=sp.path.t[:-1],
                                  qd_ref=qd_ref[:-1])
    heavier = rx90b.with_parameters(rx90b.parameters * np.where(np.arange(rx90b.n_parameters) == 50, 1.1, 1.0))
    with pytest.raises(Rx90Error, match="another robot model"):
        ltv.simulate_perturbation(robot=heavier, ltv=line_model, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref)


def test_the_cached_loop_is_keyed_on_the_engine_sources():
    """numba checks only ltv.py's stamp; the engine digest in the loop's closure keys its cache."""
    from rx90.model.ltv import discrete

    for kernel in (ltv._ltv_loop, discrete.discrete_loop, discrete.sliding_table):
        cells = [c.cell_contents for c in kernel.py_func.__closure__]
        assert ltv._kernel_sources_digest() in cells


# -------------------------------------------------------------------------------- the ltv/2 file


@pytest.fixture(scope="module")
def preprocessed(tmp_path_factory):
    out = tmp_path_factory.mktemp("ltv")
    return out, run_preprocess(seam_path_file=SEAMS / "line.yaml", robot_path=RX90B, out=out)


def test_preprocess_writes_ltv_2_with_provenance_and_skips_when_up_to_date(preprocessed, rx90b, line, line_model):
    out, first = preprocessed
    _, sp, q_ref, qd_ref = line
    assert first.path == out / "line.ltv.h5" and not first.skipped
    prov = read_provenance(first.path)
    assert prov.schema == "ltv/2" and prov.command == "rx90 preprocess"
    assert prov.extra["nominal_sha256"] == ltv.nominal_hash(sp.path.t, q_ref, qd_ref)
    assert prov.extra["model_sha256"] == ltv.model_hash(rx90b)
    assert any(k.endswith("line.yaml") for k in prov.inputs) and prov.config_sha256
    attrs = load_hdf5_attrs(first.path)
    assert attrs["matrices/K0"]["units"] == "N m/rad"
    with h5py.File(first.path) as handle:
        assert handle["state_space/A"].shape == (300, 12, 12) and handle["state_space/G"].shape == (300, 6, 12, 12)
    again = run_preprocess(seam_path_file=SEAMS / "line.yaml", robot_path=RX90B, out=out)
    assert again.skipped and again.summary["points"] == 300
    model = load_ltv(first.path, ltv.nominal_hash(sp.path.t, q_ref, qd_ref), robot=rx90b)
    for name in ("t", "mass", "T0", "T0_rate", "tip_hessian"):
        np.testing.assert_array_equal(getattr(model, name), getattr(line_model, name))
    assert model.tensors["mass"].shape == (300, 6, 6, 68) and model.parameter_names[-1] == "k_c"


def test_contracting_the_tensors_equals_a_fresh_linearisation(rx90b, corner, corner_model):
    """Issue 18 (1): M0, C0, K0, T0 and dT0/dt are linear in the parameters along the nominal, so a
    perturbed parameter set is a contraction; it equals linearising again with it at the same points."""
    _, sp, q_ref, qd_ref = corner
    model = ltv.linearise_trajectory(rx90b, t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref, times=corner_model.t[::6],
                                     tensors=True)
    rng = np.random.default_rng(7)
    p = rx90b.parameters.copy()
    P = ltv.n_rigid_parameters(rx90b)
    p[:P] *= 1.0 + 0.2 * rng.standard_normal(P)  # every link, motor and spring parameter moved
    perturbed = rx90b.with_parameters(p)
    contracted = model.with_parameters(perturbed)
    fresh = ltv.linearise_trajectory(perturbed, t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref, times=model.t)
    for name in ("mass", "damping", "stiffness", "T0", "T0_rate", "rotor_inertia"):
        a, b = getattr(contracted, name), getattr(fresh, name)
        assert np.abs(a - b).max() <= 1e-10 * np.abs(b).max(), name
        assert np.abs(getattr(model, name) - b).max() > 1e-3 * np.abs(b).max(), name  # it did change
    assert contracted.model_sha256 == fresh.model_sha256
    np.testing.assert_array_equal(contracted.tip_hessian, model.tip_hessian)
    assert model.with_parameters(rx90b) is model
    with pytest.raises(Rx90Error, match="no per-parameter tensors"):
        corner_model.with_parameters(perturbed)


def test_vectorised_tip_terms_are_the_robot_s(rx90b, corner):
    _, _, q_ref, _ = corner
    pose, J, H = ltv.tip_terms(rx90b, q_ref[::400])
    for k, q in enumerate(q_ref[::400]):
        J_ref, H_ref = rx90b.tip_derivatives(q)
        np.testing.assert_allclose(J[k], J_ref, atol=1e-14)
        np.testing.assert_allclose(H[k], H_ref, atol=1e-14)
        np.testing.assert_allclose(pose[k], rx90b.fk(q), atol=1e-14)


def test_simulate_ltv_from_the_file_with_check(preprocessed, rx90b, line, line_runs):
    _, first = preprocessed
    seam, sp, q_ref, qd_ref = line
    result = simulate_ltv(rx90b, seam, sp, q_ref, qd_ref, ltv_file=first.path, check=True)
    np.testing.assert_array_equal(result.q, line_runs[0].q)  # the file holds the same model
    check = result.check
    assert check["path_error_difference_max_um"] <= 10.0 and check["nonlinear_simulate_s"] > 0
    assert {"t", "q", "q_ref", "joint_error", "motor_torque"} <= {"t", *result.signals}


def test_missing_stale_and_corrupt_ltv_files_are_refused(preprocessed, rx90b, line, tmp_path):
    _, first = preprocessed
    seam, sp, q_ref, qd_ref = line
    expected = ltv.nominal_hash(sp.path.t, q_ref, qd_ref)
    with pytest.raises(Rx90Error, match="no LTV file.*rx90 preprocess"):
        load_ltv(tmp_path / "absent.ltv.h5", expected)
    # stale: the seam's speed changed, so did the nominal trajectory
    data = yaml.safe_load((SEAMS / "line.yaml").read_text())
    data["speed"] = "120 mm/s"
    faster_file = tmp_path / "line.yaml"
    faster_file.write_text(yaml.safe_dump(data))
    faster = load_seam_config(faster_file)
    sp_fast = seam_path(faster)
    q_fast, qd_fast = joint_path(rx90b, faster, sp_fast)
    with pytest.raises(Rx90Error, match="stale: linearised along another nominal trajectory"):
        load_ltv(first.path, ltv.nominal_hash(sp_fast.path.t, q_fast, qd_fast))
    with pytest.raises(Rx90Error, match="stale"):
        simulate_ltv(rx90b, faster, sp_fast, q_fast, qd_fast, ltv_file=first.path)
    # another robot model with the same kinematics (identified parameters changed): contracted, not refused
    heavier = rx90b.with_parameters(rx90b.parameters * np.where(np.arange(rx90b.n_parameters) == 50, 1.1, 1.0))
    contracted = load_ltv(first.path, expected, robot=heavier)
    assert contracted.model_sha256 == ltv.model_hash(heavier) != ltv.model_hash(rx90b)
    # stale: other kinematics (a longer tool)
    data = yaml.safe_load(RX90B.read_text())
    data["tool"]["T_flange_tool"]["xyz"][2] = float(data["tool"]["T_flange_tool"]["xyz"][2]) + 0.01
    longer = tmp_path / "longer_tool.yaml"
    longer.write_text(yaml.safe_dump(data))
    from rx90.model.arm.robot import load_robot
    with pytest.raises(Rx90Error, match="stale: linearised for another robot"):
        load_ltv(first.path, expected, robot=load_robot(longer))
    # an ltv/1 file (before the per-parameter tensors) is refused with the reason
    old = tmp_path / "old.ltv.h5"
    old.write_bytes(first.path.read_bytes())
    with h5py.File(old, "a") as handle:
        handle.attrs["rx90.schema"] = "ltv/1"
    with pytest.raises(Rx90Error, match="ltv/1 file .no per-parameter tensors.*preprocess"):
        load_ltv(old, expected)
    # corrupt: truncated
    truncated = tmp_path / "truncated.ltv.h5"
    truncated.write_bytes(first.path.read_bytes()[: first.path.stat().st_size // 2])
    with pytest.raises(Rx90Error, match="corrupt"):
        load_ltv(truncated, expected)
    # corrupt: a stored reference that does not hash to its recorded value
    tampered = tmp_path / "tampered.ltv.h5"
    tampered.write_bytes(first.path.read_bytes())
    with h5py.File(tampered, "a") as handle:
        handle["reference/q_ref"][10, 1] += 1e-6
    with pytest.raises(Rx90Error, match="corrupt: the stored reference"):
        load_ltv(tampered, expected)
    # corrupt: non-finite matrices, a missing dataset
    for name, damage in (("nan", lambda h: h["matrices/M0"].__setitem__((3, 0, 0), np.nan)),
                         ("missing", lambda h: h.__delitem__("matrices/C0"))):
        broken = tmp_path / f"{name}.ltv.h5"
        broken.write_bytes(first.path.read_bytes())
        with h5py.File(broken, "a") as handle:
            damage(handle)
        with pytest.raises(Rx90Error, match="non-finite|missing required dataset"):
            load_ltv(broken, expected)
    garbage = tmp_path / "garbage.ltv.h5"
    garbage.write_bytes(b"not an hdf5 file at all" * 10)
    with pytest.raises(Rx90Error, match="corrupt"):
        load_ltv(garbage, expected)


def test_the_ltv_arm_runs_with_elastic_transmissions(rx90b, line, line_model):
    """The engine's elastic joints (two-mass, rotor on the motor side) plug in unchanged."""
    _, sp, q_ref, qd_ref = line
    elastic = {"joint_stiffness": [0.0, 2e5, 1e5, 0.0, 0.0, 0.0], "joint_damping": [0.0, 50.0, 30.0, 0.0, 0.0, 0.0],
               "duration": 6.0}
    result = ltv.simulate_perturbation(robot=rx90b, ltv=line_model, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref,
                                       **elastic)
    nonlinear = simulate(robot=rx90b, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, **elastic)
    rigid = simulate(robot=rx90b, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, duration=6.0)
    assert np.abs(nonlinear.q - rigid.q).max() > 1e-4  # the transmissions matter
    assert np.abs(result.q - nonlinear.q).max() < 1e-6
    assert compare_with_nonlinear(rx90b, sp, result, nonlinear)["path_error_difference_max_um"] < 1.0


# -------------------------------------------------------------------------------- the discrete loop (issue 32)


def _rk4_response(A, B, u, h, steps=2000):
    """x(h) of x' = A x + B u from x(0) = 0 for each column of u, by classical RK4 in ``steps`` steps."""
    x = np.zeros((A.shape[0], u.shape[1]))
    dt = h / steps
    f = lambda y: A @ y + B @ u  # noqa: E731
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_the_zero_order_hold_is_the_exact_solution_over_the_control_period(line_model):
    """Phi, Gamma of (5.7)-(5.10) over h against a fine RK4 of the held system, and Gamma = A^-1 (Phi - I) B."""
    from rx90.model.ltv.discrete import discretise

    h = 2.5e-4
    d = discretise(line_model.t, line_model.mass, line_model.damping, line_model.stiffness, h)
    assert d["Phi"].shape == (line_model.n_points - 1, 12, 12) and d["Gamma"].shape == (line_model.n_points - 1, 12, 6)
    for i in (0, line_model.n_points // 2, line_model.n_points - 2):
        M = 0.5 * (line_model.mass[i] + line_model.mass[i + 1])
        C = 0.5 * (line_model.damping[i] + line_model.damping[i + 1])
        K = 0.5 * (line_model.stiffness[i] + line_model.stiffness[i + 1])
        A = np.block([[np.zeros((6, 6)), np.eye(6)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
        B = np.vstack([np.zeros((6, 6)), np.linalg.inv(M)])
        # free response: the columns of Phi; forced response to unit torques: the columns of Gamma
        free = np.eye(12)
        x = free.copy()
        dt = h / 2000
        for _ in range(2000):
            k1 = A @ x
            k2 = A @ (x + 0.5 * dt * k1)
            k3 = A @ (x + 0.5 * dt * k2)
            k4 = A @ (x + dt * k3)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        assert np.allclose(d["Phi"][i], x, rtol=1e-9, atol=1e-12)
        forced = _rk4_response(A, B, np.eye(6), h)
        assert np.allclose(d["Gamma"][i], forced, rtol=1e-8, atol=1e-9 * np.abs(forced).max())
        assert np.allclose(A @ d["Gamma"][i], (d["Phi"][i] - np.eye(12)) @ B, rtol=1e-8,
                           atol=1e-10 * np.abs(B).max())
        assert np.allclose(d["accel_state"][i], A[6:], rtol=1e-12) and np.allclose(d["accel_input"][i], B[6:])


def test_the_linearised_sliding_friction_is_the_law_to_first_order(rx90b, line, line_model):
    """The table's slope is the steady sliding law's derivative (central differences), its torque the law's,
    and LuGre's lag term the bristle lag of (3.70a) integrated along a ramp."""
    from rx90.model.closed_loop import build_closed_loop
    from rx90.model.closed_loop.blocks import FR_C0, FR_C1
    from rx90.model.closed_loop.kernels import asperity_level, friction_state, model_friction, presliding_relax
    from rx90.model.ltv.discrete import sliding_friction, sliding_table

    loop = build_closed_loop(rx90b, settings=rx90b.controller_settings(), presliding="lugre", q0=line[2][0],
                             qd0=np.zeros(6))
    pf = loop.params[loop.block_index("friction")]
    for m in range(7):
        for w in (0.02, 0.1, -0.3):
            torque, slope, g = sliding_friction(pf, m, w)
            z_ss = np.sign(w) * g / pf[FR_C0, m]
            state = friction_state(z_ss)
            g_law, term = asperity_level(pf, m, w)
            assert np.isclose(g, g_law, rtol=1e-14)
            law, _ = model_friction(pf, m, w, state, g_law, term)  # bristles at rest on z_ss: dz/dt = 0
            assert np.isclose(torque, law, rtol=1e-12, atol=1e-12)
            eps = 1e-6 * abs(w)
            numeric = (sliding_friction(pf, m, w + eps)[0] - sliding_friction(pf, m, w - eps)[0]) / (2 * eps)
            assert np.isclose(slope, numeric, rtol=1e-5, atol=1e-9)
    # the lag: LuGre along a slow ramp w(t) = w0 + a t relaxed tick by tick vs the table's first-order torque
    m, w0, a, h = 0, 0.05, 0.5, 2.5e-5
    state = friction_state(np.sign(w0) * asperity_level(pf, m, w0)[0] / pf[FR_C0, m])
    g_prev = asperity_level(pf, m, w0)[0]
    for k in range(1, 4001):  # 0.1 s: many relaxation times g / (c0 w)
        w = w0 + a * k * h
        g, term = asperity_level(pf, m, w)
        presliding_relax(pf, m, state, (w - 0.5 * a * h) * h, g_prev, g)
        g_prev = g
    law, _ = model_friction(pf, m, w, state, g, term)
    steady, _, _ = sliding_friction(pf, m, w)
    level_rate = -term / w * a
    lag = level_rate * (pf[FR_C1, m] - g / w) / pf[FR_C0, m]
    assert abs(law - steady) > 10 * abs(law - steady - lag)  # the lag term takes most of the difference
    # the table at the knots: usable only where the bristles relax within SLIDING_RELAXATION_TIME, one sign
    nominal = line_model.nominal
    n_knots = nominal.coefficients.shape[1] + 1
    table = np.zeros((n_knots, 4, 7))
    usable = np.zeros((n_knots - 1, 7), np.int8)
    sliding_table(pf, nominal.coefficients, nominal.start, nominal.period, n_knots, table, usable)
    w_knots = nominal.motion(nominal.t_ref, 1)[1] @ pf[13:19]  # rows FR_CT..: C^T
    assert not usable[:200].any()  # the seam's rest before the motion: the full law
    assert usable.any(axis=0)[:4].all()
    both = usable.astype(bool)
    assert np.all(w_knots[:-1][both] * w_knots[1:][both] > 0)


def test_the_discrete_loop_is_within_1_um_of_the_nonlinear_model_and_flags_its_path(rx90b, line, line_runs):
    """One LTV run of the line on the discrete loop: within 1 µm (peak) of the nonlinear run (issue 32)."""
    result, nonlinear = line_runs
    assert result.validity["scheme"] == "discrete" and result.validity["saturated_ticks"] == 0
    assert 0.0 < result.validity["full_friction_fraction"] < 0.5  # sliding on the table, rest and reversals on the law
    d = _differences(rx90b, line, line_runs)
    assert d["path_error_difference_max_um"] < 1.0
    assert d["path_error_difference_median_um"] < 0.2
    assert np.abs(result.q - nonlinear.q).max() < 5e-6


def test_the_discrete_loop_runs_the_cascade_s_own_kernels(rx90b, line, line_model):
    """Replaying the recorded arm outputs through the engine's generic controller dispatch gives the
    discrete loop's controller signals bit for bit (its kernels in fixed order are the cascade's)."""
    from rx90.model.closed_loop.kernels import controller_tick

    class Capturing(ltv.LTVArm):
        def run(self, loop, bus, *args):
            self.start = (loop, loop.params.copy(), loop.states.copy(), bus.copy(), args)
            return super().run(loop, bus, *args)

    _, sp, q_ref, qd_ref = line
    arm = Capturing(line_model)
    result = ltv.simulate_perturbation(robot=rx90b, ltv=line_model, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref,
                                       arm=arm, duration=3.0)
    assert result.validity["scheme"] == "discrete"
    loop, params, states, bus, args = arm.start
    table, noise_table = args[6], args[7]
    rows = {name: loop.row(signal) for name, signal in (("motor_torque", "drive_torque.motor_torque"),
                                                          ("current", "amplifier.current"),
                                                          ("velocity_command", "position_loop.velocity_command"))}
    q_row, qd_row = loop.row("arm.q"), loop.row("arm.qd")
    for k in range(result.t.size):
        bus[q_row, :6] = result.q[k]
        bus[qd_row, :6] = result.qd[k]
        assert controller_tick(k, loop.schedule, bus, loop.ports, params, states, table, noise_table) < 0
        for name, row in rows.items():
            assert np.array_equal(bus[row, :6], result.signals[name][k]), (name, k)


def test_the_discrete_loop_counts_saturation_and_falls_back_where_it_cannot_run(rx90b, line, line_model):
    _, sp, q_ref, qd_ref = line
    kwargs = {"q_ref": q_ref, "t_ref": sp.path.t, "qd_ref": qd_ref, "duration": 1.6, "warn": False}
    base = ltv.simulate_perturbation(robot=rx90b, ltv=line_model, **kwargs)
    limit = 0.5 * np.abs(base.signals["current"]).max(axis=0) + 1e-3
    clipped = ltv.simulate_perturbation(robot=rx90b, ltv=line_model, controller={"max_current": limit}, **kwargs)
    assert clipped.validity["scheme"] == "discrete" and clipped.validity["saturated_ticks"] > 0
    lsb = np.asarray(rx90b.controller_settings().current_lsb, float)  # the DAC rounds after the clip
    assert np.all(np.abs(clipped.signals["current_command"]) <= limit + 0.5 * lsb + 1e-12)
    substeps = ltv.simulate_perturbation(robot=rx90b, ltv=line_model, substeps=2, **kwargs)
    assert substeps.validity["scheme"] == "ros2" and substeps.validity["saturated_ticks"] == -1
    asked = ltv.simulate_perturbation(robot=rx90b, ltv=line_model, arm=line_model.arm(scheme="ros2"), **kwargs)
    assert asked.validity["scheme"] == "ros2"
    # both loops integrate the same closed loop: the discrete one's exact hold against ROS2's second order
    assert np.abs(asked.q - base.q).max() < 2e-6
    with pytest.raises(Rx90Error, match="scheme"):
        line_model.arm(scheme="euler")


# -------------------------------------------------------------------------------- speed-scaled (issue 18)


@pytest.mark.parametrize("seam", ["line", "corner"])
def test_the_speed_scaled_reference_is_the_seam_reference(rx90b, seam, request):
    """q(s) and q'(s) ṡ from one path linearisation reproduce the per-set-point IK reference."""
    from rx90.model.seam import speed

    config, sp, q_ref, qd_ref = request.getfixturevalue(seam)
    path = speed.linearise_path(rx90b, config, n_points=40)
    sp_v, q_v, qd_v = speed.speed_reference(path, rx90b, config.speed)
    np.testing.assert_array_equal(sp_v.path.t, sp.path.t)
    np.testing.assert_allclose(sp_v.path.distance, sp.path.distance, atol=1e-12)
    np.testing.assert_allclose(sp_v.R_world_seam, sp.R_world_seam, atol=1e-9)
    assert np.abs(q_v - q_ref).max() < 1e-9 and np.abs(qd_v - qd_ref).max() < 1e-6


@pytest.mark.parametrize("speed_mm_s", [40.0, 1000.0])
def test_speed_scaled_ltv_matches_the_nonlinear_model_at_the_slowest_and_fastest_speed(rx90b, tmp_path, speed_mm_s):
    """Issue 18 (3): geometry terms from s, velocity terms scaled by ṡ², no dynamics call per speed;
    thesis 5.4.2's criterion against the nonlinear model on the same reference at both ends of a sweep."""
    from rx90.model.seam import speed
    from test_bands import short_line

    seam = load_seam_config(short_line(tmp_path))
    path = speed.linearise_path(rx90b, seam)
    sp, q_ref, qd_ref = speed.speed_reference(path, rx90b, speed_mm_s * 1e-3)
    model = speed.speed_ltv_model(path, rx90b, sp, q_ref, qd_ref)
    exact = ltv.linearise_trajectory(rx90b, t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref, times=sp.path.t[::97])
    rows = np.searchsorted(model.t, exact.t)
    for name in ("mass", "damping", "stiffness", "T0"):  # the s-tables against Pinocchio at the same instants
        scale = np.abs(getattr(exact, name)).max()
        assert np.abs(getattr(model, name)[rows] - getattr(exact, name)).max() < 2e-4 * scale, name
    with warnings.catch_warnings():
        warnings.simplefilter("error", ltv.LinearisationWarning)
        result = ltv.simulate_perturbation(robot=rx90b, ltv=model, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref)
    nonlinear = simulate(robot=rx90b, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref)
    d = compare_with_nonlinear(rx90b, sp, result, nonlinear)
    assert d["path_error_difference_max_um"] <= 10.0 and d["path_error_difference_median_um"] <= 2.0
    assert max(d["torque_difference_p95_percent_of_max"]) <= 0.1


def test_the_speeds_of_a_sweep_share_the_rest_before_the_motion(rx90b, tmp_path):
    """SharedStart: a second speed goes on from the first one's state at rest, as if it had run from t = 0;
    a run whose loop differs (quantisation off) does not take it."""
    import dataclasses

    from rx90.model.seam import speed
    from test_bands import short_line

    seam = load_seam_config(short_line(tmp_path, profile={"acceleration_time": "0.25 s", "rest_before": "0.5 s",
                                                           "rest_after": "0.2 s"}))
    path = speed.linearise_path(rx90b, seam, n_points=40)
    speed.run_at_speed(rx90b, seam, path, 0.2)  # integrates the rest once and keeps the state at its end
    shared = path.start
    assert shared.ticks == round((0.5 - speed.START_CLEARANCE_SETPOINTS / seam.rate_hz) / 2.5e-4) and shared.reused == 0
    second = speed.run_at_speed(rx90b, seam, path, 0.3)
    assert shared.reused == 1
    fresh = dataclasses.replace(path, start=None)  # a shared start of its own: the first run goes from t = 0
    alone = speed.run_at_speed(rx90b, seam, fresh, 0.3)
    assert fresh.start.reused == 0
    for column in ["error_y", "error_z"] + [f"tau{j}" for j in range(1, 7)] + [f"q{j}" for j in range(1, 7)]:
        a, b = second.table[column].to_numpy(), alone.table[column].to_numpy()
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max() + 1e-15, column
    reference = speed.speed_reference(path, rx90b, 0.25)
    model = speed.speed_ltv_model(path, rx90b, *reference)
    ltv.simulate_perturbation(robot=rx90b, ltv=model, q_ref=reference[1], t_ref=reference[0].path.t,
                              qd_ref=reference[2], quantisation=False, warn=False)
    assert shared.reused == 1  # another controller (no quantisation): integrated from t = 0


def test_an_ltv_sweep_of_rx90_simulate_scales_one_path_linearisation(tmp_path):
    """``rx90 simulate --method ltv --speed a,b``: one path linearisation, the nonlinear sweep's answers."""
    from rx90.pipeline.simulate import run_simulate
    from test_bands import short_line

    seam = short_line(tmp_path)
    speeds = [100.0, 400.0]
    fast = run_simulate(seam_path_file=seam, robot_path=RX90B, out=tmp_path / "ltv", method="ltv", speeds_mm_s=speeds)
    slow = run_simulate(seam_path_file=seam, robot_path=RX90B, out=tmp_path / "nl", speeds_mm_s=speeds)
    for a, b in zip(fast.runs, slow.runs):
        assert a.summary["method"] == "ltv" and a.summary["within_tolerance"] == b.summary["within_tolerance"]
        for axis in "yz":
            assert abs(a.summary[f"max_abs_error_{axis}_mm"] - b.summary[f"max_abs_error_{axis}_mm"]) < 1e-3  # 1 µm
