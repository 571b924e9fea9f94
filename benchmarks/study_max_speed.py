"""max-speed at the boundary (issue 32 item 4): does the nonlinear simulation agree with the answer?

For every seam file (default: every demo seam, ``configs/seams/*.yaml``) and every model (the
config's priors, and ``--params`` when given: the identified model, e.g. the demo's
``artefacts/tracking/params.parquet``), :func:`rx90.model.seam.speed.find_max_speed` finds the
feasible speeds (LTV scan and bisection, the last bracket decided by the nonlinear model), and this
study then checks the answer with :func:`rx90.model.seam.run.run_one`, the seam exactly as
``rx90 simulate --speed`` runs it (nonlinear arm, IK at every set-point), independent of the
search's own runs:

* one number (feasible from ``--min-speed`` up to it): the seam passes at 0.98x the answer and fails
  at 1.02x (out of tolerance, or a following-error trip); at the kinematic limit 1.02x cannot be
  run (the seam is too short or a joint too slow for it: said so);
* intervals (the verdict is not monotonic in speed): at 0.98x and 1.02x of every interval end the
  interval list predicts the verdict (inside an interval: passes; between them: fails; the
  search floor and the kinematic limit only from inside), at speeds the search never ran;
* no feasible speed: the seam fails at ``--min-speed`` (checked).

Writes ``OUT/study.json`` and ``OUT/study.md`` (the table) and prints the table.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/study_max_speed.py --params artefacts/tracking/params.parquet
--out artefacts/max_speed_study`` (one process; each seam's search takes seconds to a minute).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from rx90.artefacts import atomic_write, save_json
from rx90.config import load_seam_config
from rx90.errors import Rx90Error
from rx90.model.seam.run import run_one
from rx90.model.seam.speed import find_max_speed, linearise_path
from rx90.pipeline.models import robot_from_params

#: Relative distance of the check runs from each end of the answer.
MARGIN = 0.02


def check(robot, seam, speed: float, *, seed: int = 0) -> dict:
    """The seam as ``rx90 simulate --speed`` runs it at ``speed`` [m/s]: its verdict and peaks."""
    try:
        s = run_one(robot, seam, speed=speed, seed=seed).summary
    except Rx90Error as exc:  # a speed beyond the kinematic limit
        return {"speed_mm_s": speed * 1e3, "verdict": "not runnable", "reason": exc.message, "passes": False}
    stop = s["emergency_stop"]
    verdict = "pass" if s["within_tolerance"] else (f"trip (joint {stop['joint']})" if stop else "out of tolerance")
    return {"speed_mm_s": speed * 1e3, "verdict": verdict, "passes": bool(s["within_tolerance"]),
            "peak_y_mm": s["max_abs_error_y_mm"], "peak_z_mm": s["max_abs_error_z_mm"]}


def study_one(robot, seam, *, min_speed: float, seed: int = 0) -> dict:
    """The search's answer for one seam and model, and the nonlinear checks around it."""
    start = time.perf_counter()
    path = linearise_path(robot, seam)
    found = find_max_speed(robot, seam, path=path, min_speed=min_speed, seed=seed)
    search_s = time.perf_counter() - start
    checks, ok = [], True
    floor, top = min_speed, found.upper_bound
    def predicted(speed: float) -> bool:
        return any(a <= speed <= b for a, b in found.intervals)

    for a, b in found.intervals:
        ends = [(b, 1.0 - MARGIN)] + ([(b, 1.0 + MARGIN)] if b < top * (1.0 - 1e-9) else [])
        if a > floor * (1.0 + 1e-9):
            ends += [(a, 1.0 + MARGIN), (a, 1.0 - MARGIN)]
        for end, factor in ends:
            should_pass = predicted(end * factor)
            c = check(robot, seam, end * factor, seed=seed)
            c.update(end_mm_s=end * 1e3, factor=factor, expected="pass" if should_pass else "fail")
            c["agrees"] = c["passes"] == should_pass
            ok &= c["agrees"]
            checks.append(c)
    if found.upper_bound is not None and found.intervals and found.intervals[-1][1] >= top * (1.0 - 1e-9):
        c = check(robot, seam, top * (1.0 + MARGIN), seed=seed)
        c.update(end_mm_s=top * 1e3, factor=1.0 + MARGIN, expected="not runnable (kinematic limit)",
                 agrees=c["verdict"] == "not runnable")
        ok &= c["agrees"]
        checks.append(c)
    if not found.intervals:
        c = check(robot, seam, min_speed, seed=seed)
        c.update(end_mm_s=min_speed * 1e3, factor=1.0, expected="fail", agrees=not c["passes"])
        ok &= c["agrees"]
        checks.append(c)
    runs = {m: sum(e["method"] == m for e in found.evaluations) for m in ("ltv", "nonlinear")}
    return {"seam": seam.name, "max_speed_mm_s": None if found.max_speed is None else found.max_speed * 1e3,
            "intervals_mm_s": [[a * 1e3, b * 1e3] for a, b in found.intervals], "verdict": found.verdict,
            "cause": found.cause, "upper_bound_mm_s": found.upper_bound * 1e3, "runs": runs,
            "search_s": round(search_s, 1), "checks": checks, "agrees": bool(ok)}


