"""Masing pre-sliding with non-local memory (the closed loop's ``presliding="masing"``).

The kernel's state update against the closed forms of Masing's rules on LuGre's outer curve,
and the closed loop with it.
"""

import numpy as np
import pytest

import rx90.model.closed_loop as cl
from rx90.model.friction import laws

from rx90.model.closed_loop import kernels

from rx90.model.closed_loop import blocks

C0, G = 2.0e4, 4.0  # N·m/rad, N·m: z_ss = 2e-4 rad
ZSS = G / C0


def _travel(path, state=None):
    """The bristle state along a piecewise-linear path of positions [rad], one kernel call per leg."""
    state = kernels.friction_state() if state is None else state
    out = [state[blocks.FZ_Z]]
    for a, b in zip(path[:-1], path[1:]):
        kernels._masing_relax(C0, state, b - a, G, G)
        out.append(state[blocks.FZ_Z])
    return np.array(out), state


def _fine(points, n=400):
    """The path through ``points`` in n small steps per leg."""
    legs = [np.linspace(a, b, n + 1)[1:] for a, b in zip(points[:-1], points[1:])]
    return np.concatenate([[points[0]], *legs])


def test_virgin_curve_is_lugres_exponential():
    x = np.linspace(0.0, 5 * ZSS, 60)
    z, _ = _travel(x)
    np.testing.assert_allclose(z, ZSS * (1.0 - np.exp(-x / ZSS)), rtol=1e-12, atol=1e-18)  # (3.77)
    lugre = [0.0]
    for a, b in zip(x[:-1], x[1:]):
        lugre.append(laws.lugre_relax(C0, lugre[-1], b - a, G, G))
    np.testing.assert_allclose(z, lugre, rtol=1e-12, atol=1e-18)


def test_reversal_branch_is_the_virgin_curve_doubled_and_unloads_at_c0():
    top = 3 * ZSS
    z_top = ZSS * (1.0 - np.exp(-top / ZSS))
    back = np.linspace(0.0, 4 * ZSS, 50)
    z, _ = _travel(np.concatenate([[0.0], top - back]))
    # Masing's first rule: z = z_top - 2 v(d / 2), v the virgin curve
    expected = z_top - 2.0 * ZSS * (1.0 - np.exp(-back / (2.0 * ZSS)))
    # until it meets the outer curve at -z_top, LuGre's exponential after it
    on_branch = expected > -z_top
    np.testing.assert_allclose(z[1:][on_branch], expected[on_branch], rtol=1e-10, atol=1e-16)
    # unloading stiffness dz/dx at the reversal: 1 (c0, the virgin curve's); LuGre's is 1 + z/z_ss
    s = kernels.friction_state()
    kernels._masing_relax(C0, s, top, G, G)
    dx = 1e-4 * ZSS
    kernels._masing_relax(C0, s, -dx, G, G)
    assert (z_top - s[blocks.FZ_Z]) / dx == pytest.approx(1.0, rel=1e-3)
    lugre = laws.lugre_relax(C0, z_top, -dx, G, G)
    assert (z_top - lugre) / dx == pytest.approx(1.0 + z_top / ZSS, rel=1e-3)
    # past the meeting point, tangentially, the outer curve: LuGre's relaxation from -z_top
    target = z_top - 2.0 * ZSS
    meet = -2.0 * ZSS * np.log((-z_top - target) / (z_top - target))
    after = back[~on_branch] - meet
    np.testing.assert_allclose(z[1:][~on_branch], -ZSS + (ZSS - z_top) * np.exp(-after / ZSS), rtol=1e-10)


