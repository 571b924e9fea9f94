"""Blind diagnosis study (issue 17): does ``rx90 diagnose`` name the right effect on the virtual robot?

The plain user flow, defaults throughout: one clean ``rx90 measure excitation`` (no hidden effect,
``--repeats 2``, seed 0) and ``rx90 identify`` on it (defaults: no ``--friction``, the friction and
its pre-sliding chosen by the stage) shared by every run; then for seed s = 1..N an effect drawn at
random (:func:`draw_effect`: each block of ten seeds a seeded random order) from the virtual robot's whole list of hidden effects (rx90.virtual.hidden:
the diagnosis catalogue's and backlash, cogging outside it), ``rx90 measure excitation --effects
NAME=VALUE --seed s --repeats 2`` (VALUE drawn here per run, default x U(0.6, 1.5) seeded by s: a
name alone would give this robot's own magnitude, the same in every run) and ``rx90
diagnose`` of that measurement with the identified model (defaults). The truth sidecar
(``excitation.truth.json``) is read only to score.

Scored per effect:

* recall: the first named effect is the right kind (the selector's kind for the plant's mechanism,
  :data:`EXPECTED_KIND`); for an effect outside the catalogue, nothing is named and an unexplained
  residual is reported on a joint the mechanism acts on (:data:`EFFECT_JOINTS`);
* false alarm: a wrong kind is named (first or later);
* residual shrink: 1 - rms_after/rms_before of the torque residual on the joints the effect acts on
  (:data:`EFFECT_JOINTS`).

Writes ``OUT/study.json`` (every run) and ``OUT/study.md`` (the table); ``--readme README.md``
quotes the table between ``<!-- diagnosis-study:begin -->`` and ``<!-- diagnosis-study:end -->``
(:func:`rx90.pipeline.report.write_study`). Two workers (``--workers``).

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/study_diagnosis.py --out artefacts/diagnosis_study
[--seeds 20] [--readme README.md]`` or ``make diagnosis-study``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"
README_BEGIN = "<!-- diagnosis-study:begin -->"
README_END = "<!-- diagnosis-study:end -->"
REPEATS = 2

#: the plant's hidden effect -> the kind the diagnosis should name (None: outside the catalogue)
EXPECTED_KIND = {
    "thermal": "viscous_drift", "load_friction": "load_friction", "coulomb": "coulomb",
    "presliding_stiffness": "presliding", "elasticity": "elasticity", "payload_error": "payload",
    "motor_constant": "motor_constant", "ripple": "ripple", "backlash": None, "cogging": None,
}
#: joints the plant's mechanism acts on (rx90.virtual.hidden), for the residual shrink
EFFECT_JOINTS = {
    "thermal": [1, 2, 3, 4, 5, 6], "load_friction": [5, 6], "coulomb": [1, 2, 3, 4, 5, 6],
    "presliding_stiffness": [1, 2, 3, 4, 5, 6], "elasticity": [1, 2, 3], "payload_error": [1, 2, 3, 4, 5, 6],
    "motor_constant": [2], "ripple": [1, 2, 3, 4, 5, 6], "backlash": [1], "cogging": [1, 2, 3],
}


def draw_effect(seed: int) -> str:
    """The hidden effect of run ``seed`` (1, 2, ...): seeds 1-10 are a seeded random order of the plant's
    ten effects, 11-20 another, ... (random, and every effect as often: 20 independent draws over ten
    effects leave some out)."""
    names = sorted(EXPECTED_KIND)
    block, slot = divmod(int(seed) - 1, len(names))
    order = np.random.default_rng(np.random.SeedSequence([block, 17])).permutation(len(names))
    return names[int(order[slot])]


def _run(args) -> dict:
    """Worker: one blind run (measure with the drawn effect, diagnose), scored against the truth."""
    seed, out, params = args
    from rx90.artefacts import load_json
    from rx90.pipeline.diagnose import run_diagnose
    from rx90.pipeline.measure import run_measure_excitation

    effect = draw_effect(seed)
    folder = Path(out) / f"seed{seed:02d}_{effect}"
    start = time.perf_counter()
    # the virtual robot draws a named effect's magnitude from its robot seed (the same robot in every
    # experiment): a random magnitude per run is drawn here, default x U(0.6, 1.5) seeded by the run
    from rx90.virtual.hidden import draw_effects

    measured = run_measure_excitation(robot=ROBOT, out=folder / "measure", effects=draw_effects({effect: None}, seed),
                                      seed=seed, repeats=REPEATS, command="rx90 measure excitation")
    measure_s = time.perf_counter() - start
    start = time.perf_counter()
    result = run_diagnose(robot_path=ROBOT, params=Path(params), data=[measured.measurement_path], out=folder / "diagnose",
                          figures=False)
    diagnose_s = time.perf_counter() - start
    truth = load_json(measured.truth_path)
    return score(seed, effect, truth["effects"][effect], result.summary) | {
        "measure_s": round(measure_s, 1), "diagnose_s": round(diagnose_s, 1), "diagnosis": str(result.diagnosis_path)}


def score(seed: int, effect: str, magnitude: float, summary: dict) -> dict:
    """One run's score from its diagnosis summary (see the module docstring)."""
    named = [e["name"] for e in summary["effects"]]
    expected = EXPECTED_KIND[effect]
    unexplained = sorted(u["joint"] for u in summary["unexplained"])
    if expected is None:  # reported unexplained on a joint the mechanism acts on, nothing named
        correct = not named and bool(set(unexplained) & set(EFFECT_JOINTS[effect]))
        wrong = named
    else:
        correct = bool(named) and named[0] == expected
        wrong = [n for n in named if n != expected]
    joints = [j - 1 for j in EFFECT_JOINTS[effect]]
    before = np.asarray(summary["residual_rms_before"])[joints]
    after = np.asarray(summary["residual_rms_after"])[joints]
    shrink = 1.0 - float(np.sqrt(np.sum(after**2) / np.sum(before**2)))
    return {"seed": seed, "effect": effect, "magnitude": magnitude, "expected": expected, "named": named,
            "named_joints": [e["joints"] for e in summary["effects"]], "unexplained_joints": unexplained,
            "correct": bool(correct), "false_alarm": bool(wrong), "wrong": wrong, "residual_shrink": shrink}


