"""The KR 300's missing counterbalance found by ``rx90 diagnose`` on run A (developed on run A only).

The config without its ``spring`` section (made here) leaves joint 2 with the gas spring's
thousands of N·m; the diagnosis must name a position-dependent torque on joint 2
(:class:`rx90.model.effects.terms.PositionTorque`, a Legendre series in q2, not the gas law) and
adding it must shrink joint 2's rms residual at least 5x. With the counterbalance in the config,
no position-dependent torque is named on joint 2. Model: the config's priors (no identified KR 300
model yet; the priors' gravity errors show as motor-constant or joint-3 terms, reported, not tested).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rx90.cli import app
from rx90.model.effects import terms as et

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "kuka_kr300"
KR300 = ROOT / "configs" / "robots" / "kr300.yaml"


def _import(run: str, out: Path) -> Path:
    mat = DATA / f"run_{run}.mat"
    args = ["import", "--robot", str(KR300), "--time", f"{mat}:rec.time_cont", "--positions", f"{mat}:rec.act_pos_mot_deg",
            "--position-unit", "deg", "--joint-offset", "0,-90,90,0,0,0", "--torques", f"{mat}:rec.act_torque_abs_nm",
            "--torque-side", "motor", "--velocities", f"{mat}:rec.act_vel_mot_deg_per_s", "--velocity-unit", "deg/s",
            "--link-positions", f"{mat}:rec.act_pos_se_deg", "--link-joints", "1,2,3", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return out / f"run_{run}.parquet"


@pytest.fixture(scope="module")
def run_a(tmp_path_factory) -> Path:
    return _import("A", tmp_path_factory.mktemp("kr300_run_a"))


@pytest.fixture(scope="module")
def stripped_config(tmp_path_factory) -> Path:
    """configs/robots/kr300.yaml without its counterbalance (the same robot name, so its logs load)."""
    data = yaml.safe_load(KR300.read_text())
    data.pop("spring")
    path = tmp_path_factory.mktemp("kr300_cfg") / "kr300_no_spring.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _diagnose(config: Path, data: Path, out: Path):
    from rx90.pipeline.diagnose import run_diagnose

    return run_diagnose(robot_path=config, params=None, data=[data], out=out, force=True, figures=False, tracking=False)


@pytest.mark.slow
def test_missing_counterbalance_is_named_a_position_torque_on_joint_2_and_shrinks_it_5x(run_a, stripped_config, tmp_path):
    result = _diagnose(stripped_config, run_a, tmp_path / "diag")
    named = [(e["name"], e["joints"]) for e in result.summary["effects"]]
    assert any(name == "position_torque" and 2 in joints for name, joints in named), named
    before, after = result.summary["residual_rms_before"][1], result.summary["residual_rms_after"][1]
    assert after * 5.0 <= before, (before, after, named)
    # the named torque alone (the other named effects act on other joints) does the shrinking
    effect = next(e for e in result.selector.effects_ if e.kind == "position_torque" and 2 in e.joints)
    residual = np.asarray(result.selector.residual_before_)[:, 1] - effect.torque[:, 1]
    assert np.sqrt(np.mean(residual**2)) * 5.0 <= before
    # a counterbalance holds the arm up: the named torque is thousands of N·m and of the gas spring's sign
    # (the priors without it leave a positive mean residual on joint 2, the spring's pull)
    assert np.mean(effect.torque[:, 1]) > 1000.0


@pytest.mark.slow
def test_with_the_counterbalance_no_position_torque_is_named_on_joint_2(run_a, tmp_path):
    result = _diagnose(KR300, run_a, tmp_path / "diag")
    named = [(e["name"], e["joints"]) for e in result.summary["effects"]]
    assert not any(name == "position_torque" and 2 in joints for name, joints in named), named


def test_position_torque_identities():
    term = et.PositionTorque(2, -1.5, -1.0, degree=4)
    q = np.linspace(-1.5, -1.0, 20001)
    values = np.array([300.0, -200.0, 50.0, 10.0, -5.0])
    torque = term.basis(q) @ values
    # headline: the rms over the uniformly travelled range, exactly sqrt(sum a_i^2/(2i+1)) (Legendre orthogonality)
    head = term.summary(values, np.eye(5))
    mean_square = np.sum(0.5 * (torque[1:] ** 2 + torque[:-1] ** 2) * np.diff(q)) / (q[-1] - q[0])  # trapezoid
    assert head["magnitude"] == pytest.approx(np.sqrt(mean_square), rel=1e-6)
    # outside the range: continued by the tangent (value and slope continuous at the ends)
    h = 1e-6
    for end, side in ((-1.0, 1.0), (-1.5, -1.0)):
        inside, outside = term.basis(np.array([end - side * h])) @ values, term.basis(np.array([end + side * h])) @ values
        far = term.basis(np.array([end + side * 0.1])) @ values
        slope = (term.basis(np.array([end])) @ values - inside) / (side * h)  # d tau / d q at the end
        assert outside == pytest.approx(inside, abs=1e-2)  # 2h x a slope of ~1e3 N·m/rad apart
        assert far == pytest.approx(term.basis(np.array([end])) @ values + slope * side * 0.1, rel=1e-3)
    rebuilt = et.term_from_spec(term.spec())
    assert rebuilt == term and rebuilt.names == term.names
    assert "position_torque" in {c["name"] for c in et.list_candidates()}
    with pytest.raises(Exception, match="q_hi > q_lo"):
        et.PositionTorque(2, 1.0, 0.5)
