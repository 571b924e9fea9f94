"""Perturbation method (thesis 5.3, 5.4.2) against the nonlinear closed loop, on the 12 s straight line.

Issue 32 item 5 (``single``, run alone with ``--single``): one LTV run of the line against one
nonlinear run (:func:`rx90.model.closed_loop.simulate`), best of ``repeats`` interleaved runs so
that machine load hits all alike, in wall-clock and in CPU time (``time.process_time``: the
machine is shared, CPU time is the steadier ratio). The LTV run is
:func:`rx90.model.ltv.perturbation.simulate_perturbation` with output equation and validity
check, on the default ``discrete`` loop (:mod:`rx90.model.ltv.discrete`: the arm's exact
zero-order-hold discretisation per segment, the cascade's kernels in fixed order, friction
linearised about the nominal in sliding) and on the former ``ros2`` loop (the engine's stages
and dispatch). Ratios excluding and including the one-off preprocessing (linearisation at 300
points and the discretisation, plus the first LTV run of a fresh model, which fills the model's
friction table and set-point tables that its later runs reuse), the peak and median path-error
difference to the nonlinear run [µm], and where the discrete loop's time goes (its numba loop
in wall and CPU time; the driver's recording of 15 signals at 4 kHz, measured bare; the rest
outside the loop: driver set-up, output equation, validity).

Figures (issue 32, four whole runs of the final code under a load average of 5.7-7.0 from other
jobs): nonlinear 0.44-0.64 s of CPU, LTV 0.036-0.060 s, **10.7-13.8x** in CPU time (wall
11.2-14.1x); the first run of a fresh model 0.050-0.075 s, 0.73-0.88 with the one-off
preprocessing; peak path-error difference 0.107 µm (median 0.015 µm), the same to the bit as
before. Before (the same benchmark): LTV 0.073-0.083 s against 0.40-0.48 s, 5.4-6.2x. See
docs/ltv.md for what changed and where the time goes.

``--sweep BEFORE_CHECKOUT --params PARAMS`` times the demo's 180-row sweep (``make demo``'s
``rx90 sweep`` of 4 seams x 9 speeds x 5 placements, 2 workers) with the code of another checkout
(before) and of this one (after), interleaved. Measured against /work/main with the demo's
identified model, one run each under a load average of 11-16: 230 s before, 204 s after (1.13x).

Issue 18 (one linearisation, many answers), in the same run:

* ``sweep``: a 10-speed sweep of the line (100-550 mm/s) from one path linearisation
  (:func:`rx90.model.seam.speed.linearise_path`, speed-scaled LTV models, no dynamics call per speed,
  the rest before the motion integrated once for all speeds: :func:`rx90.model.seam.speed.shared_start`),
  each speed evaluated as ``rx90 simulate`` does (path error, stretches, trips); ratios to one
  nonlinear run of the line at 100 mm/s, bare (:func:`~rx90.model.closed_loop.simulate`) and as
  ``rx90 simulate`` evaluates it (:func:`~rx90.model.seam.run.run_one`); the speed-scaled LTV
  checked against nonlinear runs at the slowest and the fastest speed.
* ``band``: the ±2σ path-error band of the line at 100 mm/s from the covariance of an
  identification on synthetic data (1 % of T_max torque noise; all parameter directions in one
  pass along the base LTV run, :class:`rx90.model.ltv.perturbation.LTVSensitivityArm`): its time against one
  nonlinear run, and σ against the spread of 20 nonlinear runs with parameters drawn from the
  covariance (quantisation off in both, at the peak of the path error and the largest σ).
* ``max_speed``: :func:`rx90.model.seam.speed.find_max_speed` on a 300 mm line (0.25 s ramps, ±0.05 mm
  tolerance: the path error grows smoothly with the speed) against a brute-force scan of nonlinear
  runs in 2 % steps from the seam's programmed speed until the verdict changes: the two answers
  and times. (On ``corner_follow.yaml`` the verdict is not monotonic in the speed - it passes at
  71 mm/s between failures at 59-68 and 74-110 mm/s - so "the highest speed" depends on where a
  scan starts; see the report of issue 18.)

Load on a shared machine changes every time; each ratio is the best of two interleaved repeats.

Figures (issue 18 targets: at most 3x one nonlinear run; 2-core machine under a load average of
about 7 from other jobs, so absolute times are 1.5-2x those of a quiet machine). Before the
one-pass band and the sweep's shared start, interleaved with the code after them in the same
conditions (best of 2 x 2): sweep 3.5-3.6x, band 3.5-3.8x; after: sweep 2.3-2.4x (2.5x in a
whole run of this script; 2.2x against ``run_one``), band 2.0-2.1x (2.2x here). Band against the
Monte Carlo at the peak: σ_y / spread 1.00, σ_z / spread 0.78 (the same as k separate runs: the
one-pass responses equal them to 1e-4). Where the time goes now: the sweep is its LTV loops
(about 60 %: 54 s of closed loop for the 12 s of the nonlinear run, at 0.32 of its cost per
step), the path linearisation (IK and RNEA derivatives, about 15 %) and per speed the reference,
the speed-scaled model and the evaluation (about 25 %); the band is the base run plus six
perturbation columns (about half an LTV step per column: the controller and
the friction models of each column) and the path linearisation.

Run: ``.venv/bin/python benchmarks/bench_ltv.py [--single | --sweep BEFORE_CHECKOUT --params PARAMS]``.
"""

