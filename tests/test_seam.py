"""Seam files and their Cartesian references: geometry, blend close to an arc, profile, errors."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml

from rx90.config import load_config, load_seam_config
from rx90.errors import ConfigError, Rx90Error
from rx90.model.seam.cartesian import joint_reference
from rx90.model.seam.geometry import SeamGeometry, _bezier, seam_path

from conftest import ROOT

SEAMS = ROOT / "configs" / "seams"


@pytest.mark.parametrize("name", ["line", "corner_follow", "corner_follow_g2", "corner_fixed"])
def test_shipped_seams_reach_and_are_smooth(name, rx90b):
    seam = load_seam_config(SEAMS / f"{name}.yaml")
    sp = seam_path(seam)
    path = sp.path
    assert path.rate_hz == pytest.approx(250.0)
    assert path.speed.max() == pytest.approx(0.1, rel=1e-6)
    assert path.distance[-1] == pytest.approx(sp.geometry.length, abs=1e-9)
    q, qd = joint_reference(rx90b, path)
    poses = rx90b.fk(q)
    assert np.abs(poses[:, :3, 3] - path.T_world_tcp[:, :3, 3]).max() < 1e-9
    # positions continuous: no step larger than speed x dt
    steps = np.linalg.norm(np.diff(path.T_world_tcp[:, :3, 3], axis=0), axis=1)
    assert steps.max() <= 0.1 / 250 * (1 + 1e-4)
    # the twist is the derivative of the pose
    dp = np.gradient(path.T_world_tcp[:, :3, 3], path.t, axis=0)
    assert np.abs(dp - path.twist[:, :3]).max() < 2e-3
    assert load_config(SEAMS / f"{name}.yaml").name == name


def test_corner_blend_is_close_to_the_arc_and_tangent_continuous():
    r = 0.1
    geometry = SeamGeometry(np.array([[0.0, 0, 0], [0, 1.0, 0], [1.0, 1.0, 0]]), [r])
    blend = next(p for p in geometry.pieces if p.kind == "blend")
    point, _ = _bezier(blend.control, np.linspace(0, 1, 2001))
    distance = np.linalg.norm(point - np.array([r, 1.0 - r, 0.0]), axis=1)
    assert np.abs(distance - r).max() < 3e-4 * r
    assert blend.length == pytest.approx(np.pi / 2 * r, rel=1e-3)
    s = np.linspace(0, geometry.length, 5001)
    _, tangent = geometry.evaluate(s)
    assert np.abs(np.diff(tangent, axis=0)).max() < 5e-3  # no kink
    assert geometry.length == pytest.approx(2 * (1 - r) + np.pi / 2 * r, rel=1e-4)


@pytest.mark.parametrize("turn_deg", [90.0, 45.0, 135.0])
def test_g2_blend_is_curvature_continuous_with_peak_curvature_one_over_r(turn_deg):
    """blend: g2 starts and ends with zero curvature (no step in a following head's yaw rate), peaks at 1/r."""
    from rx90.model.seam.geometry import _curvature

    r, turn = 0.05, math.radians(turn_deg)
    out = np.array([math.sin(turn), math.cos(turn), 0.0])
    pts = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 0.0], out])
    arc = SeamGeometry(pts, [r], "arc")
    g2 = SeamGeometry(pts, [r], "g2")
    blend = next(p for p in g2.pieces if p.kind == "blend")
    kappa = _curvature(blend.control, np.linspace(0.0, 1.0, 4001))
    assert kappa[0] < 1e-9 and kappa[-1] < 1e-9
    assert kappa.max() == pytest.approx(1.0 / r, rel=1e-3)
    arc_blend = next(p for p in arc.pieces if p.kind == "blend")
    arc_kappa = _curvature(arc_blend.control, np.array([0.0, 1.0]))
    assert np.all(arc_kappa == pytest.approx(1.0 / r, rel=0.15))  # the arc blend jumps from 0 to about 1/r
    # a longer, tangent-continuous blend whose curvature changes in small steps along the arc length
    assert blend.length > arc_blend.length
    def curvature_steps(geometry):
        s = np.linspace(0.0, geometry.length, 20001)
        _, tangent = geometry.evaluate(s)
        heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
        assert abs(heading[-1] - heading[0]) == pytest.approx(turn, abs=1e-9)
        return np.abs(np.diff(np.abs(np.diff(heading)) / np.diff(s))).max()

    assert curvature_steps(arc) > 0.5 / r  # from 0 to 1/r where the arc meets the lines
    assert curvature_steps(g2) < 0.05 / r
    with pytest.raises(Rx90Error, match="blend"):
        SeamGeometry(pts, [r], "clothoid")


