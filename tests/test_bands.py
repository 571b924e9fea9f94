"""Path-error confidence bands (issue 18): forward sensitivities x identification covariance.

Independent references, not snapshots: a rank-one covariance's band is the nonlinear model's own
response to that parameter change; 20 nonlinear runs with parameters drawn from the covariance
(slow) spread as the band says; the probabilities are the normal distribution's. Plus the stage
(``rx90 simulate --bands``) and its refusals when the covariance is missing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rx90.artefacts import Provenance, load_hdf5, save_hdf5
from rx90.cli import app
from rx90.config import load_seam_config
from rx90.errors import Rx90Error
from rx90.model.seam import bands
from rx90.model.seam import speed
from rx90.model.closed_loop import simulate
from rx90.model.seam.run import check_rows, seam_path_error
from rx90.pipeline.identify import run_identify
from rx90.pipeline.models import load_covariance, robot_from_params
from rx90.pipeline.simulate import run_simulate

from conftest import ROOT, RX90B
from synthetic import excitation_measurement

runner = CliRunner()


def short_line(tmp_path, name="short_line", **changes):
    """A 300 mm line at 200 mm/s with short rests: the shipped line's geometry, fast to simulate."""
    data = yaml.safe_load((ROOT / "configs" / "seams" / "line.yaml").read_text())
    data["name"] = name
    data["points"][1] = ["0 mm", "300 mm", "0 mm"]
    data["speed"] = "200 mm/s"
    data["profile"] = {"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"}
    data.update(changes)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def identified(tmp_path_factory, rx90b):
    """params/1 + svd.h5 from synthetic excitation data with 1 % of T_max torque noise."""
    tmp = tmp_path_factory.mktemp("ident")
    data = excitation_measurement(tmp / "m.parquet", rx90b, seed=1, noise_std=0.01 * rx90b.max_joint_torque)
    result = run_identify(robot_path=RX90B, data=[data], out=tmp / "ident", n_singular=30, figures=False)  # the data come from the priors: cross-validation alone keeps r = 1, one direction
    robot = robot_from_params(RX90B, result.params_path)
    return tmp, result, robot, load_covariance(result.params_path, robot)


@pytest.fixture(scope="module")
def line_reference(tmp_path_factory, identified):
    _, _, robot, _ = identified
    seam = load_seam_config(short_line(tmp_path_factory.mktemp("seam")))
    path = speed.linearise_path(robot, seam)
    sp, q_ref, qd_ref = speed.speed_reference(path, robot, seam.speed)
    return seam, sp, q_ref, qd_ref, speed.speed_ltv_model(path, robot, sp, q_ref, qd_ref)


def _nonlinear_error(robot, sp, q_ref, qd_ref, rows=None):
    result = simulate(robot=robot, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, quantisation=False)
    rows = check_rows(result) if rows is None else rows
    return seam_path_error(robot, sp, result, rows), rows


def test_a_rank_one_band_is_the_nonlinear_response_to_that_parameter_change(identified, line_reference):
    """Σ = δp δp^T: σ(t) must be |e(p + δp) - e(p)| of the nonlinear closed loop (an independent engine run)."""
    _, _, robot, covariance = identified
    _, sp, q_ref, qd_ref, model = line_reference
    factor = bands.covariance_factor(covariance)
    delta = 5.0 * factor[:, 0]  # the most uncertain direction, 5 sigma: a response well above rounding
    band = bands.path_error_band(robot, sp, q_ref, qd_ref, ltv_model=model, covariance=np.outer(delta, delta))
    assert band.responses.shape[0] == 1 and band.rank == 1
    nominal, rows = _nonlinear_error(robot, sp, q_ref, qd_ref)
    moved, _ = _nonlinear_error(robot.with_parameters(robot.parameters + delta), sp, q_ref, qd_ref, rows)
    response = np.abs(moved - nominal)[: band.sigma.shape[0], 1:]
    for k in range(2):
        peak = int(np.argmax(response[:, k]))
        assert response[peak, k] > 1e-8  # the parameter change moves the focal point
        assert band.sigma[peak, k] == pytest.approx(response[peak, k], rel=0.1)
        assert np.max(np.abs(band.sigma[:, k] - response[:, k])) < 0.1 * response[peak, k]


