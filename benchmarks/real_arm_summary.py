"""The real arm's numbers, collected from the stages of ``make real-arm`` (issue 28).

Reads, under ``--artefacts`` (default ``artefacts/real_arm``), what the stages wrote: the validation
of the identified model and of the config's priors on the predicted run (``validate/validation.json``,
its ``validation`` block: relative rms per joint, raw and 10x decimated), the identification's
summary (payload, counterbalance scale with their standard deviations, realisable links), the closed
loop's prediction of the run from its reference alone (``closed_loop/predicted/*_closed_loop.json``),
the diagnosis with the counterbalance left out and the link-side encoder stiffness fit when present.
Writes ``summary.json`` (keys ``validation.identified.raw``, ``validation.identified.decimated``, the
same under ``validation.priors``, ``closed_loop.following_error_ratio``: six numbers each) and
``summary.md`` atomically, and with ``--readme FILE`` quotes the Markdown in FILE's real-arm block.
Which run was fitted and which predicted is recorded from the stages' own inputs.

Run: ``.venv/bin/python benchmarks/real_arm_summary.py --artefacts artefacts/real_arm --readme docs/real_arm.md``
(``make real-arm`` does).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rx90.artefacts import atomic_write, load_json  # noqa: E402
from rx90.errors import Rx90Error  # noqa: E402
from rx90.pipeline.report import quote_in_readme  # noqa: E402

README_BEGIN = "<!-- real-arm:begin (written by `make real-arm`; do not edit) -->"
README_END = "<!-- real-arm:end -->"
FRONT_BEGIN = "<!-- real-arm-front:begin (written by `make real-arm`; do not edit) -->"
FRONT_END = "<!-- real-arm-front:end -->"


def _read(path: Path) -> dict:
    if not path.is_file():
        raise Rx90Error("missing: run the real-arm stage that writes it first (make real-arm)", file=path)
    return load_json(path)


def _one(folder: Path, pattern: str) -> Path | None:
    found = sorted(folder.glob(pattern))
    return found[0] if found else None


def collect(artefacts: Path) -> dict:
    validation_doc = _read(artefacts / "validate" / "validation.json")
    block = validation_doc.get("validation")
    if not isinstance(block, dict) or "identified" not in block or "priors" not in block:
        raise Rx90Error("has no validation block with the identified model and the priors (rx90 validate)",
                        file=artefacts / "validate" / "validation.json", field="validation")
    summary = {"validation": {name: {kind: [float(v) for v in block[name][kind]] for kind in ("raw", "decimated")}
                              for name in ("identified", "priors")},
               "predicted_log": str(validation_doc.get("data", "")), "fitted_log": ""}
    summary["validation"]["ratio_priors_over_identified"] = {
        kind: [p / i if i > 0 else float("inf") for p, i in zip(summary["validation"]["priors"][kind],
                                                               summary["validation"]["identified"][kind])]
        for kind in ("raw", "decimated")}
    verdict = validation_doc.get("verdict")
    if isinstance(verdict, dict) and isinstance(verdict.get("joints"), list):
        summary["verdict"] = [{"joint": j.get("joint"), "pass": bool(j.get("pass")), "reasons": j.get("reasons", [])}
                              for j in verdict["joints"]]
    identify = artefacts / "identify" / "identify.summary.json"
    if identify.is_file():
        ident = _read(identify)
        summary["identification"] = {key: ident[key] for key in (
            "method", "n_singular", "rank", "realisable_links", "payload_mass_kg", "payload_mass_std_kg",
            "payload_mass_prior_kg", "payload", "spring", "counterbalance") if key in ident}
        summary["fitted_log"] = ", ".join(str(d) for d in ident.get("data", [])) if isinstance(ident.get("data"), list) else ""
    predicted = _one(artefacts / "closed_loop" / "predicted", "*_closed_loop.json")
    if predicted is not None:
        loop = _read(predicted)
        summary["closed_loop"] = {"following_error_ratio": [float(v) for v in loop["following_error_ratio"]],
                                  "torque_ratio": [float(v) for v in loop.get("torque_ratio", [])],
                                  "baselines": loop.get("baselines", {}), "log": loop.get("log")}
    diagnosis = artefacts / "diagnose" / "diagnosis.json"
    if diagnosis.is_file():
        d = _read(diagnosis)
        summary["diagnosis"] = {key: d.get(key) for key in ("conclusion", "residual_rms_before", "residual_rms_after")}
    complete = artefacts / "diagnose_complete" / "diagnosis.json"
    if complete.is_file():
        summary["diagnosis_complete_model"] = {"conclusion": _read(complete).get("conclusion")}
    stiffness = _one(artefacts / "flexibility", "*.json")
    if stiffness is not None:
        summary["flexibility"] = {k: v for k, v in _read(stiffness).items() if not str(k).startswith("rx90.")}
    return summary


def _row(label: str, values) -> str:
    return f"| {label} | " + " | ".join(f"{v:.3g}" for v in values) + " |"


def markdown(summary: dict) -> str:
    v = summary["validation"]
    lines = ["Torque residual on the predicted run (relative rms per joint, drive torque × gear ratio; "
             "the model identified on the fitted run, the config's CAD priors beside it):", "",
             "| | J1 | J2 | J3 | J4 | J5 | J6 |", "|---|---|---|---|---|---|---|",
             _row("identified, raw", v["identified"]["raw"]), _row("identified, 10x decimated", v["identified"]["decimated"]),
             _row("priors, raw", v["priors"]["raw"]), _row("priors, 10x decimated", v["priors"]["decimated"]),
             _row("priors / identified, raw", v["ratio_priors_over_identified"]["raw"]), ""]
    for entry in summary.get("verdict") or []:
        if entry is summary["verdict"][0]:
            lines += ["`rx90 validate --verdict` on the predicted run, per joint:", ""]
        lines.append(f"- joint {entry['joint']}: {'pass' if entry['pass'] else 'fail'}"
                     + (f" ({'; '.join(entry['reasons'])})" if entry["reasons"] else ""))
    if summary.get("verdict"):
        lines.append("")
    loop = summary.get("closed_loop")
    if loop:
        lines += ["Closed loop on the predicted run's reference alone, rms(predicted − measured following error) / "
                  "rms(measured following error):", "", "| | J1 | J2 | J3 | J4 | J5 | J6 |", "|---|---|---|---|---|---|---|",
                  _row("closed loop (cabinet fitted on the fitted run)", loop["following_error_ratio"])]
        for name, values in (loop.get("baselines") or {}).items():
            if isinstance(values, list) and len(values) == 6:
                lines.append(_row(f"baseline: {name.replace('_', ' ')}", values))
        if loop.get("torque_ratio"):
            lines.append(_row("motor torque through the loop, relative rms", loop["torque_ratio"]))
        lines.append("")
    ident = summary.get("identification") or {}
    payload, spring = ident.get("payload") or {}, (ident.get("spring") or {})
    facts = []
    if "mass_kg" in payload:
        com = payload.get("com_m") or [float("nan")] * 3
        com_std = payload.get("com_std_m") or [float("nan")] * 3
        facts.append(f"payload {payload['mass_kg']:.1f} ± {payload.get('mass_std_kg', float('nan')):.1f} kg "
                     f"(prior {payload.get('mass_prior_kg', float('nan')):.0f} kg"
                     + ("; not identifiable from one experiment, set by the prior and the constraints" if not payload.get("identifiable", True) else "")
                     + f"), centre of mass {1e3 * com[2]:.1f} ± {1e3 * com_std[2]:.1f} mm along the flange axis")
    for name, entry in spring.items():
        if isinstance(entry, dict) and "value" in entry:
            facts.append(f"{name} {entry['value']:.3f} ± {entry.get('std', float('nan')):.3f} (prior {entry.get('prior', float('nan')):.3g})")
    if "realisable_links" in ident:
        facts.append(f"physically consistent links {ident['realisable_links']}")
    if facts:
        lines += ["Identified on the fitted run: " + "; ".join(facts) + ".", ""]
    d = summary.get("diagnosis")
    if d and d.get("conclusion"):
        before, after = d.get("residual_rms_before") or [], d.get("residual_rms_after") or []
        shrink = (f"; joint 2's residual {before[1]:.0f} -> {after[1]:.0f} N·m ({before[1] / after[1]:.1f}x smaller)"
                  if len(before) > 1 and len(after) > 1 and after[1] > 0 else "")
        lines += [f"Diagnosis of the fitted run with the counterbalance left out of the config: {d['conclusion']}{shrink}.", ""]
    complete = summary.get("diagnosis_complete_model")
    if complete and complete.get("conclusion"):
        lines += [f"Diagnosis of the predicted run by the identified model, counterbalance included: {complete['conclusion']}.", ""]
    per_joint = ((summary.get("flexibility") or {}).get("link_encoders") or {}).get("per_joint") or []
    parts = []
    for entry in per_joint:
        k, std, published = entry.get("stiffness_Nm_per_rad"), entry.get("stiffness_std_Nm_per_rad"), entry.get("published_Nm_per_rad")
        text = f"axis {entry.get('joint')}: " + (f"{k:.3g} ± {std:.2g}" if k else "no significant estimate")
        text += f", encoder lag {entry.get('lag_ms', float('nan')):.2f} ms"
        if published:
            text += f" (published {published:.3g}, {entry.get('published_off_by_std', float('nan')):+.1f} std of the compliance away)"
        prediction = entry.get("prediction") or {}
        if "rms_residual_urad" in prediction:
            text += f"; the other run's deflection predicted to {prediction['rms_residual_urad']:.0f} of {prediction.get('rms_deflection_urad', float('nan')):.0f} µrad rms"
        parts.append(text)
    if parts:
        lines.append("Transmission stiffness from the link-side encoders [N·m/rad], fitted on the fitted run: " + "; ".join(parts) + ".")
    return "\n".join(lines).rstrip() + "\n"


def front_markdown(summary: dict) -> str:
    """Two lines for the front page: what identification buys on the other run, and the closed loop."""
    ratio = summary["validation"]["ratio_priors_over_identified"]["decimated"]
    lines = ["- torque residual of the CAD priors over the identified model's, on the run not fitted (10x decimated), "
             "joints 1-6: " + " / ".join(f"{r:.2f}" for r in ratio)]
    loop = summary.get("closed_loop")
    if loop:
        lines.append("- closed-loop following error from the reference alone, rms(predicted - measured) / rms(measured): "
                     + " / ".join(f"{r:.2f}" for r in loop["following_error_ratio"]))
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--artefacts", type=Path, default=ROOT / "artefacts" / "real_arm")
    parser.add_argument("--readme", type=Path, default=None, help="quote the numbers in this file's real-arm block")
    parser.add_argument("--front", type=Path, default=None, help="quote two lines in this file's real-arm-front block")
    args = parser.parse_args()
    try:
        summary = collect(args.artefacts)
        text = markdown(summary)
        for name, content in (("summary.json", json.dumps(summary, indent=2)), ("summary.md", text)):
            with atomic_write(args.artefacts / name) as temporary:
                temporary.write_text(content, encoding="utf-8")
        if args.readme is not None:
            quote_in_readme(args.readme, text, begin=README_BEGIN, end=README_END)
        if args.front is not None:
            quote_in_readme(args.front, front_markdown(summary), begin=FRONT_BEGIN, end=FRONT_END)
    except Rx90Error as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    print(text)


if __name__ == "__main__":
    main()