def table(runs: list[dict]) -> list[dict]:
    """Per effect: runs, recall, false-alarm rate, mean residual shrink on its joints."""
    rows = []
    for effect in sorted({r["effect"] for r in runs}):
        mine = [r for r in runs if r["effect"] == effect]
        rows.append({"effect": effect, "expected": EXPECTED_KIND[effect] or "unexplained (outside the catalogue)",
                     "runs": len(mine), "recall": float(np.mean([r["correct"] for r in mine])),
                     "false_alarm_rate": float(np.mean([r["false_alarm"] for r in mine])),
                     "residual_shrink": float(np.mean([r["residual_shrink"] for r in mine])),
                     "magnitudes": [round(r["magnitude"], 6) for r in mine],
                     "named": [r["named"] for r in mine]})
    return rows


def markdown(rows: list[dict], runs: list[dict], meta: dict) -> str:
    lines = [f"Blind diagnosis on the virtual robot ({meta['seeds']} seeds, one random hidden effect each at a random "
             f"magnitude; model from `rx90 identify` with defaults on one clean `rx90 measure excitation --repeats 2`; "
             f"`rx90 diagnose` with defaults; `make diagnosis-study`, {meta['wall_s'] / 60:.1f} min on 2 workers):",
             "",
             "| hidden effect | should be named | runs | recall | false alarms | residual shrink on its joints | named |",
             "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    for r in rows:
        named = "; ".join(", ".join(n) or "nothing" for n in r["named"])
        lines.append(f"| {r['effect']} | {r['expected']} | {r['runs']} | {r['recall']:.0%} | {r['false_alarm_rate']:.0%} "
                     f"| {r['residual_shrink']:.0%} | {named} |")
    total = len(runs)
    lines += ["", f"Overall: recall {np.mean([r['correct'] for r in runs]):.0%}, false alarms "
              f"{np.mean([r['false_alarm'] for r in runs]):.0%} of {total} runs. Recall: the first named effect is "
              "the right kind (outside the catalogue: nothing named and an unexplained residual reported on the "
              "effect's joints); false "
              "alarm: a wrong kind named; shrink: 1 - rms after/before of the torque residual on the joints the "
              "plant's effect acts on.", ""]
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder (study.json, study.md, the runs)")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--readme", type=Path, default=None, help="quote the table in this README's study block")
    args = parser.parse_args(argv)
    from rx90.pipeline.identify import run_identify
    from rx90.pipeline.measure import run_measure_excitation
    from rx90.pipeline.report import write_study

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    clean = run_measure_excitation(robot=ROBOT, out=out / "clean", seed=0, repeats=REPEATS)
    params = run_identify(robot_path=ROBOT, data=[clean.measurement_path], out=out / "identify").params_path
    setup_s = time.perf_counter() - start
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
        runs = list(pool.map(_run, [(s, str(out), str(params)) for s in seeds]))
    wall = time.perf_counter() - start
    rows = table(runs)
    meta = {"seeds": len(runs), "first_seed": args.first_seed, "repeats": REPEATS, "workers": args.workers,
            "setup_s": round(setup_s, 1), "wall_s": round(wall, 1), "params": str(params)}
    text = markdown(rows, runs, meta)
    write_study(out, {"meta": meta, "table": rows, "runs": runs}, text, readme=args.readme, begin=README_BEGIN, end=README_END)
    print(text)
    return {"meta": meta, "table": rows}


if __name__ == "__main__":
    main()
