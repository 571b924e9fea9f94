"""Blind diagnosis study (issues 17, 29): does ``rx90 diagnose`` name the right effect on a robot nobody tuned on?

Every run draws a NEW virtual robot (robot seed per run from the study seed, :func:`robot_seed`)
and runs the engineer's flow on it, defaults throughout:

1. ``rx90 measure excitation --repeats 2`` without hidden effect and ``rx90 identify`` on it: the
   model of this arm, and its reference run, the *baseline* an engineer keeps of a healthy arm;
2. ``rx90 measure excitation`` with the run's hidden effect (a name alone: the virtual robot draws
   its magnitude, default x U(0.6, 1.5), and its ratios and phases from the robot seed), or none,
   with another noise draw;
3. ``rx90 diagnose --baseline`` of that run against the baseline with the identified model, and,
   for comparison, the same diagnosis without the baseline.

With ``--test-mass KG`` (default :data:`TEST_MASS_KG`; 0: none) each run also measures the same
excitation with a known mass clamped to the head (``rx90 measure excitation --test-mass``, at
:data:`TEST_MASS_COM`), once without and once with the effect, and both loaded logs go to the
diagnosis beside the others, each with its baseline (thesis 4.4.4: a friction level that changes
between runs does not move with the wrist's load, load friction does; ``rx90 diagnose`` adds the mass
to link 6 for those logs). A robot that cannot run it is loaded with half, then a quarter of it.

With ``--tap full`` (the default) or ``quick`` each run also measures ``rx90 measure tap`` with the
baseline and with the run, and both go to the diagnosis (its tap section, where joint elasticity is
observable; docs/diagnosis.md "Elasticity and load friction"): about 2 x 70 s of tap fits per
diagnosis with the full tap, 2 x 25 s quick. ``--effects A,B`` cycles the plan through those
effects only (a smaller study of the kinds a change touched).

The effects (:func:`plan`): every ``--clean-every``-th run has none; the others cycle through the
virtual robot's whole list (rx90.virtual.hidden: the diagnosis catalogue's, and backlash, cogging
and gear_friction outside it), each block of as many runs a seeded random order. The plan of a run
depends on its number only, so a study cut short is the first runs of the longer one, and a run
already in OUT (its ``run.json``, same study seed, robot and effect) is read, not run again. The truth sidecar (``excitation.truth.json``) is
read only to score.

Scored per run (:func:`score`):

* an effect in the catalogue: recall when the first named effect is the right kind
  (:data:`EXPECTED_KIND`); false alarm when a wrong kind is named (first or later);
* an effect outside the catalogue: recall when nothing is named and an unexplained residual is
  reported on a joint the mechanism acts on (:data:`EFFECT_JOINTS`); false alarm when anything is named;
* no effect: recall when nothing is named and nothing is reported unexplained; false alarm otherwise;
* residual shrink: 1 - rms_after/rms_before of the diagnosed residual on the effect's joints.

Writes ``OUT/study.json`` (every run), ``OUT/study.md`` (the table) and ``OUT/study.png`` (recall and
false alarms per effect, with and without the baseline); ``--readme`` quotes the
table between ``<!-- diagnosis-study:begin -->`` and ``<!-- diagnosis-study:end -->``
(:func:`rx90.pipeline.report.write_study`). Runs in a process pool (``--workers``); every number of
the table is a function of the study seed and the run alone (1 and 2 workers give the same table).

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/study_diagnosis.py --out artefacts/diagnosis_study
--seed S --runs 66 [--clean-every 3] [--readme docs/diagnosis.md]`` or ``make diagnosis-study``.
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
#: excitation periods per measurement (``--repeats``; the demo's 2: the test runs 1, half the CPU)
REPEATS = 2
#: the loaded excitation's test mass [kg] (``--test-mass``): the RX90B's rated 6 kg less the 4.12 kg
#: head, rounded down (the loaded-wrist experiment of thesis 4.4.4)
TEST_MASS_KG = 1.8
#: where it is clamped [m, flange frame]: on the head's side 0.10 m off the flange axis, 0.11 m out
#: (the head's centre is 0.03 m off it): its weight loads joint 6 as well as joint 5 (1.8 kg x g x
#: 0.10 m = 1.8 N·m, 16 % of joint 6's T_max, against the head's own 1.2 N·m)
TEST_MASS_COM = (0.0, 0.10, 0.11)
#: a robot that cannot run the loaded excitation even slowed (its joint 3 near its limit) is loaded
#: with half the mass, then a quarter; below that the run goes without the loaded pair
TEST_MASS_TRIES = 3
NONE = "none"

#: the plant's hidden effect -> the kind the diagnosis should name (None: outside the catalogue)
EXPECTED_KIND = {
    "thermal": "viscous_drift", "load_friction": "load_friction", "coulomb": "coulomb",
    "presliding_stiffness": "presliding", "elasticity": "elasticity", "payload_error": "payload",
    "motor_constant": "motor_constant", "ripple": "ripple", "backlash": None, "cogging": None, "gear_friction": None,
}
#: joints the plant's mechanism acts on (rx90.virtual.hidden), for the residual shrink and the unexplained joints
EFFECT_JOINTS = {
    "thermal": [1, 2, 3, 4, 5, 6], "load_friction": [5, 6], "coulomb": [1, 2, 3, 4, 5, 6],
    "presliding_stiffness": [1, 2, 3, 4, 5, 6], "elasticity": [1, 2, 3], "payload_error": [1, 2, 3, 4, 5, 6],
    "motor_constant": [2], "ripple": [1, 2, 3, 4, 5, 6], "backlash": [1], "cogging": [1, 2, 3],
    "gear_friction": [1, 2, 3], NONE: [1, 2, 3, 4, 5, 6],
}


def robot_seed(study_seed: int, run: int) -> int:
    """The robot of run ``run``: a 32-bit seed from the study seed and the run (never chosen by hand)."""
    return int(np.random.SeedSequence([int(study_seed), int(run), 29]).generate_state(1, dtype=np.uint32)[0])


def experiment_seed(study_seed: int, run: int, experiment: int) -> int:
    """The noise seed of experiment 0 (identification and baseline) or 1 (the diagnosed run) of a run
    (2 and 3: the same with the test mass on the head)."""
    return int(np.random.SeedSequence([int(study_seed), int(run), 17, int(experiment)]).generate_state(1)[0] % 2**31)


def plan(study_seed: int, runs: int, clean_every: int = 3, effects=None) -> list[str]:
    """The hidden effect of runs 0 .. runs-1: none in every ``clean_every``-th run (2, 5, ...), the
    others in blocks of len(effects) runs, each block a seeded random order of the effects (default
    all of EXPECTED_KIND; every effect as often). The plan of the first runs does not depend on ``runs``."""
    names = sorted(EXPECTED_KIND if not effects else effects)
    unknown = [n for n in names if n not in EXPECTED_KIND]
    if unknown:
        raise ValueError(f"unknown effects {unknown}; known: {sorted(EXPECTED_KIND)}")
    out, counter = [], 0
    for run in range(int(runs)):
        if int(clean_every) > 0 and run % int(clean_every) == int(clean_every) - 1:
            out.append(NONE)
            continue
        block, slot = divmod(counter, len(names))
        order = np.random.default_rng(np.random.SeedSequence([int(study_seed), block, 17])).permutation(len(names))
        out.append(names[int(order[slot])])
        counter += 1
    return out


def _measure(out: Path, effect: str, seed: int, robot: int, repeats: int, slowed: float | None = None,
             test_mass: float | None = None):
    """``rx90 measure excitation --repeats [--slowed] [--test-mass]`` on robot ``robot`` (its seed)."""
    import rx90.pipeline.measure as measure

    effects = None if effect == NONE else {effect: None}
    return measure.run_measure_excitation(robot=ROBOT, out=out, effects=effects, seed=seed, repeats=repeats, force=True,
                                          robot_seed=robot, slowed=slowed, test_mass=test_mass,
                                          test_mass_com=None if test_mass is None else list(TEST_MASS_COM))


def _measure_pair(folder: Path, effect: str, study_seed: int, run: int, robot: int, repeats: int,
                  test_mass: float | None = None, name: str = "", first: int = 0) -> tuple:
    """The baseline (no effect, experiment ``first``) and the run (``effect``, experiment ``first`` + 1)
    of one excitation, the run at the baseline's pace; where the arm with its effect cannot follow that
    (a heavier head stops on joint 3's following error) both again slower, as an engineer would
    re-record them. Each experiment its own noise draw (a loaded pair: experiments 2, 3)."""
    from rx90.errors import Rx90Error
    from rx90.virtual.experiments import EXCITATION_SLOW_STEP, EXCITATION_SLOW_TRIES

    slowed = None  # the baseline as the robot can follow it (the experiment slows it where it cannot)
    for attempt in range(EXCITATION_SLOW_TRIES + 1):
        baseline = _measure(folder / f"baseline{name}", NONE, experiment_seed(study_seed, run, first), robot, repeats,
                            slowed=slowed, test_mass=test_mass)
        try:
            measured = _measure(folder / f"measure{name}", effect, experiment_seed(study_seed, run, first + 1), robot, repeats,
                                slowed=baseline.summary["slowed"], test_mass=test_mass)
            return baseline, measured
        except Rx90Error as exc:
            if exc.field != "following_error_limit" or attempt == EXCITATION_SLOW_TRIES:
                raise
            slowed = baseline.summary["slowed"] * EXCITATION_SLOW_STEP
    raise AssertionError("unreachable")


def _loaded_pair(folder: Path, effect: str, study_seed: int, run: int, robot: int, repeats: int, mass: float):
    """The loaded pair (thesis 4.4.4: the excitation with ``mass`` on the head, baseline and run) and the
    mass it ran with: halved where the robot cannot follow the loaded excitation even slowed
    (:data:`TEST_MASS_TRIES` masses); None where it cannot with any."""
    from rx90.errors import Rx90Error

    for attempt in range(TEST_MASS_TRIES):
        clamped = float(mass) / 2**attempt
        try:
            return (*_measure_pair(folder, effect, study_seed, run, robot, repeats, clamped, "_loaded", 2), clamped)
        except Rx90Error as exc:
            if exc.field != "following_error_limit":
                raise
    return None


def _measure_tap(out: Path, effect: str, seed: int, robot: int, tap: str):
    """``rx90 measure tap`` (``tap`` "quick": the tests' two blows with shorter records) on robot ``robot``."""
    import rx90.pipeline.measure as measure

    effects = None if effect == NONE else {effect: None}
    return measure.run_measure_tap(robot=ROBOT, out=out, effects=effects, seed=seed, robot_seed=robot,
                                   quick=tap == "quick", force=True)


def _run(args) -> dict:
    """Worker: :func:`_blind_run`; a run the flow cannot finish (an rx90 error: e.g. the drawn robot's
    emergency stop in the excitation) is a finding of the study, not a crash of it: its row carries the
    ``error`` and is left out of the scores (and not stored as done, so a later study runs it again)."""
    from rx90.errors import Rx90Error

    study_seed, run, effect = args[0], args[1], args[2]
    try:
        return _blind_run(args)
    except Rx90Error as exc:
        return {"run": run, "effect": effect, "robot_seed": robot_seed(study_seed, run), "study_seed": study_seed,
                "error": str(exc)}


def _blind_run(args) -> dict:
    """One blind run on a new robot (identify, baseline, the run, diagnose), scored against the truth."""
    study_seed, run, effect, out, repeats, tap, test_mass = args
    from rx90.artefacts import load_json
    from rx90.pipeline.diagnose import run_diagnose
    from rx90.pipeline.identify import run_identify

    import json

    robot = robot_seed(study_seed, run)
    folder = Path(out) / f"run{run:03d}_{effect}"
    done = folder / "run.json"
    if done.is_file():
        row = json.loads(done.read_text())
        if ((row.get("study_seed"), row.get("robot_seed"), row.get("effect"), row.get("repeats", REPEATS),
             row.get("tap", "none"), row.get("test_mass_kg")) == (study_seed, robot, effect, repeats, tap, test_mass)):
            return row | {"reused": True}

    start = time.perf_counter()
    baseline, measured = _measure_pair(folder, effect, study_seed, run, robot, repeats)
    params = run_identify(robot_path=ROBOT, data=[baseline.measurement_path], out=folder / "identify",
                          figures=False, force=True).params_path
    data, reference = [measured.measurement_path], [baseline.measurement_path]
    clamped = _loaded_pair(folder, effect, study_seed, run, robot, repeats, test_mass) if test_mass else None
    if clamped is not None:  # the same excitation with a known mass clamped to the head, before and now
        loaded_baseline, loaded, clamped = clamped
        data.append(loaded.measurement_path)
        reference.append(loaded_baseline.measurement_path)
    if tap != "none":  # the impact test of the arm before (with the baseline) and now
        reference.append(_measure_tap(folder / "baseline_tap", NONE, experiment_seed(study_seed, run, 0), robot,
                                      tap).measurement_path)
        data.append(_measure_tap(folder / "measure_tap", effect, experiment_seed(study_seed, run, 1), robot,
                                 tap).measurement_path)
    measure_s = time.perf_counter() - start
    start = time.perf_counter()
    paired = run_diagnose(robot_path=ROBOT, params=params, data=data, out=folder / "diagnose",
                          baseline=reference, figures=False, force=True)
    diagnose_s = time.perf_counter() - start
    alone = run_diagnose(robot_path=ROBOT, params=params, data=data,
                         out=folder / "diagnose_no_baseline", figures=False, force=True)
    truth = load_json(measured.truth_path)
    magnitude = truth["effects"].get(effect, 0.0)
    row = score(run, effect, magnitude, paired.summary) | {"robot_seed": robot}
    without = score(run, effect, magnitude, alone.summary)
    row["no_baseline"] = {k: without[k] for k in ("named", "unexplained_joints", "correct", "false_alarm")}
    row |= {"study_seed": study_seed, "repeats": repeats, "tap": tap, "test_mass_kg": test_mass, "clamped_kg": clamped,
            "measure_s": round(measure_s, 1), "diagnose_s": round(diagnose_s, 1),
            "diagnosis": str(paired.diagnosis_path)}
    from rx90.artefacts import atomic_write

    with atomic_write(done) as temporary:
        temporary.write_text(json.dumps(row, indent=1), encoding="utf-8")
    return row


def score(run: int, effect: str, magnitude: float, summary: dict) -> dict:
    """One run's score from its diagnosis summary (see the module docstring)."""
    named = [e["name"] for e in summary["effects"]]
    unexplained = sorted(u["joint"] for u in summary["unexplained"])
    if effect == NONE:
        expected = None
        correct = not named and not unexplained
        wrong = named + [f"unexplained {j}" for j in unexplained]
    elif EXPECTED_KIND[effect] is None:  # reported unexplained on a joint the mechanism acts on, nothing named
        expected = None
        correct = not named and bool(set(unexplained) & set(EFFECT_JOINTS[effect]))
        wrong = named
    else:
        expected = EXPECTED_KIND[effect]
        correct = bool(named) and named[0] == expected
        wrong = [n for n in named if n != expected]
    joints = [j - 1 for j in EFFECT_JOINTS[effect]]
    before = np.asarray(summary["residual_rms_before"])[joints]
    after = np.asarray(summary["residual_rms_after"])[joints]
    shrink = 1.0 - float(np.sqrt(np.sum(after**2) / np.sum(before**2)))
    return {"run": run, "effect": effect, "magnitude": float(magnitude), "expected": expected, "named": named,
            "named_joints": [e["joints"] for e in summary["effects"]], "unexplained_joints": unexplained,
            "correct": bool(correct), "false_alarm": bool(wrong), "wrong": wrong, "residual_shrink": shrink}


def _should(effect: str) -> str:
    if effect == NONE:
        return "nothing (no effect)"
    return EXPECTED_KIND[effect] or "unexplained (outside the catalogue)"


def table(runs: list[dict]) -> list[dict]:
    """Per effect: runs, recall, false-alarm rate, mean residual shrink on its joints, and without the baseline."""
    rows = []
    for effect in sorted({r["effect"] for r in runs}, key=lambda e: (e == NONE, e)):
        mine = [r for r in runs if r["effect"] == effect]
        rows.append({"effect": effect, "expected": _should(effect), "runs": len(mine),
                     "recall": float(np.mean([r["correct"] for r in mine])),
                     "false_alarm_rate": float(np.mean([r["false_alarm"] for r in mine])),
                     "residual_shrink": float(np.mean([r["residual_shrink"] for r in mine])),
                     "recall_no_baseline": float(np.mean([r["no_baseline"]["correct"] for r in mine])),
                     "false_alarm_rate_no_baseline": float(np.mean([r["no_baseline"]["false_alarm"] for r in mine])),
                     "magnitudes": [round(r["magnitude"], 6) for r in mine],
                     "named": [r["named"] for r in mine], "unexplained": [r["unexplained_joints"] for r in mine]})
    return rows


def totals(runs: list[dict]) -> dict:
    """The headline numbers: recall per effect (worst), false alarms of the no-effect runs, outside effects named."""
    effects = [r for r in runs if r["effect"] != NONE]
    clean = [r for r in runs if r["effect"] == NONE]
    outside = [r for r in effects if EXPECTED_KIND[r["effect"]] is None]
    per = {e: float(np.mean([r["correct"] for r in effects if r["effect"] == e])) for e in sorted({r["effect"] for r in effects})}
    return {"effect_runs": len(effects), "clean_runs": len(clean),
            "recall": float(np.mean([r["correct"] for r in effects])) if effects else None,
            "worst_recall": min(per.values()) if per else None,
            "clean_false_alarm_rate": float(np.mean([r["false_alarm"] for r in clean])) if clean else None,
            "clean_false_alarm_rate_no_baseline": (float(np.mean([r["no_baseline"]["false_alarm"] for r in clean]))
                                                   if clean else None),
            "outside_named": sum(bool(r["named"]) for r in outside), "outside_runs": len(outside),
            "wrong_named": sum(bool(r["wrong"]) for r in effects)}


def _joints(joints: list[int]) -> str:
    """``[1, 2, 3, 5]`` -> ``1-3, 5``."""
    parts, start = [], None
    for k, j in enumerate(joints):
        if start is None:
            start = j
        if k + 1 == len(joints) or joints[k + 1] != j + 1:
            parts.append(str(start) if start == j else f"{start}-{j}")
            start = None
    return ", ".join(parts)


def _clamped(runs: list[dict], mass: float) -> str:
    """How many runs carried the full test mass, a smaller one, or none (their robot could not run it)."""
    masses = [r.get("clamped_kg") for r in runs]
    full = sum(m is not None and m == mass for m in masses)
    less = sum(m is not None and m < mass for m in masses)
    return f"{full} runs with it, {less} with less, {sum(m is None for m in masses)} without"


def markdown(rows: list[dict], runs: list[dict], meta: dict) -> str:
    t = totals(runs)
    lines = [f"Blind diagnosis, a new virtual robot for every run (study seed {meta['study_seed']}: {t['effect_runs']} runs "
             f"with one hidden effect at a drawn magnitude, {t['clean_runs']} without; per robot the model from `rx90 "
             f"identify` with defaults on a clean `rx90 measure excitation --repeats {meta['repeats']}`, that run its baseline, "
             "`rx90 diagnose --baseline` with defaults of another run"
             + (f", and the same excitation with a {meta['test_mass_kg']:g} kg test mass on the head "
                f"(`--test-mass`, at {', '.join(f'{x:g}' for x in TEST_MASS_COM)} m on the flange; halved where a robot "
                f"cannot run it: {_clamped(runs, meta['test_mass_kg'])}) before and after, diagnosed together"
                if meta.get("test_mass_kg") else "")
             + (f", a {meta['tap']} impact test before and after" if meta.get("tap", "none") != "none" else "")
             + "; `make diagnosis-study`):",
             "",
             "| hidden effect | should be named | runs | recall | false alarms | residual shrink on its joints | "
             "without baseline: recall / false alarms | named (and unexplained joints) |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in rows:
        named = "; ".join(", ".join(n + ([f"unexplained {_joints(u)}"] if u else [])) or "nothing"
                          for n, u in zip(r["named"], r["unexplained"]))
        lines.append(f"| {r['effect']} | {r['expected']} | {r['runs']} | {r['recall']:.0%} | {r['false_alarm_rate']:.0%} "
                     f"| {r['residual_shrink']:.0%} | {r['recall_no_baseline']:.0%} / {r['false_alarm_rate_no_baseline']:.0%} "
                     f"| {named} |")
    def share(x):  # a rate of no runs (a study without effect runs, or without clean ones) is "-"
        return "-" if x is None else f"{x:.0%}"

    lines += ["", f"Runs with an effect: recall {share(t['recall'])} (worst effect {share(t['worst_recall'])}), a wrong kind named "
              f"in {t['wrong_named']} of {t['effect_runs']}; outside the catalogue named in {t['outside_named']} of "
              f"{t['outside_runs']}. Runs without effect: false alarms {share(t['clean_false_alarm_rate'])} of {t['clean_runs']} "
              f"(without the baseline {share(t['clean_false_alarm_rate_no_baseline'])}). Recall: the first named effect is the "
              "right kind (outside the catalogue: nothing named and an unexplained residual on the effect's joints; no "
              "effect: nothing named, nothing unexplained); false alarm: a wrong kind named (no effect: anything named or "
              "reported unexplained); shrink: 1 - rms after/before of the diagnosed residual on the effect's joints.", ""]
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> Path:
    """Per hidden effect: recall and false alarms with the baseline and without it (bars)."""
    from rx90.pipeline.figures import finish_figure, pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), sharey=True)
    x = np.arange(len(rows))
    for ax, key, title in ((axes[0], "recall", "recall (the right kind first; unexplained; nothing)"),
                           (axes[1], "false_alarm_rate", "false alarms (a wrong kind; no effect: anything)")):
        ax.bar(x - 0.2, [r[key] for r in rows], 0.4, label="against the robot's baseline")
        ax.bar(x + 0.2, [r[f"{key}_no_baseline"] for r in rows], 0.4, label="without baseline")
        ax.set_xticks(x, [f"{r['effect']}\n({r['runs']})" for r in rows], rotation=60, fontsize=7)
        ax.set_title(title, fontsize=9)
        ax.set_ylim(0, 1.05)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].set_ylabel("share of the effect's runs")
    axes[0].axhline(0.9, color="k", lw=0.8, ls="--")
    axes[1].axhline(0.05, color="k", lw=0.8, ls="--")
    axes[0].legend(fontsize=7)
    fig.suptitle("Blind diagnosis, a new robot per run (runs per effect in brackets)")
    return finish_figure(Path(path), fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder (study.json, study.md, the runs)")
    parser.add_argument("--seed", type=int, required=True, help="study seed: the robots, effects and noise of every run")
    parser.add_argument("--runs", type=int, default=66, help="runs (a new robot each)")
    parser.add_argument("--clean-every", type=int, default=3, help="every n-th run has no hidden effect")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=REPEATS, help="excitation periods per measurement")
    parser.add_argument("--readme", type=Path, default=None, help="quote the table in this README's study block")
    parser.add_argument("--tap", choices=("full", "quick", "none"), default="full",
                        help="an impact test of the arm with the baseline and with the run, diagnosed on its "
                             "transmissions (quick: two blows, shorter records, less CPU; none: excitation only)")
    parser.add_argument("--effects", default=None,
                        help="comma-separated hidden effects the plan cycles through (default all)")
    parser.add_argument("--test-mass", type=float, default=TEST_MASS_KG,
                        help="kg: each run also measures the excitation with this known mass on the head, "
                             "with the baseline and with the run, diagnosed together (thesis 4.4.4; 0: none)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    from rx90.pipeline.report import write_study

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    chosen = [e.strip() for e in args.effects.split(",") if e.strip()] if args.effects else None
    effects = plan(args.seed, args.runs, args.clean_every, chosen)
    if args.test_mass < 0:
        parser.error(f"--test-mass must be a mass >= 0 kg, got {args.test_mass}")
    test_mass = float(args.test_mass) or None
    jobs = [(args.seed, run, effect, str(out), args.repeats, args.tap, test_mass) for run, effect in enumerate(effects)]
    if args.workers <= 1:
        runs = [_run(job) for job in jobs]
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
            runs = list(pool.map(_run, jobs))
    wall = time.perf_counter() - start
    reused = sum(bool(r.pop("reused", False)) for r in runs)
    failed = [r for r in runs if "error" in r]
    runs = [r for r in runs if "error" not in r]
    rows = table(runs)
    meta = {"study_seed": args.seed, "runs": len(runs), "repeats": args.repeats, "tap": args.tap,
            "test_mass_kg": test_mass, "effects": chosen,
            "workers": args.workers,
            "wall_s": round(wall, 1), "runs_reused": reused, "totals": totals(runs), "failed": failed}
    text = markdown(rows, runs, meta)
    if failed:
        text += ("\nRuns the flow could not finish (left out of the scores): "
                 + "; ".join(f"run {r['run']} ({r['effect']}, robot {r['robot_seed']}): {r['error']}" for r in failed) + "\n")
    timing = (f"{wall / 60:.1f} min on {args.workers} workers" if not reused else
              f"{len(runs) - reused} runs run, {reused} read from {out.name}/ (their measure + diagnose time "
              f"{sum(r['measure_s'] + r['diagnose_s'] for r in runs) / 60:.0f} min of one worker)")
    write_study(out, {"meta": meta, "table": rows, "runs": runs}, text + f"\n({timing})\n", readme=args.readme,
                begin=README_BEGIN, end=README_END)
    figure(rows, out / "study.png")
    print(text)
    print(timing)
    return {"meta": meta, "table": rows}


if __name__ == "__main__":
    main()