def test_the_one_pass_responses_are_those_of_one_ltv_run_per_direction(identified, line_reference):
    """All directions along one base run (shared W, interpolation; friction per direction) against k runs."""
    _, _, robot, covariance = identified
    _, sp, q_ref, qd_ref, model = line_reference
    one = bands.path_error_band(robot, sp, q_ref, qd_ref, ltv_model=model, covariance=covariance, max_directions=3)
    runs = bands.path_error_band(robot, sp, q_ref, qd_ref, ltv_model=model, covariance=covariance, max_directions=3,
                                 one_pass=False)
    assert one.responses.shape == runs.responses.shape == (3,) + one.sigma.shape
    for i in range(3):
        peak = np.abs(runs.responses[i]).max()
        assert peak > 1e-9 and np.abs(one.responses[i] - runs.responses[i]).max() < 2e-3 * peak
    np.testing.assert_allclose(one.sigma.max(axis=0), runs.sigma.max(axis=0), rtol=2e-3)


def test_band_scales_with_the_root_of_the_covariance(identified, line_reference):
    _, _, robot, covariance = identified
    _, sp, q_ref, qd_ref, model = line_reference
    one = bands.path_error_band(robot, sp, q_ref, qd_ref, ltv_model=model, covariance=covariance, max_directions=2)
    four = bands.path_error_band(robot, sp, q_ref, qd_ref, ltv_model=model, covariance=4.0 * covariance, max_directions=2)
    np.testing.assert_allclose(four.directions, 2.0 * one.directions, rtol=1e-9, atol=1e-14)
    big = one.sigma > 0.1 * one.sigma.max(axis=0)
    ratio = four.sigma[big] / one.sigma[big]  # linear to first order; friction at the reversals is not
    assert np.median(ratio) == pytest.approx(2.0, rel=0.01) and np.all(np.abs(ratio - 2.0) < 0.2)
    summary = one.summary()
    assert summary["directions"] == 2 and 0 < summary["captured_energy"] <= 1
    assert summary["max_sigma_y_mm"] == pytest.approx(one.sigma[:, 0].max() * 1e3)


def test_probabilities_are_those_of_the_normal_distribution():
    tolerance = np.array([1.0, 1.0])
    sigma_one = np.ones((3, 1, 2)) * np.array([1.0, 0.0])  # y: sigma 1, z: none
    nominal = np.zeros((3, 2))
    per_sample, anywhere = bands._probabilities(nominal, sigma_one[:1] * np.ones((1, 3, 2)), np.abs(sigma_one[0]) *
                                                np.ones((3, 2)), tolerance, 200000, 0)
    assert per_sample == pytest.approx(0.3173, abs=1e-4)  # P(|N(0,1)| > 1)
    assert anywhere == pytest.approx(0.3173, abs=0.005)  # one direction: the samples move together
    responses = np.zeros((2, 2, 2))
    responses[0, 0, 0] = responses[1, 1, 0] = 1.0  # two samples with independent errors
    per_sample, anywhere = bands._probabilities(np.zeros((2, 2)), responses, np.array([[1.0, 0], [1.0, 0]]),
                                                tolerance, 200000, 1)
    assert anywhere == pytest.approx(1 - (1 - 0.3173) ** 2, abs=0.005)
    assert bands._probabilities(np.array([[1.5, 0.0]]), np.zeros((1, 1, 2)), np.zeros((1, 2)), tolerance, 10, 0) == (1.0, 1.0)


def test_covariance_factor_refuses_what_is_not_a_covariance():
    with pytest.raises(Rx90Error, match="square"):
        bands.covariance_factor(np.ones((3, 2)))
    with pytest.raises(Rx90Error, match="non-finite"):
        bands.covariance_factor(np.full((2, 2), np.nan))
    with pytest.raises(Rx90Error, match="positive semi-definite"):
        bands.covariance_factor(np.diag([1.0, -1.0]))
    with pytest.raises(Rx90Error, match="zero"):
        bands.covariance_factor(np.zeros((2, 2)))
    factor = bands.covariance_factor(np.array([[4.0, 2.0], [2.0, 1.0]]))
    np.testing.assert_allclose(factor @ factor.T, [[4.0, 2.0], [2.0, 1.0]], atol=1e-12)


