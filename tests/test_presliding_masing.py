"""Masing pre-sliding with non-local memory (the closed loop's ``presliding="masing"``).

The kernel's state update against the closed forms of Masing's rules on LuGre's outer curve,
and the closed loop with it.
"""

import numpy as np
import pytest

import rx90.model.closed_loop as cl

C0, G = 2.0e4, 4.0  # N·m/rad, N·m: z_ss = 2e-4 rad
ZSS = G / C0


def _travel(path, state=None):
    """The bristle state along a piecewise-linear path of positions [rad], one kernel call per leg."""
    state = cl.friction_state() if state is None else state
    out = [state[cl.FZ_Z]]
    for a, b in zip(path[:-1], path[1:]):
        cl._masing_relax(C0, state, b - a, G, G)
        out.append(state[cl.FZ_Z])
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
        lugre.append(cl.kernels._lugre_state(C0, lugre[-1], b - a, G, G))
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
    s = cl.friction_state()
    cl._masing_relax(C0, s, top, G, G)
    dx = 1e-4 * ZSS
    cl._masing_relax(C0, s, -dx, G, G)
    assert (z_top - s[cl.FZ_Z]) / dx == pytest.approx(1.0, rel=1e-3)
    lugre = cl.kernels._lugre_state(C0, z_top, -dx, G, G)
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
    assert s_big[cl.FZ_COUNT] == s_inner[cl.FZ_COUNT] == 2
    # back beyond the first reversal: all loops closed, the virgin curve again
    z_on, s_on = _travel(np.array([2.5 * ZSS, 4 * ZSS]), s_inner)
    assert z_on[-1] == pytest.approx(ZSS * (1.0 - np.exp(-4.0)), rel=1e-9)
    assert s_on[cl.FZ_COUNT] == 0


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
    assert 0 <= s[cl.FZ_COUNT] <= cl.MASING_DEPTH
    # a shrinking dither (nested loops) remembers at most MASING_DEPTH reversals
    amplitudes = ZSS * 0.9 ** np.arange(40)
    nested = np.concatenate([[0.0], *[[a, -a] for a in amplitudes]])
    _, s = _travel(nested)
    assert s[cl.FZ_COUNT] <= cl.MASING_DEPTH