def test_an_inner_loop_closes_and_is_wiped_out():
    """Masing's second rule: after an inner loop closes at its start, the motion goes on as if it never happened."""
    big = [0.0, 3 * ZSS, 0.5 * ZSS, 2.5 * ZSS]
    inner = [0.0, 3 * ZSS, 0.5 * ZSS, 1.5 * ZSS, 1.0 * ZSS, 2.5 * ZSS]
    z_big, s_big = _travel(_fine(big))
    z_inner, s_inner = _travel(_fine(inner))
    assert z_inner[-1] == pytest.approx(z_big[-1], rel=1e-9)
    # the inner loop returned exactly to its reversal point: the state at x = 1.5 z_ss twice
    z_loop, _ = _travel(np.array([0.0, 3 * ZSS, 0.5 * ZSS, 1.5 * ZSS, 1.0 * ZSS, 1.5 * ZSS]))
    assert z_loop[-1] == pytest.approx(z_loop[-3], rel=1e-12)
    assert z_loop[-2] < z_loop[-1]
    # memory: both runs remember one reversal (the one at 0.5 z_ss) on the way up to the first
    assert s_big[blocks.FZ_COUNT] == s_inner[blocks.FZ_COUNT] == 2
    # back beyond the first reversal: all loops closed, the virgin curve again
    z_on, s_on = _travel(np.array([2.5 * ZSS, 4 * ZSS]), s_inner)
    assert z_on[-1] == pytest.approx(ZSS * (1.0 - np.exp(-4.0)), rel=1e-9)
    assert s_on[blocks.FZ_COUNT] == 0


def test_one_step_equals_many_steps():
    """Each piece is exact for a constant level: a step that closes loops is split at the closures."""
    points = [0.0, 3 * ZSS, 0.5 * ZSS, 1.5 * ZSS, 1.0 * ZSS, 4.0 * ZSS, -2 * ZSS]
    coarse, _ = _travel(np.array(points))
    fine, _ = _travel(_fine(points, 997))
    np.testing.assert_allclose(coarse, fine[::997], rtol=1e-9, atol=1e-15)


def test_deep_dithering_stays_bounded():
    """More nested reversals than the memory holds: the innermost loops are forgotten, z stays inside the outer curve."""
    rng = np.random.default_rng(3)
    path = np.cumsum(rng.normal(0.0, 0.3 * ZSS, 3000))
    z, s = _travel(path)
    assert np.all(np.abs(z) <= ZSS * (1 + 1e-12))
    assert 0 <= s[blocks.FZ_COUNT] <= blocks.MASING_DEPTH
    # a shrinking dither (nested loops) remembers at most MASING_DEPTH reversals
    amplitudes = ZSS * 0.9 ** np.arange(40)
    nested = np.concatenate([[0.0], *[[a, -a] for a in amplitudes]])
    _, s = _travel(nested)
    assert s[blocks.FZ_COUNT] <= blocks.MASING_DEPTH


# -------------------------------------------------------------------------------- the closed loop with it


@pytest.fixture(scope="module")
def pose():
    """The thesis line's start pose (joint 4 away from any limit, the wrist bent)."""
    from rx90.model.seam.cartesian import joint_reference, thesis_straight_line

    from rx90.model.arm.robot import load_robot
    from conftest import RX90B

    robot = load_robot(RX90B)
    return robot, joint_reference(robot, thesis_straight_line())[0][0]


def _zss_at_rest(robot, q0):
    """z_ss = g(0) / c0 per friction model [rad]: the bristle state a start from rest tends to (3.77)."""
    loop = cl.build_closed_loop(robot, presliding="masing", q0=q0)
    pf = loop.params[loop.block_index("friction")]
    return np.array([kernels.asperity_level(pf, m, 0.0)[0] / pf[blocks.FR_C0, m] for m in range(len(robot.friction.model_keys))])


def _model_coordinates(robot, joint_values):
    """Friction model coordinates C x (thesis 3.49: x7 = x5 + x6) of joint values (N, 6)."""
    return joint_values @ np.asarray(robot.friction.coupling_matrix, float).T