from __future__ import annotations

import rx90  # noqa: F401  first: its one-BLAS-thread default must act before numpy loads

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
import pinocchio as pin

from rx90.config import load_seam_config
from rx90.model.seam import bands
from rx90.model.ltv import perturbation as ltv
from rx90.model.seam import speed
from rx90.model.closed_loop import simulate
from rx90.model.closed_loop.kernels import record_bus
from rx90.model.arm.robot import load_robot
from rx90.model.seam.geometry import seam_path
from rx90.model.seam.run import check_rows, run_one, seam_path_error
from rx90.pipeline.identify import run_identify
from rx90.pipeline.models import load_covariance, robot_from_params
from rx90.pipeline.preprocess import compare_with_nonlinear
from rx90.pipeline.simulate import joint_path

ROOT = Path(__file__).resolve().parents[1]


class _TimedArm(ltv.LTVArm):
    """The LTV arm, recording the wall and CPU time of its numba loop."""

    loop_s = loop_cpu_s = 0.0

    def run(self, loop, *args):
        start, cpu = time.perf_counter(), time.process_time()
        out = super().run(loop, *args)
        self.loop_s, self.loop_cpu_s = time.perf_counter() - start, time.process_time() - cpu
        return out


@numba.njit(cache=False)
def _record_only(n_ticks, bus, record, record_rows):
    """The driver's recording of the bus rows at every tick, bare (what every closed-loop run pays)."""
    for k in range(n_ticks):
        bus[0, 0] = k
        record_bus(bus, record, record_rows, k)


def _pinocchio_per_step(robot, q: np.ndarray, qd: np.ndarray) -> float:
    """Seconds per step of the nonlinear arm's Pinocchio calls (crba + 2 rnea), bare."""
    model, data = robot.model, robot.model.createData()
    zero = np.zeros(6)
    start = time.perf_counter()
    for k in range(q.shape[0]):
        pin.crba(model, data, q[k])
        pin.rnea(model, data, q[k], qd[k], zero)
        pin.rnea(model, data, q[k], qd[k], zero)
    return (time.perf_counter() - start) / q.shape[0]


def _timed(call):
    start, cpu = time.perf_counter(), time.process_time()
    out = call()
    return out, time.perf_counter() - start, time.process_time() - cpu


