"""Friction identification from Stribeck plateaus recovers known parameters (thesis 3.6, 3.7).

The data are generated from thesis Table 3.1 (scaled by the TX90 maximum joint torques) with
multiplicative Gaussian noise; the fitters never see the generating model.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rx90.errors import Rx90Error
from rx90.model.friction.models import (
    ClassicFriction,
    celsius_to_kelvin,
    table31_joint_friction,
    viscosity_temperature_factor,
)
from rx90.model.friction.fit import (
    ClassicFit,
    StribeckFit,
    WristStribeckFit,
    fit_temperature,
    rms_log_error,
)

TX90_MAX_TORQUE = [318.0, 166.0, 76.0, 34.0, 29.0, 11.0]
TABLE = table31_joint_friction(TX90_MAX_TORQUE)
NOISE = 0.02  # relative std of a plateau mean
#: 20 log-spaced plateau velocities [rad/s], both directions, 3 repeats (thesis 3.6).
SPEEDS = np.logspace(-3, np.log10(4.5), 20)
QD = np.tile(np.concatenate([SPEEDS, -SPEEDS]), 3)

# Recovery tolerances (relative): viscous part 5 %, asperity magnitude 10 %, Stribeck velocity 30 %.
TOLERANCE = {"c_v": 0.05, "delta_v": 0.05, "T_vl": 0.05, "T_aBL": 0.10, "qd_s": 0.30,
             "qd_l": 0.30, "delta_a": 0.30}


def plateaus(model, seed, qd=QD, noise=NOISE):
    rng = np.random.default_rng(seed)
    return qd, model.torque(qd) * (1.0 + noise * rng.standard_normal(qd.shape))


def true_params(model):
    return {k: v for k, v in model.as_dict().items() if k != "kind"}


def relative_errors(fitted: dict, truth: dict) -> dict:
    return {name: fitted[name] / truth[name] - 1.0 for name in truth}


def assert_recovered(fitted: dict, truth: dict, tolerance=TOLERANCE):
    errors = relative_errors(fitted, truth)
    bad = {k: round(e, 3) for k, e in errors.items() if abs(e) > tolerance[k]}
    assert not bad, f"not recovered: {bad} (all: { {k: round(e, 3) for k, e in errors.items()} })"


# ------------------------------------------------------------------------------ new model

@pytest.mark.parametrize("key", ["1", "2", "3", "4", "b"])
def test_stribeck_fit_recovers_table_3_1(key):
    model = TABLE.models[key]
    qd, tau = plateaus(model, seed=11 + ord(key))
    fit = StribeckFit(model.kind).fit(qd, tau)
    assert type(fit.model_) is type(model)
    assert_recovered(fit.params_, true_params(model))
    assert fit.rms_log_error_ <= 1.5 * NOISE
    assert fit.rms_log_error_ == pytest.approx(rms_log_error(fit.predict(qd), tau))
    # the reported std is an honest scale of the error
    for name, error in relative_errors(fit.params_, true_params(model)).items():
        assert abs(error) * abs(true_params(model)[name]) < 5.0 * fit.std_[name], name
    # odd data: the two directions agree
    assert all(abs(value) < 0.05 for value in fit.asymmetry_.values())


@pytest.mark.parametrize("key", ["1", "2", "3", "4"])
def test_classic_model_misses_the_nonlinear_viscous_part(key):
    """Thesis 3.2.2: model (3.5) cannot follow c_v·q̇^(1-δv) over the full range."""
    model = TABLE.models[key]
    qd, tau = plateaus(model, seed=11 + ord(key))
    new = StribeckFit("gear").fit(qd, tau)
    classic = ClassicFit(stribeck=True).fit(qd, tau)
    assert classic.rms_log_error_ >= 2.5 * new.rms_log_error_


def test_classic_model_on_the_bearing_curve():
    """For the bearing model b the classic (3.5) shape is close: T_c + Stribeck drop mimics
    T_vl + asperity decay, only the saturation of T_vl is missed. It is no better than (3.46)."""
    model = TABLE.models["b"]
    qd, tau = plateaus(model, seed=11 + ord("b"))
    new = StribeckFit("bearing").fit(qd, tau)
    classic = ClassicFit(stribeck=True).fit(qd, tau)
    assert classic.rms_log_error_ > 1.05 * new.rms_log_error_


def test_fit_uses_step_one_viscous_start():
    model = TABLE.models["1"]
    qd, tau = plateaus(model, seed=3)
    fit = StribeckFit("gear").fit(qd, tau)
    start = fit.viscous_start_
    # thesis (3.54)-(3.59) alone is already close; the joint refinement is closer
    assert abs(start["delta_v"] / model.delta_v - 1) < 0.15
    assert abs(fit.params_["delta_v"] / model.delta_v - 1) <= abs(
        start["delta_v"] / model.delta_v - 1) + 0.01


def test_asymmetry_is_reported():
    model = TABLE.models["2"]
    qd, tau = plateaus(model, seed=5)
    tau = np.where(qd < 0, 1.2 * tau, tau)  # 20 % more friction moving backwards
    fit = StribeckFit("gear").fit(qd, tau)
    assert fit.asymmetry_["T_aBL"] == pytest.approx(-0.2, abs=0.05)
    assert fit.asymmetry_["c_v"] == pytest.approx(-0.2, abs=0.05)


def test_low_range_classic_fit_like_fig_3_3():
    """Model 1 (full range) vs model 2 (|q̇| <= 0.5 rad/s) of thesis fig. 3.3."""
    model = TABLE.models["1"]
    qd, tau = plateaus(model, seed=7)
    low = np.abs(qd) <= 0.5
    full_fit = ClassicFit().fit(qd, tau)
    low_fit = ClassicFit(max_velocity=0.5).fit(qd, tau)
    assert low_fit.n_plateaus_ == np.count_nonzero(SPEEDS <= 0.5)
    # the low-range model is accurate where it was fitted ...
    assert low_fit.rms_log_error_ < 0.5 * full_fit.rms_log_error(qd[low], tau[low])
    # ... and extrapolates badly to high speeds
    assert low_fit.rms_log_error(qd[~low], tau[~low]) > 3 * full_fit.rms_log_error(
        qd[~low], tau[~low])
    # full-range model 1 has a static friction below Coulomb (negative Stribeck magnitude)
    assert full_fit.params_["stribeck"] < 0


def test_classic_fit_recovers_classic_data_with_asymmetry():
    truth = ClassicFriction(coulomb=0.395, viscous=0.05, stribeck=0.1, qd_s=0.02, delta=1.0,
                            coulomb_neg=-0.435)
    qd, tau = plateaus(truth, seed=9, noise=0.005)
    fit = ClassicFit(stribeck=True, asymmetric=True).fit(qd, tau)
    assert fit.model_.linear_names == ("T_c_pos", "T_c_neg", "c_v", "T_stribeck")
    for name in ("coulomb", "coulomb_neg", "viscous", "stribeck", "qd_s", "delta"):
        assert fit.params_[name] == pytest.approx(getattr(truth, name), rel=0.1), name
    assert fit.rms_log_error_ < 1.5 * 0.005
    symmetric = ClassicFit(stribeck=True).fit(qd, tau)
    assert symmetric.rms_log_error_ > 2 * fit.rms_log_error_


# ------------------------------------------------------------------------------ wrist (3.53)

def wrist_plateaus(seed, presliding=(0.4, -0.7)):
    """Rows (joint, qd5, qd6, tau) from the coupled composition (3.51)-(3.53).

    In (3.53a) q̇7 = 0 and model c sits in pre-sliding at presliding[direction]·T_aBL_7.
    """
    rng = np.random.default_rng(seed)
    asperity_7 = TABLE.models["c"].T_aBL
    rows = []
    for combination in ("3.53a", "3.53b"):
        qd5 = QD
        qd6 = -QD if combination == "3.53a" else QD
        qd = np.zeros((QD.size, 6))
        qd[:, 4], qd[:, 5] = qd5, qd6
        torque = TABLE.torque(qd)
        if combination == "3.53a":
            held = np.where(qd5 > 0, presliding[0], presliding[1]) * asperity_7
            torque[:, 4] += held
            torque[:, 5] += held
        for joint in (5, 6):
            tau = torque[:, joint - 1] * (1.0 + NOISE * rng.standard_normal(QD.size))
            rows.append(np.stack([np.full(QD.size, joint), qd5, qd6, tau], axis=-1))
    return np.concatenate(rows)


def test_wrist_models_recovered():
    presliding = (0.4, -0.7)
    rows = wrist_plateaus(seed=21, presliding=presliding)
    fit = WristStribeckFit().fit(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3])
    asperity_7 = TABLE.models["c"].T_aBL
    assert fit.presliding_offsets_["qd5>0"] == pytest.approx(presliding[0] * asperity_7,
                                                             abs=0.01)
    assert fit.presliding_offsets_["qd5<0"] == pytest.approx(presliding[1] * asperity_7,
                                                             abs=0.01)
    # The wrist data are noisier for each model than a single joint's (the noise is 2 % of the
    # joint torque, which holds two models); δv of a (0.22) and c (0.32) to 10 %.
    wrist_tolerance = dict(TOLERANCE, delta_v=0.10)
    for key in "abc":
        model = TABLE.models[key]
        assert type(fit.models_[key]) is type(model)
        assert_recovered(fit.params_[key], true_params(model), wrist_tolerance)
        assert fit.rms_log_error_[key] < 2.5 * NOISE


def test_wrist_fit_without_presliding_offset():
    rows = wrist_plateaus(seed=22, presliding=(0.0, 0.0))
    fit = WristStribeckFit().fit(*rows.T)
    assert abs(fit.presliding_offsets_["qd5>0"]) < 0.01
    assert_recovered(fit.params_["a"], true_params(TABLE.models["a"]),
                     dict(TOLERANCE, delta_v=0.10))


def test_wrist_rejects_rows_outside_3_53():
    rows = wrist_plateaus(seed=23)
    rows[5, 2] = 0.5 * rows[5, 1]
    with pytest.raises(Rx90Error, match=r"3\.53.*row 5"):
        WristStribeckFit().fit(*rows.T)
    rows = wrist_plateaus(seed=23)
    with pytest.raises(Rx90Error, match="joint 5 or 6"):
        WristStribeckFit().fit(np.where(rows[:, 0] == 6, 4, 5), *rows[:, 1:].T)
    equal_only = rows[rows[:, 1] == rows[:, 2]]
    with pytest.raises(Rx90Error, match="no joint-5 qd6 = -qd5 plateaus"):
        WristStribeckFit().fit(*equal_only.T)


def test_wrist_needs_matching_velocities():
    rows = wrist_plateaus(seed=24)
    opposite = rows[:, 1] == -rows[:, 2]
    rows[opposite, 1] *= 1.1
    rows[opposite, 2] *= 1.1
    with pytest.raises(Rx90Error, match="same qd5"):
        WristStribeckFit().fit(*rows.T)


# ------------------------------------------------------------------------------ temperature

def test_temperature_law_recovered():
    model = TABLE.models["1"]
    beta, reference = 2200.0, celsius_to_kelvin(40.0)
    rng = np.random.default_rng(31)
    qd, tau, temperature = [], [], []
    for i, degC in enumerate((25.0, 35.0, 45.0, 55.0)):
        hot = model.with_linear_values([
            model.T_aBL * (1 + 0.05 * i),  # asperity friction rises slightly (fig. 3.14)
            model.c_v * viscosity_temperature_factor(celsius_to_kelvin(degC), reference, beta)])
        series_qd, series_tau = plateaus(hot, seed=100 + i)
        qd.append(series_qd)
        tau.append(series_tau)
        temperature.append(degC + 0.2 * rng.standard_normal(QD.size))  # measured per plateau
    qd, tau, temperature = map(np.concatenate, (qd, tau, temperature))
    coolest = temperature < 30.0
    base = StribeckFit("gear").fit(qd[coolest], tau[coolest]).model_
    result = fit_temperature(qd, tau, temperature, base)
    assert result.beta_K == pytest.approx(beta, rel=0.10)
    assert abs(result.beta_K - beta) < 5 * result.beta_std_K + 0.02 * beta
    assert result.temperatures_K - 273.15 == pytest.approx([25, 35, 45, 55], abs=0.2)
    assert list(result.n_plateaus) == [20, 20, 20, 20]
    k = result.linear_names.index("c_v")
    assert np.all(np.diff(result.linear_values[:, k]) < 0)  # thinner oil when hot
    model_45 = result.model_at(45.0)
    assert model_45.c_v == pytest.approx(
        model.c_v * viscosity_temperature_factor(celsius_to_kelvin(45.0), reference, beta),
        rel=0.05)


def test_temperature_needs_two_series():
    model = TABLE.models["1"]
    qd, tau = plateaus(model, seed=1)
    with pytest.raises(Rx90Error, match="two or more temperatures"):
        fit_temperature(qd, tau, np.full(qd.shape, 30.0), model)


# ------------------------------------------------------------------------------ bad input

def test_too_few_plateaus():
    model = TABLE.models["1"]
    qd = np.array([0.001, 0.01, 0.1, 1.0, 2.0])
    with pytest.raises(Rx90Error, match="too few plateaus.*5 distinct velocities.*5 param"):
        StribeckFit("gear").fit(np.tile(qd, 4), model.torque(np.tile(qd, 4)))


def test_no_fast_plateau():
    model = TABLE.models["1"]
    qd = np.logspace(-3, np.log10(0.4), 12)
    with pytest.raises(Rx90Error, match=r"no plateau fast enough.*0\.5 rad/s.*fastest 0\.4"):
        StribeckFit("gear").fit(qd, model.torque(qd))


def test_bearing_model_needs_one_fast_plateau():
    """The bearing model (3.46) has no step-1 slope: one fast plateau fixes T_vl (the wrist's model b
    on fleet robots whose bearing friction at 0.6-1.3 rad/s is within the noise); none does not."""
    model = TABLE.models["b"]
    slow = np.logspace(-3, np.log10(0.4), 11)
    qd, tau = plateaus(model, seed=5, qd=np.tile(np.concatenate([slow, [2.6], -slow, [-2.6]]), 3), noise=0.005)
    fitted = StribeckFit("bearing").fit(qd, tau)
    assert abs(fitted.params_["T_vl"] / model.T_vl - 1.0) < 0.05  # measured 0.010 with 0.5 % noise
    assert fitted.rms_log_error_ < 0.01
    with pytest.raises(Rx90Error, match=r"no plateau fast enough.*bearing model.*at least 1.*fastest 0\.4"):
        StribeckFit("bearing").fit(np.concatenate([slow, -slow]), model.torque(np.concatenate([slow, -slow])))


def test_nan_in_input():
    qd, tau = plateaus(TABLE.models["1"], seed=1)
    tau[7] = np.nan
    with pytest.raises(Rx90Error, match="NaN or inf at plateau 7") as info:
        StribeckFit("gear").fit(qd, tau)
    assert info.value.field == "tau"
    assert "\n" not in str(info.value)
    with pytest.raises(Rx90Error, match="qd.*NaN"):
        ClassicFit().fit(np.where(qd > 1, np.inf, qd), tau)


def test_friction_must_oppose_motion():
    qd, tau = plateaus(TABLE.models["3"], seed=1)
    tau[4] = -tau[4]
    with pytest.raises(Rx90Error, match="oppose the motion.*plateau 4"):
        StribeckFit("gear").fit(qd, tau)


def test_other_bad_settings_and_states():
    qd, tau = plateaus(TABLE.models["1"], seed=1)
    with pytest.raises(Rx90Error, match="'gear' or 'bearing'"):
        StribeckFit("worm").fit(qd, tau)
    with pytest.raises(Rx90Error, match="not fitted"):
        StribeckFit().predict(qd)
    with pytest.raises(Rx90Error, match="qd = 0"):
        StribeckFit().fit(np.append(qd, 0.0), np.append(tau, 1.0))
    with pytest.raises(Rx90Error, match="expected 3 values"):
        StribeckFit().fit(qd[:3], tau[:4])
    with pytest.raises(Rx90Error, match="max_velocity"):
        ClassicFit(max_velocity=1e-4).fit(qd, tau)


# ------------------------------------------------------------------------------ property

@settings(max_examples=8, deadline=None)
@given(scale=st.floats(0.01, 100.0))
def test_property_fit_scales_with_torque(scale):
    """Scaling every torque scales the magnitudes and leaves the shape parameters alone."""
    qd, tau = plateaus(TABLE.models["4"], seed=2)
    reference = StribeckFit("gear", n_starts=1).fit(qd, tau)
    scaled = StribeckFit("gear", n_starts=1).fit(qd, scale * tau)
    for name in ("T_aBL", "c_v"):
        assert scaled.params_[name] == pytest.approx(scale * reference.params_[name], rel=1e-4)
    for name in ("qd_s", "delta_a", "delta_v"):
        assert scaled.params_[name] == pytest.approx(reference.params_[name], rel=1e-4)
    assert scaled.rms_log_error_ == pytest.approx(reference.rms_log_error_, rel=1e-4)


def test_wrist_plateau_without_a_sign_within_the_noise_of_its_derived_torque_is_left_out():
    """Model b's samples are the joint-6 (3.53a) torques minus the Tc0 estimate, so their noise is the
    plateau's and the estimate's together: a plateau whose derived torque has the wrong sign within 2
    sigma of that is left out (counted), even where 2 tau_std alone would have refused it (fleet robot
    63839); one far beyond still fails the fit."""
    rows = wrist_plateaus(seed=27)
    tau_std = 0.02 * np.abs(rows[:, 3]) + 1e-3
    joint, qd5, qd6 = rows[:, 0], rows[:, 1], rows[:, 2]
    r = int(np.flatnonzero((joint == 6) & (qd6 == -qd5) & (qd5 == qd5.max()))[0])  # joint 6 at its fastest, (3.53a)
    base = WristStribeckFit().fit(joint, qd5, qd6, rows[:, 3], tau_std)
    spread = base.presliding_offsets_std_["qd5>0"]
    tau, std = rows[:, 3].copy(), tau_std.copy()
    std[r] = 0.3 * spread
    tau[r] = base.presliding_offsets_["qd5>0"] + np.sign(qd5[r]) * 1.2 * spread  # wrong sign for b once Tc0 is off
    fit = WristStribeckFit().fit(joint, qd5, qd6, tau, std)
    derived = tau[r] - fit.presliding_offsets_["qd5>0"]
    sigma = np.hypot(std[r], fit.presliding_offsets_std_["qd5>0"])
    assert np.sign(qd6[r]) * derived < 0 and 2 * std[r] < abs(derived) < 2 * sigma  # the case the old rule refused
    assert fit.excluded_plateaus_["b"] >= 1 and not fit.curves_["b"][2][r]
    tau[r] = base.presliding_offsets_["qd5>0"] + np.sign(qd5[r]) * 20.0 * spread
    with pytest.raises(Rx90Error, match="model b.*oppose the motion"):
        WristStribeckFit().fit(joint, qd5, qd6, tau, std)


def _wrist_with_moving_hold(seed, extra):
    """wrist_plateaus with the held torque Tc0 raised by ``extra`` x T_aBL_7 on the (3.53a) plateaus of
    the second and third highest positive speeds (both joints: one torque acting on both, 3.51-3.52);
    back at the fastest, as robot 5185's (0.39 N·m at 1.28 rad/s, 0.06 at 2.6)."""
    rows = wrist_plateaus(seed=seed)
    top = np.sort(np.unique(rows[:, 1][rows[:, 1] > 0]))[-3:-1]
    moved = np.isin(rows[:, 1], top) & (rows[:, 2] == -rows[:, 1])
    rows[moved, 3] += extra * TABLE.models["c"].T_aBL
    return rows, top


