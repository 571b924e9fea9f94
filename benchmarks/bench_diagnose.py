"""Timing of the default diagnosis: ``rx90 diagnose`` on the default virtual-robot excitation run.

Setup (not timed): Stribeck plateaus (quick) -> fit-friction -> identify (n_singular 40) on a
no-effect excitation run, then the default excitation measurement of ``rx90 measure excitation``
(4 periods x 8 s x 250 Hz x 8 repeats, thesis 4.4.2) with a hidden effect (``--effects``, default
coulomb). Timed: :func:`rx90.pipeline.diagnose.run_diagnose` with its defaults (full catalogue,
three greedy passes, figures), from the files to diagnosis.json, params_augmented.parquet and the
figures. Target: at most 2 minutes. Prints JSON: samples, candidates, passes, seconds, what was
named. Run: ``.venv/bin/python benchmarks/bench_diagnose.py [--effects NAME[,NAME]] [--repeats 8]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from rx90.pipeline.diagnose import run_diagnose
from rx90.pipeline.fit_friction import run_fit_friction
from rx90.pipeline.identify import run_identify
from rx90.pipeline.measure import run_measure_excitation, run_measure_stribeck

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--effects", default="coulomb")
    parser.add_argument("--repeats", type=int, default=8)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        start = time.perf_counter()
        stribeck = run_measure_stribeck(robot=ROBOT, out=tmp / "stribeck", quick=True, seed=0)
        friction = run_fit_friction(data=stribeck.measurement_path, out=tmp / "friction", robot=ROBOT).friction_path
        ident = run_measure_excitation(robot=ROBOT, out=tmp / "ident", seed=1, repeats=1)
        params = run_identify(robot_path=ROBOT, data=[ident.measurement_path], friction=friction, out=tmp / "identify",
                              n_singular=40).params_path
        measured = run_measure_excitation(robot=ROBOT, out=tmp / "diagnosed", effects=args.effects, seed=2,
                                          repeats=args.repeats)
        setup = time.perf_counter() - start
        start = time.perf_counter()
        result = run_diagnose(robot_path=ROBOT, params=params, data=[measured.measurement_path], out=tmp / "diagnosis",
                              force=True)
        elapsed = time.perf_counter() - start
        summary = result.summary
    report = {
        "effects_hidden": args.effects,
        "repeats": args.repeats,
        "samples": summary["samples"],
        "candidates_first_pass": summary["passes"][0]["n_candidates"],
        "passes": len(summary["passes"]),
        "diagnose_s": round(elapsed, 2),
        "target_s": 120.0,
        "within_target": elapsed <= 120.0,
        "named": [{"name": e["name"], "joints": e["joints"]} for e in summary["effects"]],
        "setup_s": round(setup, 1),
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