def single(repeats: int = 5, points: int = ltv.DEFAULT_POINTS) -> dict:
    """Issue 32 item 5: one LTV run of the line against one nonlinear run (see the module docstring)."""
    robot = load_robot(ROOT / "configs" / "robots" / "rx90b.yaml")
    seam = load_seam_config(ROOT / "configs" / "seams" / "line.yaml")
    sp = seam_path(seam)
    q_ref, qd_ref = joint_path(robot, seam, sp)
    t_ref = sp.path.t
    reference = {"q_ref": q_ref, "t_ref": t_ref, "qd_ref": qd_ref}
    h = robot.controller_settings().velocity_period
    start = time.perf_counter()  # warm-up: load or compile the kernels of both engines and both LTV loops
    model = ltv.linearise_trajectory(robot, **reference, n_points=points)
    short = {k: v[:50] for k, v in reference.items()}
    simulate(robot=robot, **short)
    simulate(robot=robot, **short, arm=model.arm())
    simulate(robot=robot, **short, arm=model.arm(scheme="ros2"))
    model.tip_output(t_ref[:2], q_ref[:2])
    warm_up_s = time.perf_counter() - start

    one_off = []  # per fresh model: linearisation, discretisation and its first LTV run (which fills the
    for _ in range(2):  # model's friction table and set-point tables that its later runs reuse)
        model, wall_lin, cpu_lin = _timed(lambda: ltv.linearise_trajectory(robot, **reference, n_points=points))
        _, wall_dis, cpu_dis = _timed(lambda: model.discretisation(h))
        _, wall_first, cpu_first = _timed(lambda: ltv.simulate_perturbation(robot=robot, ltv=model, **reference))
        one_off.append((wall_lin + wall_dis, cpu_lin + cpu_dis, wall_dis, wall_first, cpu_first))
    one_off_wall, one_off_cpu, discretise_wall, first_wall, first_cpu = (min(x) for x in zip(*one_off))

    times = {"nonlinear": [], "discrete": [], "ros2": [], "loop": []}
    for _ in range(repeats):
        nonlinear, wall, cpu = _timed(lambda: simulate(robot=robot, **reference))
        times["nonlinear"].append((wall, cpu))
        arm = _TimedArm(model)
        result, wall, cpu = _timed(lambda: ltv.simulate_perturbation(robot=robot, ltv=model, **reference, arm=arm))
        times["discrete"].append((wall, cpu))
        times["loop"].append((arm.loop_s, arm.loop_cpu_s))
        ros2, wall, cpu = _timed(lambda: ltv.simulate_perturbation(robot=robot, ltv=model, **reference,
                                                                   arm=model.arm(scheme="ros2")))
        times["ros2"].append((wall, cpu))
    best = {k: tuple(min(x) for x in zip(*v)) for k, v in times.items()}
    n_steps = nonlinear.t.size - 1
    bus = np.zeros((40, 7))
    rows = np.arange(15, dtype=np.int64)
    _record_only(10, bus, np.zeros((15, 10, 7)), rows)  # compile
    record = np.zeros((15, n_steps + 1, 7))
    _, record_s, _ = _timed(lambda: _record_only(n_steps + 1, bus, record, rows))
    fine_q = model.nominal.motion(t_ref[0] + np.arange(0, n_steps, 4) * h, 0)[0]
    pinocchio_s = _pinocchio_per_step(robot, fine_q, fine_q * 0.0 + qd_ref[0])
    accuracy = compare_with_nonlinear(robot, sp, result, nonlinear)
    accuracy_ros2 = compare_with_nonlinear(robot, sp, ros2, nonlinear)
    (nl_wall, nl_cpu), (lt_wall, lt_cpu), (r2_wall, r2_cpu) = best["nonlinear"], best["discrete"], best["ros2"]
    return {
        "experiment": "configs/seams/line.yaml (thesis 5.4 straight line, 100 mm/s, 12 s), LuGre, quantisation on",
        "points": model.n_points, "segments": model.n_points - 1, "steps": n_steps, "repeats": repeats,
        "one_off_s (linearisation at the points + ZOH discretisation; wall, cpu)": [one_off_wall, one_off_cpu],
        "discretisation_s (wall)": discretise_wall,
        "nonlinear_simulate_s (wall, cpu)": [nl_wall, nl_cpu],
        "ltv_discrete_simulate_s (wall, cpu)": [lt_wall, lt_cpu],
        "ltv_ros2_simulate_s (wall, cpu)": [r2_wall, r2_cpu],
        "ratio_nonlinear_to_ltv_excluding_one_off (wall, cpu)": [nl_wall / lt_wall, nl_cpu / lt_cpu],
        "ltv_first_run_of_a_model_s (wall, cpu)": [first_wall, first_cpu],
        "ratio_nonlinear_to_ltv_including_one_off (first run of a fresh model; wall, cpu)": [
            nl_wall / (first_wall + one_off_wall), nl_cpu / (first_cpu + one_off_cpu)],
        "ratio_nonlinear_to_ltv_ros2_loop (wall, cpu)": [nl_wall / r2_wall, nl_cpu / r2_cpu],
        "target_ratio": 10.0,
        "per_step_us (wall)": {
            "nonlinear_total": 1e6 * nl_wall / n_steps,
            "nonlinear_pinocchio_crba_2rnea_bare": 1e6 * pinocchio_s,
            "ltv_ros2_total": 1e6 * r2_wall / n_steps,
            "ltv_discrete_total": 1e6 * lt_wall / n_steps,
            "ltv_discrete_loop": 1e6 * best["loop"][0] / n_steps,
            "ltv_discrete_loop (cpu)": 1e6 * best["loop"][1] / n_steps,
            "ltv_discrete_total (cpu)": 1e6 * lt_cpu / n_steps,
            "driver_recording_15_signals_bare (inside both loops)": 1e6 * record_s / n_steps,
        },
        "ltv_discrete_outside_loop_s (driver set-up, output equation, validity; wall)": lt_wall - best["loop"][0],
        "warm_up_s (kernel load or compile, not timed above)": warm_up_s,
        "path_error_difference_max_um": accuracy["path_error_difference_max_um"],
        "path_error_difference_median_um": accuracy["path_error_difference_median_um"],
        "torque_difference_p95_percent_of_max": accuracy["torque_difference_p95_percent_of_max"],
        "ros2_loop_path_error_difference_max_um": accuracy_ros2["path_error_difference_max_um"],
        "validity": result.validity,
    }


