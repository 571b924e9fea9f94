"""Identification timing: 4 periods x 8 s x 250 Hz x 8 repeats (thesis 4.4.2), one run.

Prints (JSON) the time to read and preprocess the measurement (average repeats, drop edge periods,
Fourier differentiation), to assemble the 82-column regressor, to solve (scaled truncated SVD,
null-space shaping), and the ratio of the regressor assembly to a bare Pinocchio
computeJointTorqueRegressor loop over the same samples. Also the ratio for assembling the
regressor on every raw sample (no averaging), the way a tool without repeat averaging would.
Run: ``.venv/bin/python benchmarks/bench_identify.py``.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from synthetic import excitation_measurement  # noqa: E402  (test data generator, benchmark only)

from rx90.model.identification import TruncatedSVDIdentifier  # noqa: E402
from rx90.model.robot import load_robot  # noqa: E402
from rx90.pipeline.measurements import load_measurement, to_samples  # noqa: E402


def timed(fn):
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def main() -> dict:
    robot = load_robot(ROOT / "configs" / "robots" / "rx90b.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        path = excitation_measurement(Path(tmp) / "m.parquet", robot, seed=0, repeats=8, periods=4, harmonics=10)
        samples, t_read = timed(lambda: to_samples(load_measurement(path, robot)))
        m = load_measurement(path, robot)
    A, t_regressor = timed(lambda: robot.regressor(samples.q, samples.qd, samples.qdd))
    # the LuGre friction columns (the default): the pre-sliding factor along the motion, then the regressor
    robot.presliding_factor(samples.q[:10], samples.qd[:10], samples.qdd[:10], samples.sample_rate_hz)  # numba warm-up
    phi, t_presliding = timed(lambda: robot.presliding_factor(samples.q, samples.qd, samples.qdd, samples.sample_rate_hz,
                                                              periodic=True))
    _, t_regressor_lugre = timed(lambda: robot.regressor(samples.q, samples.qd, samples.qdd, presliding=phi))
    b = samples.tau.reshape(-1)
    row_scale = np.tile(1.0 / robot.max_joint_torque, len(samples))
    _, t_solve = timed(lambda: TruncatedSVDIdentifier().fit(A, b, row_scale=row_scale, prior=robot.p_prior))
    data = robot.model.createData()

    def bare(q, qd, qdd):
        for k in range(q.shape[0]):
            pin.computeJointTorqueRegressor(robot.model, data, q[k], qd[k], qdd[k])

    _, t_floor = timed(lambda: bare(samples.q, samples.qd, samples.qdd))
    n_raw = m.q.shape[0]
    raw_qd = np.gradient(m.q, 1 / m.sample_rate_hz, axis=0)
    raw_qdd = np.gradient(raw_qd, 1 / m.sample_rate_hz, axis=0)
    _, t_raw = timed(lambda: robot.regressor(m.q, raw_qd, raw_qdd))
    _, t_raw_floor = timed(lambda: bare(m.q, raw_qd, raw_qdd))
    result = {
        "raw_samples": int(n_raw),
        "averaged_samples": len(samples),
        "read_and_preprocess_s": t_read,
        "regressor_s": t_regressor,
        "solve_s": t_solve,
        "regressor_ratio_to_bare_pinocchio": t_regressor / t_floor,
        "presliding_factor_s": t_presliding,
        "lugre_regressor_ratio_to_bare_pinocchio": (t_presliding + t_regressor_lugre) / t_floor,
        "raw_regressor_s": t_raw,
        "raw_regressor_ratio_to_bare_pinocchio": t_raw / t_raw_floor,
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