def test_fixed_orientation_keeps_the_tool_rotation():
    seam = load_seam_config(SEAMS / "corner_fixed.yaml")
    sp = seam_path(seam)
    R = sp.path.T_world_tcp[:, :3, :3]
    assert np.abs(R - R[0]).max() < 1e-12
    # but the seam frame turns by 90 degrees
    assert sp.R_world_seam[0][:, 0] @ sp.R_world_seam[-1][:, 0] == pytest.approx(0.0, abs=1e-9)


def test_radius_override_and_too_large_radius():
    seam = load_seam_config(SEAMS / "corner_follow.yaml")
    small = seam_path(seam, radius=0.01)
    assert small.geometry.length > seam_path(seam).geometry.length
    from rx90.errors import Rx90Error

    with pytest.raises(Rx90Error, match="too short"):
        seam_path(seam, radius=0.5)


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda d: d.update(points=[[0, 0, 0]]), "points"),
        (lambda d: d.update(type="corner", radius=None), "corner"),
        (lambda d: d.update(speed="-5 mm/s"), "speed"),
        (lambda d: d.update(orientation="sideways"), "orientation"),
        (lambda d: d.update(points=[[0, 0, 0], [0, 0, 0]]), "coincide"),
        (lambda d: d.update(tolerance={"lateral": "0.1 furlong"}), "tolerance.lateral"),
        (lambda d: d["profile"].update(acceleration_time="0.25 s"), "not both"),
        (lambda d: d["profile"].update(max_acceleration="-1 m/s^2"), "profile.max_acceleration"),
    ],
)
def test_broken_seam_files_name_the_field(tmp_path, change, field):
    data = yaml.safe_load((SEAMS / "line.yaml").read_text())
    data = copy.deepcopy(data)
    change(data)
    path = tmp_path / "bad_seam.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as info:
        load_seam_config(path)
    line = info.value.one_line()
    assert "bad_seam.yaml" in line and field in line, line


def test_profile_by_peak_acceleration_lengthens_the_ramp_with_speed():
    """A ramp set by its peak acceleration (the line seam, 0.8 m/s^2): 0.25 s at 100 mm/s as in
    thesis 5.4, 1.25 s at 500 mm/s, and the peak acceleration the same at every speed."""
    seam = load_seam_config(SEAMS / "line.yaml")
    assert seam.profile.max_acceleration == pytest.approx(0.8)
    for speed, ramp in ((0.1, 0.25), (0.5, 1.25)):
        assert seam.profile.ramp_time(speed) == pytest.approx(ramp)
        path = seam_path(seam, speed=speed).path
        assert np.abs(path.acceleration).max() == pytest.approx(0.8, rel=1e-3)
        moving = path.t[path.speed > 0]
        assert moving[-1] - moving[0] == pytest.approx(seam_path(seam, speed=speed).geometry.length / speed + ramp, abs=0.01)
    fixed = seam.model_copy(update={"profile": seam.profile.model_copy(update={"max_acceleration": None, "acceleration_time": 0.25})})
    assert np.abs(seam_path(fixed, speed=0.5).path.acceleration).max() == pytest.approx(4.0, rel=1e-3)
