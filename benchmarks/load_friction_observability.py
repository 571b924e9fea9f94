"""How much of the wrist's load-dependent friction does a paired excitation log resolve (issue 29, item 6)?

Reads a stored blind diagnosis study (``benchmarks/study_diagnosis.py --out DIR``: ``runNNN_EFFECT/``
with ``identify/params.parquet``, ``baseline/`` and ``measure/excitation.parquet``) and measures, on
the runs with the hidden ``load_friction`` effect and on the runs without effect, nothing re-measured:

* the paired residual r = (τ_run - τ_model) - (τ_baseline - τ_model) (``rx90 diagnose --baseline``),
  averaged over the excitation's periods (every kept period of every repeat is the same motion: the
  effect, a function of sgn q̇ and |τ|, is the same in each, the noise of two runs falls as 1/√P);
  ``noise of the average``: the per-sample scatter of the periods about their mean / √P;
* on the worm-gear joints 5, 6, the least-squares split of the period average into what the model's
  own asperity levels re-fitted explain (``level``: the selector's nuisance, thesis 4.4.2, a friction
  level that is the same at every load) and what the load-friction candidate's columns
  (ΔT_a ĝ + ΔT_c sgn w)·|τ_out|/T_max add beyond it (``load``: what tells load friction from a changed
  friction level, the part the selector's tests judge); ``chance``: the same ``load`` split of a
  noise-only series (each period's deviation from the mean, scaled to the noise of the average), the
  value the split gives with no effect.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/load_friction_observability.py --study DIR [--runs
run001_load_friction ...] [--json OUT.json]`` (about 4 s per run: reads, the model along the samples).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"
JOINTS = (5, 6)


def periods_of(x: np.ndarray, segment: np.ndarray, n_per: int) -> np.ndarray:
    """(P, n_per, ...) the whole periods of every segment of ``x`` (N, ...), stacked."""
    out = []
    for s in np.unique(segment):
        rows = x[segment == s]
        k = rows.shape[0] // n_per
        out.append(rows[: k * n_per].reshape((k, n_per) + rows.shape[1:]))
    return np.concatenate(out, axis=0)


def _fitted(D: np.ndarray, y: np.ndarray) -> np.ndarray:
    return D @ np.linalg.lstsq(D, y, rcond=None)[0]


def split_level_load(avg: np.ndarray, load_columns: np.ndarray, level_columns: np.ndarray) -> tuple[float, float]:
    """rms of the level part (``level_columns`` alone) and of what ``load_columns`` add beyond it."""
    C = load_columns[:, np.any(load_columns != 0, axis=0)]
    Z = level_columns[:, np.any(level_columns != 0, axis=0)]
    f0 = _fitted(Z, avg)
    f1 = _fitted(np.hstack([C, Z]), avg)
    return float(np.sqrt(np.mean(f0**2))), float(np.sqrt(np.mean((f1 - f0) ** 2)))


def measure_run(folder: Path) -> dict:
    """The numbers of the module docstring for one stored run."""
    import rx90.pipeline.diagnose as dg
    from rx90.model.effects import terms as et
    from rx90.pipeline.measurements import load_measurement
    from rx90.pipeline.models import load_appended_effects, model_presliding, robot_from_params

    params = folder / "identify" / "params.parquet"
    data, reference = folder / "measure" / "excitation.parquet", folder / "baseline" / "excitation.parquet"
    robot = robot_from_params(ROBOT, params)
    existing = load_appended_effects(params, robot)
    samples = dg.prepare_samples(robot, [data], None, presliding=model_presliding(robot, params))
    context = dg.context_of(robot, samples)
    residual = samples.tau - dg.model_torque(robot, context, existing)
    residual = residual - dg.baseline_residual(robot, samples, [reference], existing)
    m = load_measurement(data, robot)
    n_per = int(round(m.period_s * m.sample_rate_hz))
    R = periods_of(residual, samples.segment, n_per)
    P = R.shape[0]
    avg = R.mean(axis=0)
    deviation = (R - avg) * math.sqrt(P / (P - 1)) / math.sqrt(P)  # each a noise-only series at the average's noise
    noise = np.sqrt(np.mean(R.var(axis=0, ddof=1), axis=0) / P)
    terms = et.candidate_terms(context, kinds=["load_friction"])
    load = np.concatenate([periods_of(t.columns(context), samples.segment, n_per).mean(axis=0) for t in terms], axis=2)
    asperity = [i for i, name in enumerate(context.friction_names) if name.startswith("T_aBL")]
    level = periods_of(context.friction_columns[:, :, asperity], samples.segment, n_per).mean(axis=0)
    run = json.loads((folder / "run.json").read_text()) if (folder / "run.json").is_file() else {}
    row = {"run": folder.name, "effect": run.get("effect"), "magnitude": run.get("magnitude"), "periods": P,
           "named": run.get("named"), "unexplained": run.get("unexplained_joints")}
    for j in JOINTS:
        lv, ld = split_level_load(avg[:, j - 1], load[:, j - 1, :], level[:, j - 1, :])
        chance = [split_level_load(deviation[p, :, j - 1], load[:, j - 1, :], level[:, j - 1, :])[1] for p in range(P)]
        row[f"joint{j}"] = {"noise_of_average": float(noise[j - 1]), "level": lv, "load": ld,
                            "load_chance": float(np.mean(chance))}
    return row


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--study", type=Path, required=True, help="a study folder of benchmarks/study_diagnosis.py")
    parser.add_argument("--runs", nargs="*", default=None,
                        help="run folders (default: every load_friction run and every run without effect)")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args(argv)
    folders = ([args.study / r for r in args.runs] if args.runs else
               sorted(p for p in args.study.glob("run*") if p.name.endswith(("_load_friction", "_none"))))
    rows = []
    print("run | kappa | P | joint 5: noise of avg, level, load (chance) | joint 6: the same  [N·m rms]")
    for folder in folders:
        row = measure_run(folder)
        rows.append(row)
        cells = [f"{row[f'joint{j}']['noise_of_average']:.4f}, {row[f'joint{j}']['level']:.4f}, "
                 f"{row[f'joint{j}']['load']:.4f} ({row[f'joint{j}']['load_chance']:.4f})" for j in JOINTS]
        print(f"{row['run']} | {row['magnitude'] or 0:.2f} | {row['periods']} | " + " | ".join(cells))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    return rows


if __name__ == "__main__":
    main()
