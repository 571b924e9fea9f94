"""Physics identities of the friction models (thesis 3.1-3.5, 3.40, 3.46, 3.48-3.52, 3.66-3.79)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rx90.errors import Rx90Error
from rx90.model.friction.models import (
    BearingFriction,
    ClassicFriction,
    GearFriction,
    JointFriction,
    arctan_presliding,
    celsius_to_kelvin,
    lugre_damping_from_ratio,
    lugre_presliding_torque,
    lugre_state_derivative,
    lugre_steady_state,
    lugre_step,
    lugre_torque,
    model_from_dict,
    presliding_factor,
    table31_joint_friction,
    viscosity_temperature_factor,
)

#: Maximum joint torques [N·m] of the TX90 (the RX90B's are not public), DESIGN.md.
TX90_MAX_TORQUE = [318.0, 166.0, 76.0, 34.0, 29.0, 11.0]

RX90B_NAMES = ["T_aBL_1", "c_v_1", "T_aBL_2", "c_v_2", "T_aBL_3", "c_v_3", "T_aBL_4", "c_v_4",
               "T_aBL_5(a)", "c_v_5(a)", "T_aBL_6(b)", "T_vl_6(b)", "T_aBL_7(c)", "c_v_7(c)"]


@pytest.fixture(scope="module")
def rx90b() -> JointFriction:
    return table31_joint_friction(TX90_MAX_TORQUE)


def puma_like_classic() -> JointFriction:
    """Classic asymmetric per-joint set with the numbers of Corke's Puma560 (Tc+, Tc-, B)."""
    coulomb = [(0.395, -0.435), (0.126, -0.071), (0.132, -0.105),
               (11.2e-3, -16.9e-3), (9.26e-3, -14.5e-3), (3.96e-3, -10.5e-3)]
    viscous = [1.48e-3, 0.817e-3, 1.38e-3, 71.2e-6, 82.6e-6, 36.7e-6]
    return JointFriction({str(j + 1): ClassicFriction(coulomb=pos, viscous=b, coulomb_neg=neg)
                          for j, ((pos, neg), b) in enumerate(zip(coulomb, viscous))})


def single_models():
    return [
        GearFriction(T_aBL=8.1, qd_s=0.0249, delta_a=0.5, c_v=29.0, delta_v=0.3338),
        BearingFriction(T_aBL=0.213, qd_s=0.35, delta_a=0.5, T_vl=0.108, qd_l=0.9),
        ClassicFriction(coulomb=0.4, viscous=0.01),
        ClassicFriction(coulomb=0.4, viscous=0.01, stribeck=0.1, qd_s=0.02, delta=0.7),
        ClassicFriction(coulomb=0.395, viscous=1.48e-3, coulomb_neg=-0.435),
        ClassicFriction(coulomb=0.395, viscous=1.48e-3, stribeck=0.05, qd_s=0.01,
                        coulomb_neg=-0.435),
    ]


VELOCITIES = np.concatenate([-np.logspace(-5, 1, 40), [0.0], np.logspace(-5, 1, 40)])


# ------------------------------------------------------------------------------ linear identity

