"""Appended friction-type effects act natively in the model's closed loop (friction block rows).

A Coulomb level appended by ``diagnose`` (params/1) must simulate exactly as a robot whose own
friction model has that extra Coulomb level (a classic-kind model, thesis 3.5, has one), with the
nonlinear and the LTV arm; and it must differ from the old reference-timed disturbance where the
joint reverses (the level switches with the lagging joint and sticks with it).
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from conftest import ROOT, RX90B

N_MODELS = 7


def _coupling(rx90b):
    return rx90b.friction.coupling_matrix


def test_native_mapping_of_the_friction_terms(rx90b):
    from rx90.model.effects import terms as et

    C = _coupling(rx90b)
    change, rest = et.CoulombFriction(2).native_friction([3.0], C)
    assert np.array_equal(change.level_pos, [0, 3.0, 0, 0, 0, 0, 0]) and np.array_equal(change.level_neg, change.level_pos)
    assert np.array_equal(rest, [0.0])
    change, rest = et.CoulombFriction(6).native_friction([0.5], C)  # joint 6's own model is b (index 5), not c
    assert change.level_pos[5] == 0.5 and np.count_nonzero(change.level_pos) == 1
    # a negative level has no native form (the block floors the asperity level at ~0)
    change, rest = et.CoulombFriction(1).native_friction([-1.0], C)
    assert change is None and np.array_equal(rest, [-1.0])
    # direction-dependent: T+ >= 0 on level_pos, T- <= 0 as -T- on level_neg; the other signs stay
    change, rest = et.AsymmetricFriction(3).native_friction([2.0, 1.0], C)
    assert change.level_pos[2] == 2.0 and change.level_neg[2] == 0.0 and np.array_equal(rest, [0.0, 1.0])
    change, rest = et.AsymmetricFriction(3).native_friction([2.0, -1.5], C)
    assert change.level_neg[2] == 1.5 and np.array_equal(rest, [0.0, 0.0])
    # viscous offset: exact on joints 1-4; joints 5, 6 share model c's viscous torque -> disturbance
    change, rest = et.ViscousDrift(4).native_friction([0.2, 0.1], C)
    assert change.viscous_relative[3] == 0.1 and np.array_equal(rest, [0.2, 0.0])
    change, rest = et.ViscousDrift(5).native_friction([0.2, 0.1], C)
    assert change is None and np.array_equal(rest, [0.2, 0.1])
    # everything else keeps the disturbance
    assert et.PayloadChange().native_friction(np.ones(10), C)[0] is None
    change, rest = et.native_friction_split([(et.CoulombFriction(1), [1.0]), (et.CoulombFriction(1), [2.0]),
                                             (et.PayloadChange(), np.ones(10))], C)
    assert change.level_pos[0] == 3.0 and [t.kind for t, _ in rest] == ["payload"]


def test_friction_change_is_checked_at_bind(rx90b):
    from rx90.errors import Rx90Error
    from rx90.model.closed_loop import FrictionChange, build_closed_loop

    loop = build_closed_loop(rx90b, q0=np.zeros(6), qd0=np.zeros(6))
    FrictionChange(N_MODELS, level_pos=np.full(N_MODELS, 0.1)).bind(loop, None)
    fr = loop.block_index("friction")
    assert np.allclose(loop.params[fr, 0, :N_MODELS], 0.1)
    with pytest.raises(Rx90Error, match="negative"):
        FrictionChange(N_MODELS, level_neg=np.full(N_MODELS, -1.0)).bind(loop, None)
    with pytest.raises(Rx90Error, match="friction models"):
        FrictionChange(6).bind(loop, None)


def _classic(robot, extra_level=None):
    """The robot with classic-kind friction (a Coulomb level of its own), optionally raised on some models."""
    from rx90.model.friction.models import BearingFriction, ClassicFriction, JointFriction

    models = {}
    for m, (key, model) in enumerate(robot.friction.models.items()):
        viscous = model.c_v if not isinstance(model, BearingFriction) else model.T_vl / model.qd_l
        level = 0.5 * model.T_aBL + (0.0 if extra_level is None else extra_level.get(key, 0.0))
        models[key] = ClassicFriction(coulomb=level, viscous=viscous, stribeck=0.5 * model.T_aBL, qd_s=model.qd_s)
    return robot.with_friction(JointFriction(models))


@pytest.fixture(scope="module")
def reversing_seam(tmp_path_factory):
    """A short piece of the line seam across its point nearest to axis 1, where joints 2, 3, 5 reverse."""
    data = yaml.safe_load((ROOT / "configs" / "seams" / "line.yaml").read_text())
    data["points"] = [["0 mm", "330 mm", "0 mm"], ["0 mm", "500 mm", "0 mm"]]
    data["profile"] = {"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"}
    path = tmp_path_factory.mktemp("seam") / "line.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("method", ["nonlinear", "ltv"])
def test_appended_coulomb_simulates_as_the_raised_friction_level(tmp_path, rx90b, reversing_seam, method):
    from rx90.config import load_seam_config
    from rx90.model.effects import terms as et
    from rx90.model.closed_loop import TimeSeriesTorque
    from rx90.model.seam import run as sim
    from rx90.pipeline.diagnose import append_effects, load_appended_effects
    from rx90.pipeline.models import robot_from_params

    level = 2.0  # N·m on joint 2 (model 2), 1.2 % of T_max
    classic = _classic(rx90b)
    params = append_effects(tmp_path / "augmented.parquet", classic, [(et.CoulombFriction(2), [level])])
    model = robot_from_params(RX90B, params)
    effects = load_appended_effects(params, model)
    seam = load_seam_config(reversing_seam)
    appended = sim.run_one(model, seam, method=method, effects=effects)
    raised = sim.run_one(_classic(rx90b, {"2": level}), seam, method=method)
    columns = ["error_x", "error_y", "error_z"] + [f"joint_error{j}" for j in range(1, 7)]
    assert np.array_equal(appended.table[columns].to_numpy(), raised.table[columns].to_numpy())
    assert "extra_tau1" not in appended.table
    assert appended.summary["effect_evaluation"] == {"coulomb(joint=2)": "native: friction block rows"}
    assert appended.summary["native_friction_change"]["level_pos"] == {"2": level}
    if method == "ltv":
        return
    # the old way: the term's torque along the reference as a time-indexed disturbance
    sp = sim.seam_path(seam)
    q_ref, qd_ref = sim.joint_path(model, seam, sp)
    dt = sim.ControllerSettings.from_config(model.config).velocity_period
    t = sp.path.t[0] + dt * np.arange(int(round((sp.path.t[-1] - sp.path.t[0]) / dt)) + 1)
    q, qd, qdd = sim.NominalTrajectory(sp.path.t, q_ref, qd_ref).motion(t, derivatives=2)
    tau = et.effect_torque_along_motion(model, effects, t=t, q=q, qd=qd, qdd=qdd)
    result = sim.simulate(robot=model, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, seed=0,
                          extra_torque=TimeSeriesTorque(t[0], dt, -tau))
    rows = np.arange(0, result.t.size, 4)
    difference = np.abs(result.joint_error[rows, 1] - appended.table["joint_error2"].to_numpy())
    # joint 2 reverses once on this piece: the two differ there, by more than anywhere in steady sliding
    t_rows = result.t[rows]
    reversal = float(sp.path.t[np.flatnonzero(np.diff(np.sign(qd_ref[:, 1])) != 0)[0]])
    near = np.abs(t_rows - reversal) < 0.15
    assert difference[near].max() > 1e-6, difference[near].max()
    assert difference[near].max() > 3.0 * np.median(difference), (difference[near].max(), np.median(difference))