def main(repeats: int = 5, points: int = ltv.DEFAULT_POINTS) -> dict:
    summary = single(repeats, points)
    robot = load_robot(ROOT / "configs" / "robots" / "rx90b.yaml")
    seam = load_seam_config(ROOT / "configs" / "seams" / "line.yaml")
    sp = seam_path(seam)
    q_ref, qd_ref = joint_path(robot, seam, sp)
    t_ref = sp.path.t

    def nonlinear_once() -> float:
        start = time.perf_counter()
        simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref)
        return time.perf_counter() - start

    summary["sweep"] = sweep(robot, seam, nonlinear_once)
    summary["band"] = band(seam, nonlinear_once)
    summary["max_speed"] = max_speed(robot)
    print(json.dumps(summary, indent=2))
    return summary


def demo_sweep(before: Path, params: Path, repeats: int = 1) -> dict:
    """Wall time of the demo's 180-row ``rx90 sweep`` on 2 workers with another checkout's code and this one's."""
    seams = ",".join(f"configs/seams/{s}.yaml" for s in ("line", "corner_follow", "corner_follow_g2", "corner_fixed"))
    out = {"before": [], "after": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            for name, checkout in (("before", Path(before)), ("after", ROOT)):
                command = [sys.executable, "-m", "rx90", "sweep", "--seams", seams, "--speeds", "100:500:50",
                           "--placements", "configs/cells/cell.yaml", "--robot", "configs/robots/rx90b.yaml",
                           "--params", str(params), "--workers", "2", "--out", str(Path(tmp) / name), "--force",
                           "--json"]
                start = time.perf_counter()
                env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # each checkout runs its own code
                done = subprocess.run(command, cwd=checkout, capture_output=True, text=True, env=env)
                wall = time.perf_counter() - start
                if done.returncode != 0:
                    raise SystemExit(f"{name}: rx90 sweep failed: {done.stderr.strip().splitlines()[-1:]}")
                summary = json.loads(done.stdout)
                out[name].append({"wall_s": wall, "elapsed_s": summary.get("elapsed_s"), "rows": summary.get("rows"),
                                  "counts": summary.get("counts")})
    best = {k: min(r["wall_s"] for r in v) for k, v in out.items()}
    return {"runs": out, "before_s": best["before"], "after_s": best["after"], "ratio": best["before"] / best["after"],
            "before_checkout": str(before), "params": str(params)}


SWEEP_MM_S = tuple(100.0 + 50.0 * k for k in range(10))


def _nonlinear_run_one(robot, seam) -> float:
    start = time.perf_counter()
    run_one(robot, seam)
    return time.perf_counter() - start


def sweep(robot, seam, nonlinear_once, repeats: int = 2) -> dict:
    """10 speeds of the line from one path linearisation, against one nonlinear run (best of ``repeats``)."""
    times, run_one_times, path_times = [], [], []
    sweep_times = []
    for _ in range(repeats):
        times.append(nonlinear_once())
        run_one_times.append(_nonlinear_run_one(robot, seam))
        start = time.perf_counter()
        path = speed.linearise_path(robot, seam)
        path_times.append(time.perf_counter() - start)
        runs = [speed.run_at_speed(robot, seam, path, v * 1e-3) for v in SWEEP_MM_S]
        sweep_times.append(time.perf_counter() - start)
    t_nonlinear, t_run_one, path_s, sweep_s = min(times), min(run_one_times), min(path_times), min(sweep_times)
    checks = {}
    for v in (SWEEP_MM_S[0], SWEEP_MM_S[-1]):  # validity at both ends: nonlinear on the same reference
        sp, q_ref, qd_ref = speed.speed_reference(path, robot, v * 1e-3)
        model = speed.speed_ltv_model(path, robot, sp, q_ref, qd_ref)
        result = ltv.simulate_perturbation(robot=robot, ltv=model, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, warn=False)
        nonlinear = simulate(robot=robot, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref)
        d = compare_with_nonlinear(robot, sp, result, nonlinear)
        checks[f"{v:g}_mm_s"] = {k: d[k] for k in ("path_error_difference_max_um", "path_error_difference_median_um",
                                                   "torque_difference_p95_percent_of_max")}
    return {
        "speeds_mm_s": list(SWEEP_MM_S),
        "path_linearisation_s": path_s,
        "sweep_total_s (path linearisation + 10 speed-scaled LTV runs, evaluated)": sweep_s,
        "nonlinear_simulate_s": t_nonlinear,
        "nonlinear_run_one_s (reference + simulate + evaluation)": t_run_one,
        "ratio_sweep_to_nonlinear_simulate": sweep_s / t_nonlinear,
        "ratio_sweep_to_nonlinear_run_one": sweep_s / t_run_one,
        "target_ratio": 3.0,
        "peak_error_y_mm": [r.summary["max_abs_error_y_mm"] for r in runs],
        "peak_error_z_mm": [r.summary["max_abs_error_z_mm"] for r in runs],
        "within_tolerance": [r.summary["within_tolerance"] for r in runs],
        "ltv_vs_nonlinear_at_slowest_and_fastest": checks,
    }


def band(seam, nonlinear_once, monte_carlo: int = 20, repeats: int = 2) -> dict:
    """The band of the line at 100 mm/s against one nonlinear run and against a Monte Carlo of nonlinear runs."""
    sys.path.insert(0, str(ROOT / "tests"))
    from synthetic import excitation_measurement

    config = ROOT / "configs" / "robots" / "rx90b.yaml"
    truth = load_robot(config)
    with tempfile.TemporaryDirectory() as tmp:
        data = excitation_measurement(Path(tmp) / "m.parquet", truth, seed=1, noise_std=0.01 * truth.max_joint_torque)
        # as tests/test_bands.py: the data come from the priors, so cross-validation alone would keep one direction
        result = run_identify(robot_path=config, data=[data], out=Path(tmp) / "ident", n_singular=30)
        robot = robot_from_params(config, result.params_path)
        covariance = load_covariance(result.params_path, robot)
    sp = seam_path(seam)
    q_ref, qd_ref = joint_path(robot, seam, sp)
    nonlinear = simulate(robot=robot, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref)
    rows = check_rows(nonlinear)
    nominal = seam_path_error(robot, sp, nonlinear, rows)
    band_times, times = [], []
    for _ in range(repeats):
        times.append(nonlinear_once())
        start = time.perf_counter()
        path = speed.linearise_path(robot, seam, reference=(sp, q_ref))
        model = speed.speed_ltv_model(path, robot, sp, q_ref, qd_ref)
        result_band = bands.path_error_band(robot, sp, q_ref, qd_ref, ltv_model=model, covariance=covariance,
                                            nominal_error=nominal)
        band_times.append(time.perf_counter() - start)
    band_s, t_nonlinear = min(band_times), min(times)
    factor = bands.covariance_factor(covariance)
    rng = np.random.default_rng(2026)
    smooth = simulate(robot=robot, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, quantisation=False)
    smooth_error = seam_path_error(robot, sp, smooth, rows)
    draws = []
    for _ in range(monte_carlo):
        drawn = robot.with_parameters(robot.parameters + factor @ rng.standard_normal(factor.shape[1]))
        run = simulate(robot=drawn, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, quantisation=False)
        draws.append(seam_path_error(robot, sp, run, rows)[:, 1:])
    spread = np.std(draws, axis=0, ddof=1)[: result_band.sigma.shape[0]]
    comparison = {}
    for k, axis in enumerate("yz"):
        peak = int(np.argmax(np.abs(smooth_error[: spread.shape[0], 1 + k])))
        comparison[axis] = {
            "peak_at_mm": float(result_band.distance[peak] * 1e3),
            "band_sigma_at_peak_um": float(result_band.sigma[peak, k] * 1e6),
            "monte_carlo_std_at_peak_um": float(spread[peak, k] * 1e6),
            "ratio_at_peak": float(result_band.sigma[peak, k] / spread[peak, k]),
            "band_sigma_max_um": float(result_band.sigma[:, k].max() * 1e6),
            "monte_carlo_std_max_um": float(spread[:, k].max() * 1e6),
        }
    return {
        "seam": "line, 100 mm/s", "covariance_rank": result_band.rank, "directions": int(result_band.responses.shape[0]),
        "captured_energy": result_band.captured_energy,
        "band_s (path linearisation + speed model + sensitivities)": band_s,
        "nonlinear_simulate_s": t_nonlinear, "ratio_band_to_nonlinear": band_s / t_nonlinear, "target_ratio": 3.0,
        "monte_carlo_runs": monte_carlo, "band_vs_monte_carlo": comparison,
        "probability_outside_tolerance": result_band.probability_outside,
    }


def _tight_line(folder: Path) -> Path:
    """The 300 mm line of the tests (0.25 s ramps) with a ±0.05 mm tolerance."""
    import yaml

    data = yaml.safe_load((ROOT / "configs" / "seams" / "line.yaml").read_text())
    data.update(name="tight_line", speed="200 mm/s", tolerance={"lateral": "0.05 mm", "vertical": "0.05 mm"},
                profile={"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"})
    data["points"][1] = ["0 mm", "300 mm", "0 mm"]
    path = folder / "tight_line.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def max_speed(robot, tolerance: float = speed.DEFAULT_SPEED_TOLERANCE, step: float = 1.02) -> dict:
    """find_max_speed on the tight 300 mm line against a brute-force nonlinear scan in 2 % steps."""
    with tempfile.TemporaryDirectory() as tmp:
        seam = load_seam_config(_tight_line(Path(tmp)))
    start = time.perf_counter()
    found = speed.find_max_speed(robot, seam, tolerance=tolerance)
    search_s = time.perf_counter() - start
    start = time.perf_counter()
    v = float(seam.speed)
    first = run_one(robot, seam, speed=v).summary["within_tolerance"]
    runs = 1
    while True:  # walk in 2 % steps until the verdict changes
        nxt = v * step if first else v / step
        ok = run_one(robot, seam, speed=nxt).summary["within_tolerance"]
        runs += 1
        if ok != first:
            brute = v if first else nxt
            break
        v = nxt
    brute_s = time.perf_counter() - start
    return {
        "seam": "300 mm line, 0.25 s ramps, ±0.05 mm", "max_speed_mm_s": found.max_speed * 1e3 if found.max_speed else None,
        "cause": found.cause, "search_s": search_s,
        "search_runs": {"ltv": sum(e["method"] == "ltv" for e in found.evaluations),
                        "nonlinear": sum(e["method"] == "nonlinear" for e in found.evaluations)},
        "brute_force_max_speed_mm_s": brute * 1e3, "brute_force_runs": runs, "brute_force_s": brute_s,
        "relative_difference": (found.max_speed - brute) / brute if found.max_speed else None,
        "time_ratio_search_to_brute_force": search_s / brute_s, "target": "within 2 %, at most 1/3 of the time",
    }


if __name__ == "__main__":
    arguments = sys.argv[1:]
    if "--sweep" in arguments:
        i = arguments.index("--sweep")
        params = Path(arguments[arguments.index("--params") + 1])
        print(json.dumps(demo_sweep(Path(arguments[i + 1]), params), indent=2))
    elif "--single" in arguments:
        print(json.dumps(single(), indent=2))
    else:
        main()