@pytest.mark.parametrize("model", single_models(), ids=lambda m: f"{m.kind}-{m.linear_names}")
def test_columns_times_values_is_torque(model):
    columns = model.linear_columns(VELOCITIES)
    assert columns.shape == VELOCITIES.shape + (len(model.linear_names),)
    expected = np.where(VELOCITIES != 0.0,
                        np.sign(VELOCITIES) * model.asperity_torque(VELOCITIES)
                        + model.viscous_torque(VELOCITIES), 0.0)
    np.testing.assert_allclose(columns @ model.linear_values, expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(model.torque(VELOCITIES), expected, rtol=1e-12, atol=1e-15)


def test_linear_names_of_each_model():
    gear, bearing, classic, stribeck, asym, asym_stribeck = single_models()
    assert gear.linear_names == ("T_aBL", "c_v")
    assert bearing.linear_names == ("T_aBL", "T_vl")
    assert classic.linear_names == ("T_c", "c_v")
    assert stribeck.linear_names == ("T_c", "c_v", "T_stribeck")
    assert asym.linear_names == ("T_c_pos", "T_c_neg", "c_v")
    assert asym_stribeck.linear_names == ("T_c_pos", "T_c_neg", "c_v", "T_stribeck")
    assert gear.nonlinear == {"qd_s": 0.0249, "delta_a": 0.5, "delta_v": 0.3338}
    assert bearing.nonlinear == {"qd_s": 0.35, "delta_a": 0.5, "qd_l": 0.9}
    assert classic.nonlinear == {}


@pytest.mark.parametrize("model", single_models(), ids=lambda m: f"{m.kind}-{m.linear_names}")
def test_with_linear_values_copies(model):
    doubled = model.with_linear_values(2.0 * model.linear_values)
    np.testing.assert_allclose(doubled.torque(VELOCITIES), 2.0 * model.torque(VELOCITIES),
                               rtol=1e-12, atol=1e-15)
    assert doubled.nonlinear == model.nonlinear
    np.testing.assert_array_equal(model.linear_values, model.with_linear_values(
        model.linear_values).linear_values)
    with pytest.raises(Rx90Error, match="expected"):
        model.with_linear_values([1.0])


@pytest.mark.parametrize("model", single_models(), ids=lambda m: f"{m.kind}-{m.linear_names}")
def test_dict_round_trip(model):
    row = {"T_vl": math.nan, "qd_l": math.nan, "c_v": math.nan, "delta_v": math.nan}
    row.update(model.as_dict())  # a friction/1 row: unused columns NaN, extra columns
    row.update({"rms_log_error": 0.02, "unrelated": "x"})
    assert model_from_dict(row) == model


def test_model_from_dict_rejects_unknown_kind_and_missing_field():
    with pytest.raises(Rx90Error, match="kind"):
        model_from_dict({"kind": "magic"})
    with pytest.raises(Rx90Error, match="c_v"):
        model_from_dict({"kind": "gear", "T_aBL": 1.0, "qd_s": 0.1, "delta_a": 0.5,
                         "delta_v": 0.3})


# ------------------------------------------------------------------------------ symmetry, shape

@pytest.mark.parametrize("model", single_models()[:4], ids=lambda m: f"{m.kind}-{m.linear_names}")
def test_odd_symmetry_and_zero_at_rest(model):
    np.testing.assert_allclose(model.torque(-VELOCITIES), -model.torque(VELOCITIES), rtol=1e-14)
    assert model.torque(0.0) == 0.0
    positive = VELOCITIES[VELOCITIES > 0]
    np.testing.assert_allclose(model.sliding(positive), model.torque(positive), rtol=1e-14)
    np.testing.assert_allclose(model.sliding(-positive), model.torque(positive), rtol=1e-14)


def test_gear_and_bearing_formulas():
    """(3.40)/(3.48) and (3.46)/(3.50b) written out."""
    qd = np.array([1e-3, 0.0249, 0.3, 4.5])
    gear = GearFriction(T_aBL=8.1, qd_s=0.0249, delta_a=0.5, c_v=29.0, delta_v=0.3338)
    expected = 8.1 * np.exp(-((qd / 0.0249) ** 0.5)) + 29.0 * qd ** (1 - 0.3338)
    np.testing.assert_allclose(gear.torque(qd), expected, rtol=1e-14)
    bearing = BearingFriction(T_aBL=0.213, qd_s=0.35, delta_a=0.5, T_vl=0.108, qd_l=0.9)
    expected = 0.213 * np.exp(-((qd / 0.35) ** 0.5)) + 0.108 * (1 - np.exp(-qd / 0.9))
    np.testing.assert_allclose(bearing.torque(qd), expected, rtol=1e-14)
    # the asperity part is T_aBL at rest and the breakaway level of pre-sliding
    assert gear.asperity_torque(0.0) == 8.1


def test_classic_asymmetric_levels_are_signed():
    """coulomb_neg is the signed level for qd < 0 (PUMA: Tc- = -0.435), as Corke lists it."""
    model = ClassicFriction(coulomb=0.395, viscous=1.48e-3, coulomb_neg=-0.435)
    assert model.torque(1e-9) == pytest.approx(0.395)
    assert model.torque(-1e-9) == pytest.approx(-0.435)
    assert model.torque(0.0) == 0.0
    assert model.torque(2.0) == pytest.approx(0.395 + 2 * 1.48e-3)
    assert model.asperity_torque(-1.0) == pytest.approx(0.435)


def test_classic_stribeck_model_3_5():
    model = ClassicFriction(coulomb=0.4, viscous=0.01, stribeck=0.1, qd_s=0.02, delta=0.7)
    qd = np.array([-0.5, -0.01, 0.001, 0.02, 3.0])
    expected = np.sign(qd) * (0.4 + 0.1 * np.exp(-np.abs(qd / 0.02) ** 0.7)) + 0.01 * qd
    np.testing.assert_allclose(model.torque(qd), expected, rtol=1e-14)


def test_model_parameter_validation():
    with pytest.raises(Rx90Error, match="qd_s"):
        GearFriction(T_aBL=1.0, qd_s=0.0, delta_a=0.5, c_v=1.0, delta_v=0.3)
    with pytest.raises(Rx90Error, match="delta_v"):
        GearFriction(T_aBL=1.0, qd_s=0.1, delta_a=0.5, c_v=1.0, delta_v=1.0)
    with pytest.raises(Rx90Error, match="qd_l"):
        BearingFriction(T_aBL=1.0, qd_s=0.1, delta_a=0.5, T_vl=1.0, qd_l=-1.0)
    with pytest.raises(Rx90Error, match="qd_s"):
        ClassicFriction(coulomb=1.0, viscous=1.0, stribeck=0.3)
    with pytest.raises(Rx90Error, match="finite"):
        GearFriction(T_aBL=math.nan, qd_s=0.1, delta_a=0.5, c_v=1.0, delta_v=0.3)


# ------------------------------------------------------------------------------ JointFriction

def test_rx90b_parameter_names_in_design_order(rx90b):
    assert rx90b.linear_names == RX90B_NAMES
    assert rx90b.model_keys == ("1", "2", "3", "4", "a", "b", "c")
    assert rx90b.coupled and rx90b.n_joints == 6
    assert rx90b.linear_values.shape == (14,)


def test_puma_parameter_names():
    puma = puma_like_classic()
    assert puma.linear_names[:6] == ["T_c_pos_1", "T_c_neg_1", "c_v_1",
                                     "T_c_pos_2", "T_c_neg_2", "c_v_2"]
    assert len(puma.linear_names) == 18
    symmetric = JointFriction({"1": ClassicFriction(0.1, 0.01), "2": ClassicFriction(0.2, 0.02)})
    assert symmetric.linear_names == ["T_c_1", "c_v_1", "T_c_2", "c_v_2"]


@pytest.mark.parametrize("friction", [table31_joint_friction(TX90_MAX_TORQUE),
                                      puma_like_classic()], ids=["rx90b", "puma"])
def test_joint_columns_identity(friction):
    rng = np.random.default_rng(3)
    qd = rng.normal(scale=2.0, size=(7, 5, 6))
    qd[0, 0] = 0.0
    columns = friction.linear_columns(qd)
    assert columns.shape == (7, 5, 6, len(friction.linear_names))
    torque = friction.torque(qd)
    np.testing.assert_allclose(np.einsum("...jk,k->...j", columns, friction.linear_values),
                               torque, rtol=1e-12, atol=1e-12)
    changed = friction.with_linear_values(friction.linear_values * 1.5)
    np.testing.assert_allclose(changed.torque(qd), 1.5 * torque, rtol=1e-12, atol=1e-12)
    assert changed.linear_names == friction.linear_names


def test_wrist_coupling_3_49_to_3_52(rx90b):
    rng = np.random.default_rng(4)
    qd = rng.normal(size=(20, 6))
    torque = rx90b.torque(qd)
    m = rx90b.models
    for j, key in enumerate("1234"):
        np.testing.assert_allclose(torque[:, j], m[key].torque(qd[:, j]), rtol=1e-14)
    qd7 = qd[:, 4] + qd[:, 5]
    np.testing.assert_allclose(torque[:, 4], m["a"].torque(qd[:, 4]) + m["c"].torque(qd7),
                               rtol=1e-12)
    np.testing.assert_allclose(torque[:, 5], m["b"].torque(qd[:, 5]) + m["c"].torque(qd7),
                               rtol=1e-12)
    # (3.53a): opposite wrist velocities leave model c at rest, (3.53b) drives it at 2v
    v = 0.3
    opposite = rx90b.torque([0, 0, 0, 0, v, -v])
    assert opposite[4] == pytest.approx(m["a"].torque(v))
    assert opposite[5] == pytest.approx(m["b"].torque(-v))
    equal = rx90b.torque([0, 0, 0, 0, v, v])
    assert equal[4] == pytest.approx(m["a"].torque(v) + m["c"].torque(2 * v))


def test_joint_friction_rejects_bad_keys_and_shapes(rx90b):
    with pytest.raises(Rx90Error, match="'1'..'n'"):
        JointFriction({"1": ClassicFriction(0.1, 0.01), "3": ClassicFriction(0.1, 0.01)})
    with pytest.raises(Rx90Error, match="shape"):
        rx90b.torque(np.zeros(5))
    with pytest.raises(Rx90Error, match="14 values"):
        rx90b.with_linear_values(np.zeros(3))


# ------------------------------------------------------------------------------ pre-sliding

def test_arctan_tends_to_sliding_model(rx90b):
    c = 1e6
    gear = rx90b.models["1"]
    fast = np.array([1e-2, 0.1, 1.0, -3.0])  # |qd| >> 1/c = 1e-6 rad/s
    np.testing.assert_allclose(arctan_presliding(fast, gear, c), gear.torque(fast), rtol=1e-4)
    assert arctan_presliding(0.0, gear, c) == 0.0
    slow = np.linspace(-3e-6, 3e-6, 61)
    smooth = arctan_presliding(slow, gear, c)
    assert np.all(np.diff(smooth) > 0)  # continuous, monotone through zero
    assert np.max(np.abs(smooth)) < gear.T_aBL
    # (3.69) literally: 2/pi arctan(c qd) T(|qd|)
    np.testing.assert_allclose(smooth, 2 / np.pi * np.arctan(c * slow) * gear.sliding(slow),
                               rtol=1e-14)


def test_arctan_acts_per_wrist_model(rx90b):
    """In (3.53a) q̇7 = 0, so model c contributes nothing to the smoothed torques."""
    qd = np.array([0.0, 0.0, 0.0, 0.0, 0.2, -0.2])
    smooth = arctan_presliding(qd, rx90b, c=1e6)
    m = rx90b.models
    assert smooth[4] == pytest.approx(m["a"].torque(0.2), rel=1e-5)
    assert smooth[5] == pytest.approx(m["b"].torque(-0.2), rel=1e-5)
    np.testing.assert_allclose(arctan_presliding(10 * qd + 1.0, rx90b), rx90b.torque(
        10 * qd + 1.0), rtol=1e-5)


STIFFNESS = 1e5  # c0 [N·m/rad], thesis 3.8.3: 1e4-1e5


@pytest.mark.parametrize("model", single_models()[:2] + single_models()[4:5],
                         ids=lambda m: m.kind)
def test_lugre_steady_state_is_sliding_model_3_71(model):
    qd = np.array([-2.0, -0.03, -1e-4, 1e-4, 0.01, 0.5, 4.0])
    z_ss = lugre_steady_state(qd, friction=model, stiffness=STIFFNESS)
    np.testing.assert_allclose(lugre_state_derivative(z_ss, qd, friction=model,
                                                      stiffness=STIFFNESS), 0.0, atol=1e-12)
    torque = lugre_torque(z_ss, qd, friction=model, stiffness=STIFFNESS, damping=30.0)
    np.testing.assert_allclose(torque, model.torque(qd), rtol=1e-12)
    # and integrating (3.70a) at constant velocity gets there from rest
    z = np.zeros_like(qd)
    for _ in range(50):
        z = lugre_step(z, qd, 1.0, friction=model, stiffness=STIFFNESS)
    np.testing.assert_allclose(lugre_torque(z, qd, friction=model, stiffness=STIFFNESS,
                                            damping=30.0), model.torque(qd), rtol=1e-9)


def test_lugre_joint_friction_states_on_models(rx90b):
    qd = np.array([[0.1, -0.2, 0.3, 0.01, 0.2, 0.5],
                   [0.1, -0.2, 0.3, 0.01, 0.2, -0.2]])
    z_ss = lugre_steady_state(qd, friction=rx90b, stiffness=STIFFNESS)
    assert z_ss.shape == (2, 7)
    assert z_ss[1, 6] == 0.0  # model c at q̇7 = 0
    torque = lugre_torque(z_ss, qd, friction=rx90b, stiffness=STIFFNESS, damping=10.0)
    np.testing.assert_allclose(torque, rx90b.torque(qd), rtol=1e-12, atol=1e-12)
    z_next = lugre_step(z_ss, qd, 1e-3, friction=rx90b, stiffness=STIFFNESS)
    np.testing.assert_allclose(z_next, z_ss, rtol=1e-12, atol=1e-15)


def _rk4_lugre(z, qd, h, n_sub, model, stiffness):
    dt = h / n_sub
    for _ in range(n_sub):
        k1 = lugre_state_derivative(z, qd, friction=model, stiffness=stiffness)
        k2 = lugre_state_derivative(z + dt / 2 * k1, qd, friction=model, stiffness=stiffness)
        k3 = lugre_state_derivative(z + dt / 2 * k2, qd, friction=model, stiffness=stiffness)
        k4 = lugre_state_derivative(z + dt * k3, qd, friction=model, stiffness=stiffness)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def test_lugre_step_matches_fine_rk4(rx90b):
    """Velocity reversal, piecewise constant per 4 ms step: exact step vs RK4 of (3.70a)."""
    model = rx90b.models["1"]
    h = 4e-3
    times = np.arange(60) * h
    velocity = 2e-3 * np.sin(2 * np.pi * 2.0 * times)  # [rad/s], crosses zero twice
    z_exact = z_rk4 = -model.T_aBL / STIFFNESS * 0.5
    for qd in velocity:
        z_exact = lugre_step(z_exact, qd, h, friction=model, stiffness=STIFFNESS)
        z_rk4 = _rk4_lugre(z_rk4, qd, h, 200, model, STIFFNESS)
        assert z_exact == pytest.approx(z_rk4, rel=1e-9, abs=1e-14)
    # one huge step stays finite and lands on the steady state (no step-size limit)
    far = lugre_step(0.0, 1.0, 10.0, friction=model, stiffness=STIFFNESS)
    assert far == pytest.approx(lugre_steady_state(1.0, friction=model, stiffness=STIFFNESS))


def test_presliding_curve_3_78(rx90b):
    """Slow forward motion after a reversal: c0·z follows the exponential (3.78)."""
    model = rx90b.models["1"]
    qd = 1e-9  # [rad/s], deep in pre-sliding; g(qd) = T_aBL (1 - 2e-4)
    h = 2e4  # [s] per step: the exact step does not care
    initial_torque = -0.6 * model.T_aBL
    z = initial_torque / STIFFNESS
    displacement, torque = [0.0], [initial_torque]
    for _ in range(40):
        z = lugre_step(z, qd, h, friction=model, stiffness=STIFFNESS)
        displacement.append(displacement[-1] + qd * h)
        torque.append(STIFFNESS * z)
    displacement = np.array(displacement)
    expected = lugre_presliding_torque(displacement, model.T_aBL, STIFFNESS, initial_torque)
    np.testing.assert_allclose(torque, expected, rtol=2e-3, atol=2e-3 * model.T_aBL)
    assert torque[-1] > 0.99 * model.T_aBL * (1 - 1e-3)  # breakaway torque reached
    # exact with g evaluated at this velocity: (3.78) is the solution of (3.74)
    g = float(model.asperity_torque(qd))
    np.testing.assert_allclose(torque, lugre_presliding_torque(displacement, g, STIFFNESS,
                                                               initial_torque), rtol=1e-9)


def test_lugre_damping_from_ratio_3_79():
    stiffness, inertia = 1e4, 0.01
    damping = lugre_damping_from_ratio(stiffness, inertia, zeta=0.1)
    natural_frequency = math.sqrt(stiffness / inertia)
    assert damping / (2 * inertia * natural_frequency) == pytest.approx(0.1)
    assert damping == pytest.approx(2.0)  # order sqrt(c0)/50 here; thesis: ~10 for joint 1


# ------------------------------------------------------------------------------ temperature

def test_viscosity_temperature_law_3_66():
    reference = celsius_to_kelvin(40.0)
    assert reference == pytest.approx(313.15)
    assert viscosity_temperature_factor(reference, reference, 2000.0) == pytest.approx(1.0)
    factor = viscosity_temperature_factor(celsius_to_kelvin([25.0, 55.0]), reference, 2000.0)
    assert factor[0] > 1.0 > factor[1]  # hotter oil, less viscous friction
    assert math.log(factor[0]) == pytest.approx(2000.0 * (1 / 298.15 - 1 / 313.15))
    with pytest.raises(Rx90Error, match="kelvin"):
        viscosity_temperature_factor(40.0 - 273.15 - 1.0, reference, 2000.0)


# ------------------------------------------------------------------------------ properties

finite_velocity = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(qd=st.lists(finite_velocity, min_size=1, max_size=20),
       magnitude=st.floats(0.01, 100.0), qd_s=st.floats(1e-3, 1.0),
       delta_a=st.floats(0.1, 3.0), delta_v=st.floats(-0.5, 0.9), qd_l=st.floats(0.01, 5.0))
def test_property_odd_and_linear(qd, magnitude, qd_s, delta_a, delta_v, qd_l):
    qd = np.array(qd)
    models = [GearFriction(magnitude, qd_s, delta_a, 2 * magnitude, delta_v),
              BearingFriction(magnitude, qd_s, delta_a, 0.5 * magnitude, qd_l)]
    for model in models:
        torque = model.torque(qd)
        assert np.all(np.isfinite(torque))
        np.testing.assert_allclose(model.torque(-qd), -torque, rtol=1e-13, atol=1e-300)
        np.testing.assert_allclose(model.linear_columns(qd) @ model.linear_values, torque,
                                   rtol=1e-12, atol=1e-300)
        assert np.all(np.sign(torque) == np.sign(qd))  # dissipative: opposes the motion


@settings(max_examples=40, deadline=None)
@given(qd=st.lists(st.lists(finite_velocity, min_size=6, max_size=6), min_size=1, max_size=8))
def test_property_joint_columns_identity(qd):
    friction = table31_joint_friction(TX90_MAX_TORQUE)
    qd = np.array(qd)
    np.testing.assert_allclose(
        np.einsum("...jk,k->...j", friction.linear_columns(qd), friction.linear_values),
        friction.torque(qd), rtol=1e-12, atol=1e-12)
    power = np.sum(friction.torque(qd) * qd, axis=-1)
    assert np.all(power >= -1e-12)  # friction dissipates: qdᵀ T >= 0


# ------------------------------------------------------------------------------ pre-sliding in the regressor

def _sine_motion(n=500, rate=250.0, amplitude=0.4, frequency=0.5):
    t = np.arange(n) / rate
    w = 2 * np.pi * frequency
    qd = amplitude * w * np.cos(w * t)
    qdd = -amplitude * w * w * np.sin(w * t)
    return t, qd, qdd


def test_presliding_factor_against_fine_lugre_integration(rx90b):
    """φ from the Hermite/ETD scheme equals (c0 z + c1 ż)/g of a 100x finer exact-step integration."""
    model = rx90b.models["1"]
    single = JointFriction({"1": model})
    rate, c0, c1 = 250.0, 1e5, 50.0
    t, qd, qdd = _sine_motion(n=300, rate=rate)  # two reversals, one period is 500 samples
    phi = presliding_factor(qd[:, None], qdd[:, None], rate, friction=single, mode="lugre", stiffness=[c0],
                            damping=[c1])[:, 0]
    sub = 1600  # fine reference: the true sine velocity, constant over 2.5 µs steps
    h = 1.0 / rate / sub
    z = float(lugre_steady_state(qd[0], friction=model, stiffness=c0))
    expected = [phi[0]]
    w = 2 * np.pi * 0.5
    for k in range(1, t.size):
        for i in range(sub):
            v_mid = 0.4 * w * math.cos(w * (t[k - 1] + (i + 0.5) * h))
            z = float(lugre_step(z, v_mid, h, friction=model, stiffness=c0))
        g = float(model.asperity_torque(qd[k]))
        z_rate = qd[k] - c0 * abs(qd[k]) / g * z
        expected.append((c0 * z + c1 * z_rate) / g)
    g = model.asperity_torque(qd)  # compared as torques phi g: at speed g -> 0 (Stribeck decay)
    np.testing.assert_allclose(phi * g, np.array(expected) * g, atol=2e-3 * model.T_aBL)
    # the reversals are where it matters: phi passes through zero smoothly, not a sign jump
    reversal = np.argmin(np.abs(qd[100:200])) + 100
    assert np.all(np.abs(phi[reversal - 1 : reversal + 2]) < 1.0)
    assert np.abs(np.diff(phi[reversal - 5 : reversal + 5])).max() < 1.0
    sliding = np.abs(qd) > 0.2
    np.testing.assert_allclose((phi * g)[sliding], (np.sign(qd) * g)[sliding], atol=1e-3 * model.T_aBL)


def test_presliding_columns_identities(rx90b):
    """Columns with φ = sgn(v) are the switching ones; torque == columns @ values with any φ."""
    rng = np.random.default_rng(4)
    qd = rng.normal(scale=0.5, size=(50, 6))
    velocity = rx90b.model_velocities(qd)
    np.testing.assert_allclose(rx90b.linear_columns(qd, np.sign(velocity)), rx90b.linear_columns(qd), atol=1e-15)
    phi = rng.uniform(-1.2, 1.2, size=velocity.shape)
    columns = rx90b.linear_columns(qd, phi)
    np.testing.assert_allclose(rx90b.torque(qd, phi), np.einsum("njk,k->nj", columns, rx90b.linear_values))
    # the asperity part is phi g(v), the viscous part unchanged (3.70b)
    models = [rx90b.models[k] for k in rx90b.model_keys]
    g = np.stack([m.asperity_torque(velocity[:, i]) for i, m in enumerate(models)], axis=-1)
    f = np.stack([m.viscous_torque(velocity[:, i]) for i, m in enumerate(models)], axis=-1)
    np.testing.assert_allclose(rx90b.torque(qd, phi), (phi * g + f) @ rx90b.coupling_matrix, rtol=1e-12, atol=1e-12)
    # an asymmetric classic model takes the level of the bristles' direction, even at rest
    asym = puma_like_classic()
    at_rest = np.zeros((2, 6))
    half = np.array([[0.5] * 6, [-0.5] * 6])
    levels = asym.torque(at_rest, half)
    np.testing.assert_allclose(levels[0], 0.5 * np.array([0.395, 0.126, 0.132, 11.2e-3, 9.26e-3, 3.96e-3]))
    np.testing.assert_allclose(levels[1], 0.5 * np.array([-0.435, -0.071, -0.105, -16.9e-3, -14.5e-3, -10.5e-3]))


def test_presliding_factor_periodic_orbit(rx90b):
    """periodic=True starts z on its orbit: the factor of one period equals a long run's last period."""
    single = JointFriction({"1": rx90b.models["1"]})
    _, qd, qdd = _sine_motion(n=500)
    kwargs = dict(friction=single, mode="lugre", stiffness=[2e4], damping=[20.0])
    periodic = presliding_factor(qd[:, None], qdd[:, None], 250.0, periodic=True, **kwargs)
    three = presliding_factor(np.tile(qd, 3)[:, None], np.tile(qdd, 3)[:, None], 250.0, **kwargs)
    np.testing.assert_allclose(periodic, three[-500:], atol=1e-9)
    with pytest.raises(Rx90Error, match="shape"):
        presliding_factor(qd, qdd, 250.0, **kwargs)
    with pytest.raises(Rx90Error, match="lugre, arctan or switching"):
        presliding_factor(qd[:, None], qdd[:, None], 250.0, friction=single, mode="stick")


def _kernel_robots():
    """RX90B (gear and bearing models, coupled wrist) and a PUMA 560 whose classic models carry
    asymmetric levels and a Stribeck term (every sliding law the kernels know)."""
    from pathlib import Path

    from rx90.model.arm.robot import load_robot

    configs = Path(__file__).resolve().parents[1] / "configs" / "robots"
    rx90b_robot = load_robot(configs / "rx90b.yaml")
    puma = load_robot(configs / "puma560.yaml")
    classic = {str(j): ClassicFriction(coulomb=1.0 + j, viscous=0.3 * j, stribeck=0.5 * j, qd_s=0.05 * j,
                                       delta=(0.5, 1.0, 2.0, 0.33, 1.7, 2.0)[j - 1],
                                       coulomb_neg=None if j % 2 else -(0.8 + j))
               for j in range(1, 7)}
    return [rx90b_robot, puma, puma.with_friction(JointFriction(classic))]


def test_closed_loop_kernels_and_vectorised_models_evaluate_the_same_laws() -> None:
    """The friction laws exist once (rx90.model.friction.laws): the closed loop's per-model kernel
    and the vectorised model classes agree to 1e-12 on random velocities, for g (3.72a), f
    (3.72b/c, 3.2) and the sliding torque (switching pre-sliding, 3.68)."""
    from rx90.model import closed_loop as cl
    from rx90.model.closed_loop import kernels
    from rx90.model.closed_loop import blocks
    from rx90.model.friction import laws

    rng = np.random.default_rng(20)
    velocities = np.concatenate([rng.uniform(-3.0, 3.0, 200), rng.uniform(-1e-3, 1e-3, 50),
                                 np.sign(rng.uniform(-1, 1, 20)) * 10.0 ** rng.uniform(-12, -6, 20), [0.0]])
    checked = set()
    for robot in _kernel_robots():
        pf = blocks.friction_block(robot, presliding="switching", q0=np.zeros(6)).params
        for m, key in enumerate(robot.friction.model_keys):
            model = robot.friction.models[key]
            checked.add(type(model).__name__ + ("+stribeck" if getattr(model, "has_stribeck", False) else ""))
            torque = model.torque(velocities)  # vectorised, through the regressor columns
            g_class = model.asperity_torque(velocities)
            f_class = model.viscous_torque(velocities)
            for i, w in enumerate(velocities):
                g, term = kernels.asperity_level(pf, m, w)
                kernel_torque, _ = kernels.model_friction(pf, m, w, kernels.friction_state(), g, term)
                f_abs, _ = laws.viscous_law(pf[blocks.FR_VISC_KIND, m], pf[blocks.FR_VISC_MAG, m], pf[blocks.FR_VISC_SHAPE, m], abs(w))
                assert kernel_torque == pytest.approx(torque[i], rel=1e-12, abs=1e-12), (key, w)
                assert np.sign(w) * f_abs == pytest.approx(f_class[i], rel=1e-12, abs=1e-15), (key, w)
                if w != 0.0:  # at rest the classes give the positive-direction level or 0, the kernel the floor
                    assert g == pytest.approx(max(g_class[i], blocks.G_FLOOR), rel=1e-12), (key, w)
    assert checked == {"GearFriction", "BearingFriction", "ClassicFriction", "ClassicFriction+stribeck"}
    # the ufuncs the classes use are the scalar kernels elementwise, NaN in gives NaN out
    speeds = np.abs(velocities)
    assert np.array_equal(laws.stribeck_shape(speeds, 0.1, 0.6), [laws.stribeck_decay(s, 0.1, 0.6)[0] for s in speeds])
    assert np.isnan(laws.stribeck_shape(np.nan, 0.1, 0.6))
