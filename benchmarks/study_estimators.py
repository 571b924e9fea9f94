"""Issue 30's measurement: the closed-loop estimators against least squares on virtual robots.

Per virtual RX90B excitation (``rx90 measure excitation``: its own MuJoCo plant, Maxwell-slip
friction, flexible transmissions, its cabinet's closed loop with current noise and quantisation;
seeds 11, 12, 13 with one repeat, seed 11 with four), each estimator of
:func:`rx90.model.identification.estimate.identify_records` ("svd" = least squares, "consistent",
"wls", "iv", "didim") on LuGre x1 friction at reversals, scored against the truth's parameters:
the median relative error of the identifiable parameters (least squares' identifiable set, |θ*| >
5 % of the prior's scale), the relative error of the essential coordinates V1ᵀ θ̄ (scaled by the
prior, 4.69), and each estimator's held-out residual of the time blocks. Then the true parameters'
own residual on the same rows (what the model's form leaves, whatever the estimator).

Run: ``.venv/bin/python benchmarks/study_estimators.py`` (about a minute; prints one JSON line per measurement).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rx90.model.arm.robot import load_robot  # noqa: E402
from rx90.model.identification.estimate import identify_records  # noqa: E402
from rx90.pipeline.measure import run_measure_excitation, truth_path_for  # noqa: E402
from rx90.pipeline.measurements import records_of  # noqa: E402

ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"
MODE = ("lugre", 1.0)
METHODS = ("svd", "consistent", "wls", "iv", "didim")


def study(measurement: Path, seed: int, repeats: int) -> dict:
    robot = load_robot(ROBOT)
    records, _ = records_of(robot, [measurement])
    truth = json.loads(truth_path_for(measurement).read_text())["parameters"]
    p_true = np.array([truth[n] for n in robot.parameter_names])
    reports = {m: identify_records(robot, records, [MODE], method=m, row_scaling=robot.config.drive.identification_row_scaling)
               for m in METHODS}
    ls = reports["svd"].solution
    h, V1 = ls.svd.column_scale_, ls.svd.V_[:, : ls.n_singular]
    scored = ls.svd.identifiable_ & (np.abs(p_true) > 0.05 * h)
    row = {"seed": seed, "repeats": repeats, "n_scored": int(scored.sum()),
           "truth_relative_rms": [round(j["relative_rms"], 4) for j in reports["svd"].problem.joint_residuals(MODE, p_true)]}
    for m, rep in reports.items():
        p = rep.solution.parameters
        held = next(c["held_out_relative"] for c in rep.solution.candidates if c["method"] == m) if rep.solution.candidates \
            else (next(c["held_out_relative"] for c in ls.comparison) if m == "svd" else None)
        row[m] = {"median_relative_error": round(float(np.median(np.abs(p - p_true)[scored] / np.abs(p_true)[scored])), 4),
                  "essential_relative_error": round(float(np.linalg.norm(V1.T @ ((p - p_true) / h))
                                                          / np.linalg.norm(V1.T @ (p_true / h))), 4),
                  "held_out_relative": None if held is None else round(float(held), 5),
                  "relative_rms": [round(j["relative_rms"], 4) for j in rep.joints]}
        if rep.solution.candidates and m in ("iv", "didim"):
            row[m]["iterations"] = len(rep.solution.candidates[-1]["iterations"]) - 1
    return row


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for seed, repeats in ((11, 1), (12, 1), (13, 1), (11, 4)):
            path = run_measure_excitation(robot=ROBOT, out=Path(tmp) / f"m{seed}_{repeats}", repeats=repeats, seed=seed).measurement_path
            print(json.dumps(study(path, seed, repeats)), flush=True)


if __name__ == "__main__":
    main()