def test_closed_loop_without_reversals_is_lugre(pose):
    """Every joint accelerating uniformly from rest: no model coordinate ever reverses, so Masing never
    leaves its outer curve, LuGre's (3.70, 3.77), and the closed loops agree to rounding."""
    robot, q0 = pose
    t = np.arange(0.0, 0.3, 0.004)
    acceleration = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])  # rad/s²: joints 5, 6 the same way, so q7 too
    q_ref = q0 + 0.5 * t[:, None] ** 2 * acceleration
    qd_ref = t[:, None] * acceleration
    runs = {p: cl.simulate(robot=robot, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, presliding=p) for p in ("lugre", "masing")}
    for result in runs.values():
        assert result.emergency_stop is None
        w = _model_coordinates(robot, result.qd)
        x = _model_coordinates(robot, result.q)
        # the premise: after the start from rest every model moves forwards, sample by sample
        assert np.all(w[1:] > 0.0) and np.all(np.diff(x, axis=0) > 0.0)
    lugre, masing = runs["lugre"], runs["masing"]
    # the bristles went deep along the virgin curve (then the Stribeck fall of g lowers z_ss): not a trivial match
    zss = _zss_at_rest(robot, q0)
    z = lugre.signals["presliding_state"]
    assert np.all(z.max(axis=0) > 0.4 * zss) and np.abs(lugre.friction_torque).max() > 1.0
    np.testing.assert_allclose(masing.q, lugre.q, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(masing.friction_torque, lugre.friction_torque, rtol=1e-12,
                               atol=1e-12 * np.abs(lugre.friction_torque).max())
    np.testing.assert_allclose(masing.signals["presliding_state"], z, rtol=1e-12, atol=1e-12 * np.abs(z).max())


def _unloading(result, joint, model, zss, reversal_times, span=0.1):
    """At each reversal of joint ``joint`` near ``reversal_times``: (z_rev / z_ss, the secant dz/dx over
    the first ``span`` z_ss of travel back, that travel / z_ss, the friction torque's secant dT/dx)."""
    x = result.q[:, joint]
    z = result.signals["presliding_state"][:, model]
    torque = result.friction_torque[:, joint]
    out = []
    for i, t_rev in enumerate(reversal_times):
        near = np.flatnonzero(np.abs(result.t - t_rev) < 0.2)
        k = near[np.argmax(x[near])] if i % 2 == 0 else near[np.argmin(x[near])]
        e = k + np.flatnonzero(np.abs(x[k:] - x[k]) > span * zss)[0]
        dx = x[e] - x[k]
        out.append((z[k] / zss, (z[e] - z[k]) / dx, abs(dx) / zss, (torque[e] - torque[k]) / dx))
    return np.array(out)


def test_closed_loop_unloads_at_c0_after_a_reversal(pose):
    """Joint 4 (model 4, a coordinate of its own) dithered by 0.15 mrad at standstill, about 2.7 z_ss:
    after each reversal the bristles unload along the Masing branch, dz/dx = 1 at the reversal (the
    stiffness c0), where LuGre's (3.70a) starts at 1 + |z_rev| / z_ss, nearly 2 c0 this deep in."""
    robot, q0 = pose
    joint = model = 3
    c0 = robot.presliding_stiffness()[model]
    zss = _zss_at_rest(robot, q0)[model]
    amplitude, frequency = 1.5e-4, 1.0  # rad, Hz: at most 1 mrad/s, well inside pre-sliding's speeds
    t = np.arange(0.0, 2.0 + 1e-9, 0.004)
    q_ref = np.repeat(q0[None], t.size, axis=0)
    qd_ref = np.zeros_like(q_ref)
    q_ref[:, joint] += amplitude * (1.0 - np.cos(2 * np.pi * frequency * t))
    qd_ref[:, joint] = amplitude * 2 * np.pi * frequency * np.sin(2 * np.pi * frequency * t)
    reversals = (0.5, 1.0, 1.5)
    found = {}
    for p in ("lugre", "masing"):
        # quantisation off: the continuous controller, no resolver-step dithering at the reversals
        result = cl.simulate(robot=robot, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, presliding=p, quantisation=False)
        assert result.emergency_stop is None
        found[p] = _unloading(result, joint, model, zss, reversals)
    for name, rows in found.items():
        assert np.all(np.abs(rows[:, 0]) > 0.6), name  # the reversals are deep in pre-sliding
    d = found["masing"][:, 2]
    # Masing: the branch z_rev - 2 v(d / 2) of the virgin curve v (test above), secant 2 (1 - e^(-d/2)) / d
    np.testing.assert_allclose(found["masing"][:, 1], 2.0 * (1.0 - np.exp(-d / 2.0)) / d, rtol=0.01)
    # LuGre: the exponential towards -z_ss, secant (1 + |z_rev| / z_ss) (1 - e^(-d)) / d, nearly twice
    z_rev, d = np.abs(found["lugre"][:, 0]), found["lugre"][:, 2]
    np.testing.assert_allclose(found["lugre"][:, 1], (1.0 + z_rev) * (1.0 - np.exp(-d)) / d, rtol=0.05)
    assert np.all(found["lugre"][:, 1] > 1.6 * found["masing"][:, 1])
    # the friction torque (c0 z + c1 dz/dt + f) shows it: Masing's unloads at ~c0, LuGre's at ~2 c0
    masing_slope, lugre_slope = found["masing"][:, 3] / c0, found["lugre"][:, 3] / c0
    assert np.all((masing_slope > 0.9) & (masing_slope < 1.3)), masing_slope
    assert np.all((lugre_slope > 1.7) & (lugre_slope < 2.2)), lugre_slope


def test_ltv_with_masing_matches_the_nonlinear_closed_loop(pose):
    """The perturbation method (thesis 5.3) carries Masing's state columns: on the shipped line seam its
    path error and torques agree with the nonlinear closed loop's as tightly as LuGre's do (5.4.2,
    tests/test_ltv.py), and far more tightly than Masing's and LuGre's closed loops agree with each other."""
    import warnings

    from rx90.config import load_seam_config
    from rx90.model.ltv import perturbation as ltv
    from rx90.model.seam.geometry import seam_path
    from rx90.pipeline.preprocess import check_rows, compare_with_nonlinear, seam_path_error
    from rx90.pipeline.simulate import joint_path
    from conftest import ROOT

    robot, _ = pose
    seam = load_seam_config(ROOT / "configs" / "seams" / "line.yaml")
    sp = seam_path(seam)
    q_ref, qd_ref = joint_path(robot, seam, sp)
    reference = dict(t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref)
    model = ltv.linearise_trajectory(robot, **reference)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ltv.LinearisationWarning)  # within range: no warning
        result = ltv.simulate_perturbation(robot=robot, ltv=model, presliding="masing", **reference)
    nonlinear = cl.simulate(robot=robot, presliding="masing", **reference)
    lugre = cl.simulate(robot=robot, presliding="lugre", **reference)
    assert result.emergency_stop is None and nonlinear.emergency_stop is None
    d = compare_with_nonlinear(robot, sp, result, nonlinear)
    assert d["path_error_difference_max_um"] <= 10.0
    assert d["path_error_difference_median_um"] <= 2.0
    assert max(d["torque_difference_p95_percent_of_max"]) <= 0.1
    rows = check_rows(nonlinear)
    error = seam_path_error(robot, sp, nonlinear, rows)
    assert np.abs(error).max() > 20e-6  # the comparison is not trivially passed
    # the pre-sliding law matters here (the line starts, stops and reverses joints): Masing's path error is
    # microns off LuGre's, and the LTV follows Masing's, not LuGre's
    law = 1e6 * np.linalg.norm(error - seam_path_error(robot, sp, lugre, rows), axis=1).max()
    ltv_off = 1e6 * np.linalg.norm(seam_path_error(robot, sp, result, rows) - error, axis=1).max()
    assert law > 2.0 and ltv_off < 0.1 * law, (law, ltv_off)
