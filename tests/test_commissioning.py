"""The drive's velocity-loop check (rx90.virtual.commissioning) and the cabinet's auto-tune on the arm."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rx90.config import load_robot_config
from rx90.virtual.commissioning import LoopJoint, acceptable, closed_loop_radius, margins
from rx90.virtual.hidden import apply_effects
from rx90.virtual.robot import commission_velocity_loop, draw_robot

CONFIG = load_robot_config("configs/robots/rx90b.yaml")
H = 1.0 / 4000.0


def _rigid(f_v: float) -> LoopJoint:
    J, k_t = 2e-3, 0.5
    return LoopJoint(J_R=J / 4, M_L=3 * J / 4, k_s=math.inf, d_s=0.0, kv=2 * math.pi * f_v * J / k_t, k_t=k_t,
                     tau_fb=0.0, tau_out=0.0, current_bandwidth_hz=1e6, h=H)


def test_a_rigid_joints_crossover_is_kv_km_over_2pi_J():
    """Rigid joint, no filters, an ideal current loop: |L| = kv k_m / (J w) up to the sampling's
    magnitude (sinc-like, < 0.1 % at 40 Hz of 2 kHz Nyquist), so the crossover is f_v = kv k_m / (2 pi J);
    the phase margin is 90 deg less 2 ticks of delay (ZOH 1/2, computation 1, the R/D's backward
    difference 1/2; no filters): 90 - 360 f_v 2 h = 82.8 deg at 40 Hz."""
    m = margins(_rigid(40.0))
    assert m["crossover_hz"] == pytest.approx(40.0, rel=2e-3)
    assert m["phase_margin_deg"] == pytest.approx(90.0 - 360.0 * 40.0 * 2.0 * H, abs=0.05)
    assert m["radius"] < 1.0 and acceptable(m)


def test_a_rigid_joint_with_a_too_fast_loop_is_unstable():
    """Crossover 800 Hz with 2 ticks of delay: phase -90 - 576 deg < -180 well before, GM < 0, an
    eigenvalue outside the unit circle; the frequency response and the eigenvalues agree."""
    m = margins(_rigid(800.0))
    assert m["radius"] > 1.0 and m["gain_margin_dB"] < 0.0 and not acceptable(m)
    # the gain margin is where the loop turns unstable: x0.9 of its limit stable, x1.1 not
    limit = 10 ** (margins(_rigid(200.0))["gain_margin_dB"] / 20)
    assert closed_loop_radius(_rigid(200.0 * 0.9 * limit)) < 1.0 < closed_loop_radius(_rigid(200.0 * 1.1 * limit))


def test_the_rotor_alone_above_the_transmission_mode_destabilises_a_loop_tuned_on_the_rigid_inertia():
    """Two-mass joint J_R = J/4.4, mode at 150 Hz: kv from f_v = 80 Hz on the rigid J crosses over the
    rotor alone near 80 x 4.4 = 350 Hz with ~0.25 ms of filters, unstable; tuned 3x lower it is stable."""
    J, k_t = 2e-3, 0.5
    J_R, M_L = J / 4.4, J * (1 - 1 / 4.4)
    w_r = 2 * math.pi * 150.0
    k_s = w_r**2 * J_R * M_L / (J_R + M_L)
    d_s = 2 * 0.05 * math.sqrt(k_s * M_L)

    def joint(f_v):
        return LoopJoint(J_R=J_R, M_L=M_L, k_s=k_s, d_s=d_s, kv=2 * math.pi * f_v * J / k_t, k_t=k_t,
                         tau_fb=2.5e-4, tau_out=2.5e-4, current_bandwidth_hz=1500.0, h=H)

    assert closed_loop_radius(joint(80.0)) > 1.0 and not acceptable(margins(joint(80.0)))
    assert acceptable(margins(joint(80.0 / 3)))


@pytest.mark.parametrize("seed", [101, 9017])
def test_the_cabinet_is_commissioned_stable_on_its_arm_and_the_elastic_one(seed):
    """Robot 101's joint 2 as drawn (f_v 69 Hz on J = 4.4 J_R) is unstable on its arm (measured:
    eigenvalue radius 1.053, GM -3.7 dB; the plant's limit cycle at 362 Hz) and the auto-tune lowers
    it to margins >= 6 dB / 30 deg (kv x 0.31); loops that hold the margins stay as drawn; with the
    elasticity effect the cabinet is commissioned again on the soft transmissions."""
    robot = draw_robot(CONFIG, seed)
    drawn = replace(robot.cabinet, kv=np.asarray(robot.draws["cabinet_kv_drawn"]))
    again, report = commission_velocity_loop(drawn, robot.arm, robot.motor_constant)
    np.testing.assert_allclose(again.kv, robot.cabinet.kv)
    for j in range(6):
        assert acceptable(report["after"][j]), j
        if acceptable(report["before"][j]):
            assert report["kv_factor"][j] == 1.0
        else:
            assert report["kv_factor"][j] < 1.0
    if seed == 101:
        assert report["before"][1]["radius"] > 1.0 and report["kv_factor"][1] < 0.5
        # the model's unstable pole is the plant's limit cycle: 356 Hz against 362 Hz measured in the
        # kernel with the drawn kv (102: 321 vs 328, 103: 272 vs 273 Hz); 5 % bound
        from rx90.virtual.commissioning import closed_loop_poles
        from rx90.virtual.robot import COMMISSIONING_POSE, velocity_loop_joints

        loop = velocity_loop_joints(drawn, robot.arm, robot.motor_constant, COMMISSIONING_POSE)[1]
        z = closed_loop_poles(loop)
        z = z[np.argmax(np.abs(z))]
        assert abs(z) > 1.0
        assert abs(np.angle(z)) / (2 * math.pi * loop.h) == pytest.approx(362.0, rel=0.05)
    setup = apply_effects(robot, {"elasticity": 10.0}, 0)
    assert setup.cabinet is not None
    _, elastic = commission_velocity_loop(setup.cabinet, setup.arm, robot.motor_constant)
    assert all(f == 1.0 for f in elastic["kv_factor"])  # already commissioned on this arm