def test_simulate_bands_writes_the_band_into_simulation_1_and_the_figure(identified, tmp_path):
    _, result, _, _ = identified
    seam = short_line(tmp_path)
    out = tmp_path / "out"
    sim = run_simulate(seam_path_file=seam, robot_path=RX90B, out=out, params=result.params_path, bands=True)
    run = sim.runs[0]
    band = run.summary["band"]
    assert band["sigmas"] == 2.0 and band["max_sigma_y_mm"] > 0 and 0.0 <= band["probability_outside_tolerance"] <= 1.0
    assert {"band_sigma_y", "band_sigma_z"} <= set(run.table.columns)
    assert np.nanmax(run.table["band_sigma_y"]) * 1e3 == pytest.approx(band["max_sigma_y_mm"])
    assert (out / "short_line_path_error.png").stat().st_size > 0
    stored = json.loads((out / "short_line.summary.json").read_text())
    assert stored["runs"][0]["band"]["directions"] == band["directions"]


def test_a_band_without_a_covariance_exits_2_naming_what_is_missing(identified, tmp_path):
    _, result, robot, _ = identified
    seam = short_line(tmp_path)
    base = ["simulate", "--seam", str(seam), "--robot", str(RX90B), "--out", str(tmp_path / "o"), "--bands"]
    priors = runner.invoke(app, base)
    assert priors.exit_code == 2 and "--params" in priors.output and "config priors have none" in priors.output
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "params.parquet").write_bytes(result.params_path.read_bytes())
    missing = runner.invoke(app, base + ["--params", str(alone / "params.parquet")])
    assert missing.exit_code == 2 and "svd.h5" in missing.output and "missing" in missing.output
    arrays, _ = load_hdf5(result.svd_path, "svd/1")
    del arrays["covariance"]
    save_hdf5(alone / "svd.h5", arrays, Provenance.new("svd/1", "tests", {}))
    without = runner.invoke(app, base + ["--params", str(alone / "params.parquet")])
    assert without.exit_code == 2 and "no dataset 'covariance'" in without.output
    with pytest.raises(Rx90Error, match="shape"):
        arrays["covariance"] = np.eye(3)
        save_hdf5(alone / "svd.h5", arrays, Provenance.new("svd/1", "tests", {}))
        load_covariance(alone / "params.parquet", robot)


@pytest.mark.slow
def test_band_against_monte_carlo_of_20_nonlinear_runs(identified, line_reference):
    """Issue 18: at the peak the band's width is within 30 % of the spread of 20 nonlinear runs whose
    parameters are drawn from the covariance (quantisation off in both: the parameters' share)."""
    _, _, robot, covariance = identified
    _, sp, q_ref, qd_ref, model = line_reference
    nominal, rows = _nonlinear_error(robot, sp, q_ref, qd_ref)
    band = bands.path_error_band(robot, sp, q_ref, qd_ref, ltv_model=model, covariance=covariance, nominal_error=nominal)
    factor = bands.covariance_factor(covariance)
    rng = np.random.default_rng(2026)
    draws = np.stack([_nonlinear_error(robot.with_parameters(robot.parameters + factor @ rng.standard_normal(factor.shape[1])),
                                       sp, q_ref, qd_ref, rows)[0][:, 1:] for _ in range(20)])
    spread = draws.std(axis=0, ddof=1)[: band.sigma.shape[0]]
    for k in range(2):
        peak = int(np.argmax(np.abs(nominal[: band.sigma.shape[0], 1 + k])))
        assert band.sigma[peak, k] == pytest.approx(spread[peak, k], rel=0.3)
        assert band.sigma[:, k].max() == pytest.approx(spread[:, k].max(), rel=0.3)