def _answer(row: dict) -> str:
    if row["max_speed_mm_s"] is not None:
        return f"{row['max_speed_mm_s']:.1f}"
    if row["intervals_mm_s"]:
        return "intervals " + ", ".join(f"{a:.1f}-{b:.1f}" for a, b in row["intervals_mm_s"])
    return "none"


def markdown(rows: list[dict], meta: dict) -> str:
    lines = [f"max-speed checked by the nonlinear simulation (rx90 simulate's run) at {1 - MARGIN:g}x and "
             f"{1 + MARGIN:g}x of each end; search floor {meta['min_speed_mm_s']:g} mm/s, seed {meta['seed']}, "
             f"{meta['wall_s']:.0f} s in all.", "",
             "| model | seam | answer [mm/s] | limited by | checks (speed mm/s: verdict) | agrees | runs LTV/NL | search [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        cause = row["cause"]
        limit = cause["kind"] + (f" {cause['axis']}" if cause.get("axis") else "") + (
            f" joint {cause['joint']}" if cause.get("joint") else "")
        checks = "; ".join(f"{c['speed_mm_s']:.1f} ({c['factor']:g}x): {c['verdict']}"
                           + (f" {max(c['peak_y_mm'], c['peak_z_mm']) * 1e3:.1f} µm" if "peak_y_mm" in c else "")
                           for c in row["checks"])
        lines.append(f"| {row['model']} | {row['seam']} | {_answer(row)} | {limit} | {checks} | "
                     f"{'yes' if row['agrees'] else 'NO'} | {row['runs']['ltv']}/{row['runs']['nonlinear']} | "
                     f"{row['search_s']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seams", default=",".join(str(p) for p in sorted(Path("configs/seams").glob("*.yaml"))))
    parser.add_argument("--robot", default="configs/robots/rx90b.yaml")
    parser.add_argument("--params", default=None, help="identified model (params/1); the priors are always studied")
    parser.add_argument("--min-speed", type=float, default=10.0, help="search floor [mm/s] (as rx90 max-speed)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="artefacts/max_speed_study")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    models = [("priors", None)] + ([("identified", args.params)] if args.params else [])
    start = time.perf_counter()
    rows = []
    for model, params in models:
        robot = robot_from_params(Path(args.robot), None if params is None else Path(params))
        for file in args.seams.split(","):
            row = study_one(robot, load_seam_config(file), min_speed=args.min_speed * 1e-3, seed=args.seed)
            row["model"] = model
            rows.append(row)
            print(f"{model} {row['seam']}: {_answer(row)} ({row['verdict']}); agrees {row['agrees']}", flush=True)
    meta = {"min_speed_mm_s": args.min_speed, "seed": args.seed, "params": args.params, "robot": args.robot,
            "wall_s": time.perf_counter() - start}
    text = markdown(rows, meta)
    save_json(out / "study.json", {"meta": meta, "rows": rows})
    with atomic_write(out / "study.md") as temporary:
        temporary.write_text(text, encoding="utf-8")
    print(text)
    return {"meta": meta, "rows": rows}


if __name__ == "__main__":
    main()
