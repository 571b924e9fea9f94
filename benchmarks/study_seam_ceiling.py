"""Seam-prediction ceiling study (issue 17): is what is left of the seam mismatch identification or model structure?

Issue 17 asks that on every demo seam the identified model predict the virtual robot's measured path
error (the focal point of the resolver angles, lateral y and vertical z in the seam frame, thesis
fig 5.6) at least :data:`RATIO` x better than the unidentified config priors (peak |predicted -
measured| over y and z) and within :data:`TARGET_UM` µm. This study puts the demo's identified model
beside models that know more than any identification can, and beside a plant without friction:

* ``priors``: the config priors with the config's prior elastic joints (:meth:`Robot.flexibility`),
  as ``rx90 simulate --flexible`` (the demo's ``simulate/priors``);
* ``identified``: ``--params`` (with any effects ``rx90 diagnose`` appended) and the identified
  ``--flexibility``, as ``rx90 simulate --params --flexibility`` (the demo's ``simulate``);
* ``true_params``: the identified model with the virtual robot's true parameters in the model's
  form (key ``parameters`` of the measurement's truth sidecar: links, motor inertias, spring) and
  the identified flexibility; its friction magnitudes are those that fit this robot's steady GMS
  curve (truth ``this_robot.friction_sites``) best with the identified model's own sliding-law
  shapes (:func:`true_friction_magnitudes`; the sidecar's ``parameters`` fit the config's shapes,
  which the Stribeck fit replaces);
* ``true_params_k``: the same with the robot's true stiffness and damping of every transmission (truth
  ``effect_details.elasticity``; the coupled wrist 5-6 as the model's elastic pair);
* ``frictionless``: the seam re-welded on the virtual robot with every friction site's slip limits
  and viscous law scaled by :data:`FRICTION_SCALE` (:func:`frictionless_plant`; the measurement's own
  effects and seed, read from its truth sidecar and provenance), predicted by the identified model
  and by the priors with every friction parameter scaled the same way (``frictionless_identified``,
  ``frictionless_priors``).

If the true-parameter models do no better than the identified one while the frictionless pair meets
the target, what is left is the model's structure (the plant's generalised Maxwell-slip friction
against the model's LuGre law, the wrist's elasticity, the cabinet's interpolator), not its
identification. The predictions are :func:`rx90.model.seam.run.run_one` and the scores
:func:`rx90.pipeline.simulate.compare_with_measured` (no physics of its own). The truth sidecars are
read here only to build the what-if models and to score; the model code never reads them.

Writes ``OUT/study.json`` (every comparison) and ``OUT/study.md`` (the tables), the frictionless
seams under ``OUT/frictionless/<seam>/``; ``--readme README.md`` quotes the tables between
``<!-- seam-ceiling:begin -->`` and ``<!-- seam-ceiling:end -->``
(:func:`rx90.pipeline.report.write_study`). Two workers (``--workers``).

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/study_seam_ceiling.py --out artefacts/seam_ceiling
[--readme README.md]`` (after ``make demo``) or ``make seam-ceiling``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

README_BEGIN = "<!-- seam-ceiling:begin -->"
README_END = "<!-- seam-ceiling:end -->"
SEAMS = ("line", "corner_follow", "corner_follow_g2", "corner_fixed")
TARGET_UM = 25.0  #: issue 17: identified within this peak difference [µm]
RATIO = 2.0  #: issue 17: ... and this many times better than the priors
FRICTION_SCALE = 1e-6  #: "no friction": the plant's sites and the model's friction magnitudes times this
#: (key, column label), the models scored against the demo's measured seam
MODELS = (("priors", "priors"), ("identified", "identified"), ("true_params", "true params"),
          ("true_params_k", "true params + true k, d"))
#: (key, column label), the models scored against the frictionless re-weld
FRICTIONLESS = (("frictionless_priors", "priors"), ("frictionless_identified", "identified"))


@dataclasses.dataclass(frozen=True)
class SeamInputs:
    """One demo seam: its measurement, truth sidecar, seam config and how it was measured."""

    name: str
    measurement: Path
    truth_path: Path
    seam_config: Path
    effects: dict
    seed: int
    speed: float | None
    radius: float | None


def seam_inputs(artefacts: Path, name: str, robot: Path) -> SeamInputs:
    """The demo's measurement of seam ``name`` (``ARTEFACTS/measure/seams/seam_<name>.parquet`` and its
    truth sidecar): the seam config and the experiment's seed, speed and radius from its provenance,
    the requested hidden effects from the truth. Refused (Rx90Error naming the file) when a file is
    missing or the seam/robot config no longer is the one the seam was measured with."""
    from rx90.artefacts import load_json, read_provenance, sha256_file
    from rx90.errors import Rx90Error
    from rx90.pipeline.measure import truth_path_for

    measurement = Path(artefacts) / "measure" / "seams" / f"seam_{name}.parquet"
    truth_path = truth_path_for(measurement)
    for path in (measurement, truth_path):
        if not path.is_file():
            raise Rx90Error("missing (run make demo first)", file=path)
    provenance = read_provenance(measurement)
    seams = {k: v for k, v in provenance.inputs.items() if k.endswith((".yaml", ".yml"))}
    if len(seams) != 1:
        raise Rx90Error(f"expected one seam config among the inputs, got {sorted(provenance.inputs)}", file=measurement,
                        field="rx90.inputs")
    (key, digest), = seams.items()
    seam_config = Path(key)
    if not seam_config.is_file() or sha256_file(seam_config) != digest:
        raise Rx90Error(f"the seam config {key} is missing or changed since the measurement (re-run make demo)",
                        file=measurement, field="rx90.inputs")
    if sha256_file(robot) not in (provenance.config_sha256 or {}).values():
        raise Rx90Error(f"measured with another robot config than {robot} (re-run make demo)", file=measurement,
                        field="rx90.config")
    truth = load_json(truth_path)
    try:
        effects = dict(truth["requested_effects"])
        seed = int(provenance.arguments["seed"])
    except (KeyError, TypeError, ValueError):
        raise Rx90Error("expected requested_effects (truth) and the seed (provenance arguments)", file=truth_path,
                        field="requested_effects") from None
    return SeamInputs(name, measurement, truth_path, seam_config, effects, seed,
                      provenance.arguments.get("speed"), provenance.arguments.get("radius"))


def true_parameters(robot, truth: dict, truth_path: Path) -> np.ndarray:
    """The virtual robot's true parameters (truth ``parameters``) in the model's order."""
    from rx90.errors import Rx90Error

    table = truth.get("parameters") or {}
    missing = [n for n in robot.parameter_names if n not in table]
    if missing:
        raise Rx90Error(f"no true value of {missing}", file=truth_path, field="parameters")
    return np.array([float(table[n]) for n in robot.parameter_names])


def true_friction_magnitudes(robot, truth: dict, truth_path: Path) -> np.ndarray:
    """The magnitudes (``robot.friction.linear_names`` order) of ``robot``'s sliding laws, shapes as
    they are, fitted by relative least squares to this robot's steady GMS curves on 0.002-4 rad/s
    (the velocities and weights of the virtual robot's ``equivalent_friction``)."""
    from rx90.errors import Rx90Error
    from rx90.virtual.gms import GmsSite

    sites = (truth.get("this_robot") or {}).get("friction_sites") or {}
    v = np.geomspace(2e-3, 4.0, 60)
    out = []
    for key, model in robot.friction.models.items():
        if key not in sites:
            raise Rx90Error(f"no friction site {key!r}", file=truth_path, field="this_robot.friction_sites")
        target = GmsSite.from_dict(sites[key]).steady_torque(v)
        weights = 1.0 / np.maximum(np.abs(target), 1e-9)
        values, *_ = np.linalg.lstsq(model.linear_columns(v) * weights[:, None], target * weights, rcond=None)
        out.append(values)
    return np.concatenate(out)


def true_model(identified, truth: dict, truth_path: Path):
    """The identified model with the true links, motor inertias and spring and the true friction
    magnitudes for its own sliding-law shapes."""
    p = true_parameters(identified, truth, truth_path)
    friction = true_friction_magnitudes(identified, truth, truth_path)
    p[p.size - friction.size:] = friction
    return identified.with_parameters(p)


def true_flexibility(truth: dict, truth_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The plant's transmission stiffness and damping (truth ``effect_details.elasticity``), all six
    (the model's parametrisation: deflections A (theta - q), the coupled wrist as a pair)."""
    from rx90.errors import Rx90Error

    try:
        detail = truth["effect_details"]["elasticity"]
        k = np.asarray(detail["stiffness_Nm_per_rad"], float).copy()
        d = np.asarray(detail["damping_Nms_per_rad"], float).copy()
    except (KeyError, TypeError, ValueError):
        raise Rx90Error("expected effect_details.elasticity with stiffness_Nm_per_rad and damping_Nms_per_rad "
                        "(measure the seam with --effects elasticity)", file=truth_path, field="effect_details") from None
    if k.shape != (6,) or d.shape != (6,):
        raise Rx90Error("expected 6 stiffness and 6 damping values", file=truth_path, field="effect_details.elasticity")
    return k, d


def without_friction(robot):
    """A copy of ``robot`` with every friction parameter (group ``friction``) scaled by FRICTION_SCALE."""
    p = robot.parameters.copy()
    friction = np.asarray(robot.parameter_groups) == "friction"
    p[friction] *= FRICTION_SCALE
    return robot.with_parameters(p)


@contextlib.contextmanager
def frictionless_plant():
    """Within the block, the virtual robot's friction sites (:class:`rx90.virtual.gms.GmsSite`) have
    their slip limits W_i, and of the viscous law the linear term (and a gear site's power-law
    term), scaled by FRICTION_SCALE: the load-dependent and thermal friction scale with them. Patches
    :func:`rx90.virtual.effects.draw_robot` (what :class:`VirtualRobot` draws its robot with) and
    restores it."""
    import rx90.virtual.effects as effects
    from rx90.virtual.gms import VISCOUS_BEARING

    original = effects.draw_robot

    def draw(config, seed):
        drawn = original(config, seed)
        sites = []
        for site in drawn.sites:
            viscous = list(site.viscous)
            viscous[0] *= FRICTION_SCALE
            if site.viscous_kind != VISCOUS_BEARING:  # gear: c_lin v + c_pow sign(v)|v|^eps
                viscous[1] *= FRICTION_SCALE
            sites.append(dataclasses.replace(site, limit=site.limit * FRICTION_SCALE, viscous=tuple(viscous)))
        return dataclasses.replace(drawn, sites=sites)

    effects.draw_robot = draw
    try:
        yield
    finally:
        effects.draw_robot = original


def _models(kinds, robot_path: Path, params: Path, flexibility: Path, truth: dict, truth_path: Path) -> dict:
    """key -> (robot, (stiffness, damping), appended effects) for the model ``kinds``."""
    from rx90.pipeline.models import load_appended_effects, load_flexibility, robot_from_params

    out = {}
    priors = robot_from_params(robot_path, None)
    identified = robot_from_params(robot_path, params)
    k, d, _ = load_flexibility(flexibility)
    for kind in kinds:
        if kind == "priors":
            out[kind] = (priors, priors.flexibility(), [])
        elif kind == "identified":
            out[kind] = (identified, (k, d), load_appended_effects(params, identified))
        elif kind == "true_params":
            out[kind] = (true_model(identified, truth, truth_path), (k, d), [])
        elif kind == "true_params_k":
            out[kind] = (true_model(identified, truth, truth_path), true_flexibility(truth, truth_path), [])
        elif kind == "frictionless_priors":
            out[kind] = (without_friction(priors), priors.flexibility(), [])
        elif kind == "frictionless_identified":
            out[kind] = (without_friction(identified), (k, d), [])
        else:
            raise ValueError(kind)
    return out


def effects_spec(effects: dict) -> str:
    """The ``--effects`` spelling of requested effects (a name alone: this robot's own magnitude)."""
    return ",".join(name if value is None else f"{name}={value:g}" for name, value in sorted(effects.items())) or "none"


def _score(comparison: dict) -> dict:
    return {"peak_um": [round(x * 1e3, 2) for x in comparison["max_abs_difference_mm"]],
            "rms_um": [round(x * 1e3, 2) for x in comparison["rms_difference_mm"]],
            "measured_peak_um": [round(x * 1e3, 2) for x in comparison["max_abs_measured_mm"]]}


def _run(task) -> dict:
    """Worker: one seam's models against the demo's measurement, or (``frictionless``) the re-weld
    without friction and the frictionless pair against it."""
    job, name, artefacts, params, flexibility, robot_path, out = task
    from rx90.artefacts import load_json
    from rx90.config import load_seam_config
    from rx90.model.seam.run import run_one
    from rx90.pipeline.measure import run_measure_seam
    from rx90.pipeline.simulate import compare_with_measured

    start = time.perf_counter()
    robot_path = Path(robot_path)
    inputs = seam_inputs(Path(artefacts), name, robot_path)
    seam = load_seam_config(inputs.seam_config)
    truth = load_json(inputs.truth_path)
    measured = inputs.measurement
    kinds = [k for k, _ in (FRICTIONLESS if job == "frictionless" else MODELS)]
    if job == "frictionless":
        with frictionless_plant():
            measured = run_measure_seam(robot=robot_path, seam=inputs.seam_config, out=Path(out) / "frictionless" / name,
                                        effects=inputs.effects, seed=inputs.seed, speed=inputs.speed,
                                        radius=inputs.radius, force=True,
                                        command="benchmarks/study_seam_ceiling.py (frictionless plant)").measurement_path
    scores = {}
    for kind, (robot, elastic, effects) in _models(kinds, robot_path, Path(params), Path(flexibility), truth,
                                                   inputs.truth_path).items():
        run = run_one(robot, seam, speed=inputs.speed, radius=inputs.radius, effects=effects, flexibility=elastic)
        scores[kind] = _score(compare_with_measured(run, measured, seam))
    return {"seam": name, "job": job, "measured": str(measured), "effects": inputs.effects, "seed": inputs.seed,
            "scores": scores, "wall_s": round(time.perf_counter() - start, 1)}


def verdict(priors: dict, identified: dict) -> dict:
    """Issue 17's test: ratio of the priors' to the identified model's peak difference (the larger of
    y and z each), and whether that ratio is >= RATIO and the identified peak <= TARGET_UM."""
    p, i = max(priors["peak_um"]), max(identified["peak_um"])
    ratio = p / i if i > 0 else float("inf")
    return {"priors_peak_um": p, "identified_peak_um": i, "ratio": ratio, "within_target": i <= TARGET_UM,
            "met": ratio >= RATIO and i <= TARGET_UM}


def table(runs: list[dict]) -> list[dict]:
    """Per seam: every model's scores and the verdicts on the demo seam and on the frictionless one."""
    rows = []
    for name in dict.fromkeys(r["seam"] for r in runs):
        scores = {}
        for r in runs:
            if r["seam"] == name:
                scores |= r["scores"]
        rows.append({"seam": name, "scores": scores,
                     "verdict": verdict(scores["priors"], scores["identified"]),
                     "verdict_frictionless": verdict(scores["frictionless_priors"], scores["frictionless_identified"])})
    return rows


def _pair(values) -> str:
    return f"{values[0]:.1f} / {values[1]:.1f}"


def _verdict_cells(v: dict) -> str:
    return f"{v['ratio']:.2f} | {'yes' if v['within_target'] else 'no'}"


def markdown(rows: list[dict], meta: dict) -> str:
    """The study's tables: peak and rms |predicted - measured| (y / z) per seam and model, the verdicts."""
    heads = [label for _, label in MODELS] + [f"no friction: {label}" for _, label in FRICTIONLESS]
    keys = [key for key, _ in MODELS] + [key for key, _ in FRICTIONLESS]
    verdict_heads = (f"priors / identified | identified ≤ {TARGET_UM:g} µm | no friction: priors / identified "
                     f"| no friction: ≤ {TARGET_UM:g} µm")
    lines = [f"Seam prediction against the virtual robot's measured seam, |predicted - measured| path error, lateral y "
             f"/ vertical z [µm] (issue 17: identified ≥ {RATIO:g}x better than the priors and ≤ {TARGET_UM:g} µm, peak "
             f"over y and z; `make seam-ceiling`, {meta['wall_s'] / 60:.1f} min on {meta['workers']} workers). "
             f"True params: the virtual robot's true parameters in the model's form; no friction: the seam re-welded "
             f"with every friction site x {FRICTION_SCALE:g} (`--effects {meta['effects']} --seed {meta['seed']}`, as "
             f"the demo measured it) and predicted by models with their friction x {FRICTION_SCALE:g}.", ""]
    for what, field in (("peak", "peak_um"), ("rms", "rms_um")):
        lines += [f"| seam, {what} y / z | " + " | ".join(heads) + (f" | {verdict_heads} |" if what == "peak" else " |"),
                  "| --- |" + " ---: |" * (len(heads) + (4 if what == "peak" else 0))]
        for r in rows:
            cells = [_pair(r["scores"][k][field]) for k in keys]
            tail = f" | {_verdict_cells(r['verdict'])} | {_verdict_cells(r['verdict_frictionless'])}" if what == "peak" else ""
            lines.append(f"| {r['seam']} | " + " | ".join(cells) + tail + " |")
        lines.append("")
    met = [r["seam"] for r in rows if r["verdict"]["met"]]
    met_free = [r["seam"] for r in rows if r["verdict_frictionless"]["met"]]
    lines += [f"Target met on the demo seams: {', '.join(met) or 'none'}; without friction: {', '.join(met_free) or 'none'} "
              f"(of {len(rows)}).", ""]
    # the ceiling of the model's form: the better of the two true-parameter models against the identified one
    ceiling = [f"{r['seam']} {min(max(r['scores'][k]['peak_um']) for k in ('true_params', 'true_params_k')):.1f} "
               f"(identified {r['verdict']['identified_peak_um']:.1f})" for r in rows]
    lines += ["Peak over y and z with the true parameters, the better of the two true-parameter models: "
              + "; ".join(ceiling) + " µm.", ""]
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder (study.json, study.md, the frictionless seams)")
    parser.add_argument("--artefacts", type=Path, default=Path("artefacts"), help="the demo's artefacts (measure/seams)")
    parser.add_argument("--params", type=Path, default=Path("artefacts/identify/params.parquet"))
    parser.add_argument("--flexibility", type=Path, default=Path("artefacts/flexibility/flexibility.json"))
    parser.add_argument("--robot", type=Path, default=Path("configs/robots/rx90b.yaml"))
    parser.add_argument("--seams", default=",".join(SEAMS), help="comma-separated seam names (default: the demo's four)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--readme", type=Path, default=None, help="quote the tables in this README's seam-ceiling block")
    args = parser.parse_args(argv)
    from rx90.pipeline.report import write_study

    names = [s.strip() for s in args.seams.split(",") if s.strip()]
    inputs = [seam_inputs(args.artefacts, name, args.robot) for name in names]  # refused here, before any run
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    # the frictionless jobs (a weld and two predictions) first: the longest, they balance the pool
    tasks = [(job, name, str(args.artefacts), str(args.params), str(args.flexibility), str(args.robot), str(out))
             for job in ("frictionless", "demo") for name in names]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
        runs = list(pool.map(_run, tasks))
    wall = time.perf_counter() - start
    rows = table(runs)
    effects = sorted({effects_spec(i.effects) for i in inputs})
    seeds = sorted({i.seed for i in inputs})
    meta = {"seams": names, "workers": args.workers, "wall_s": round(wall, 1), "artefacts": str(args.artefacts),
            "params": str(args.params), "flexibility": str(args.flexibility), "robot": str(args.robot),
            "effects": ", ".join(effects), "seed": ", ".join(map(str, seeds)), "friction_scale": FRICTION_SCALE,
            "target_um": TARGET_UM, "ratio": RATIO}
    text = markdown(rows, meta)
    write_study(out, {"meta": meta, "table": rows, "runs": runs}, text, readme=args.readme, begin=README_BEGIN, end=README_END)
    print(text)
    return {"meta": meta, "table": rows}


if __name__ == "__main__":
    main()