def test_wrist_hold_that_moves_at_the_fastest_plateaus_alone_is_taken_per_velocity(monkeypatch):
    """Fleet robots 5185 and 54704: Tc0 flat over most speeds and higher at a few fast ones, so the
    ratio test calls it constant, and the mean left joint 6's derived torque there with the wrong sign.
    The repeats' scatter (not tau_std, inflated by a ripple the repeats share) shows the departure;
    those velocities take their own Tc0 and model b comes out right. Without the rule it does not."""
    parts = [_wrist_with_moving_hold(seed, 0.6) for seed in (41, 42)]
    rows, top = np.concatenate([p[0] for p in parts]), parts[0][1]
    # joint 5's torque spread within each plateau a ripple's, far above its means' noise (robot 54704)
    tau_std = np.where(rows[:, 0] == 5, 0.3 * np.abs(rows[:, 3]) + 0.05, NOISE * np.abs(rows[:, 3]) + 1e-3)
    args = (rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], tau_std)
    fit = WristStribeckFit().fit(*args)
    assert set(np.round(top, 9)) <= set(fit.presliding_offset_departs_)
    v = -top  # model b at q̇6 = -v, where the hold moved
    truth_b = TABLE.models["b"].torque(v)
    assert np.allclose(fit.models_["b"].torque(v), truth_b, rtol=0.08)
    import rx90.model.friction.fit as fit_module

    monkeypatch.setattr(fit_module, "OFFSET_DEPARTURE", np.inf)  # the mean everywhere, as before
    try:
        old = WristStribeckFit().fit(*args)
    except Rx90Error as exc:
        assert "oppose the motion" in exc.message
    else:
        assert not np.allclose(old.models_["b"].torque(v), truth_b, rtol=0.08)
