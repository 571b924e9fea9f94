"""Stage ``rx90 report RUN_DIR``: one self-contained HTML page of a run's results.

Reads every JSON summary under ``RUN_DIR`` (the ``*.summary.json`` and ``*.json`` artefacts that
``fit-friction``, ``identify``, ``validate``, ``fit-flexibility``, ``simulate``, ``diagnose``,
``sweep`` and ``config check`` write; ``*.truth.json``, the virtual robot's hidden truth, is never
shown), recognises each by its ``rx90.schema`` provenance (or its name), and writes one HTML page:

* the stages found and those absent (a missing stage is said, never an error);
* the table of seam verdicts (``simulate``: every run, its peak lateral/vertical path error against
  the tolerance, emergency stops, predicted versus measured where compared; thesis 5.4-5.5);
* the identification quality (rank, condition number, residual per joint of identification and
  validation, physically realisable links, payload estimate against its prior; thesis 4.4);
* the friction fits, the joint flexibility, the diagnosis (named effects, residual before/after);
* the sweep (highest feasible speed per seam and placement, best placement, unreachable and
  failed tasks) with its maps;
* under each stage every figure its summary names, and the other PNGs of its folder that no
  summary names, inline as base64 PNG (the page needs no other file), and all of its summary
  values in a collapsible table.

Writes ``report.html`` atomically (:func:`rx90.artefacts.atomic_write`); nothing else.
"""

from __future__ import annotations

import base64
import html
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rx90 import __version__
from rx90.artefacts import atomic_write, load_json, load_table, read_provenance
from rx90.errors import ArtefactError, Rx90Error
from rx90.schemas import DIAGNOSIS, FLEXIBILITY, FRICTION, PARAMS, TRACKING, SIMULATION, SWEEP, TRUTH, VALIDATION

#: Report sections in page order: stage key, title, the schemas that belong to it.
STAGES = (
    ("config", "Configs", ()),
    ("fit-friction", "Joint friction (rx90 fit-friction, thesis 3.6)", (FRICTION.name,)),
    ("identify", "Identification (rx90 identify, thesis 4.4)", (PARAMS.name,)),
    ("validate", "Validation on another trajectory (rx90 validate)", (VALIDATION.name,)),
    ("fit-flexibility", "Joint flexibility (rx90 fit-flexibility)", (FLEXIBILITY.name,)),
    ("fit-tracking", "Pre-sliding stiffness from the tracking error (rx90 fit-tracking)", (TRACKING.name,)),
    ("simulate", "Seam simulation (rx90 simulate, thesis 5.4-5.5)", (SIMULATION.name,)),
    ("diagnose", "Diagnosis (rx90 diagnose)", (DIAGNOSIS.name,)),
    ("sweep", "Cell planning (rx90 sweep)", (SWEEP.name,)),
)
_BY_SCHEMA = {schema: key for key, _, schemas in STAGES for schema in schemas}
_TITLES = {key: title for key, title, _ in STAGES}
MAX_FLAT_ROWS = 400


@dataclass
class Document:
    """One JSON summary found in the run: its file, stage, contents (provenance keys removed)."""

    path: Path
    stage: str
    data: Any
    command: str = ""


@dataclass
class ReportResult:
    path: Path
    summary: dict
    documents: list[Document] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# Finding the run's summaries
# --------------------------------------------------------------------------------------------


def _stage_of(path: Path) -> tuple[str | None, str]:
    """(stage key or None, producing command) of a JSON file, from its provenance or its name."""
    if path.name.endswith(".config-check.json"):
        return "config", "rx90 config check"
    try:
        provenance = read_provenance(path)
    except (ArtefactError, ValueError):
        return None, ""
    name = provenance.schema.split("/")[0]
    return _BY_SCHEMA.get(name), provenance.command


#: A benchmark study's results file (:func:`write_study`): its folder holds the study's own runs.
STUDY_FILE = "study.json"
#: The Markdown summary a report writes beside its page (:func:`run_report`): its folder is one run.
SUMMARY_MD = "summary.md"


def find_documents(run_dir: Path) -> tuple[list[Document], list[dict]]:
    """Every stage summary under ``run_dir`` (sorted by path) and the JSON files that could not be read.

    A folder holding a study's results (:data:`STUDY_FILE`, e.g. ``make diagnosis-study``'s 20 seeded
    runs or the seam-ceiling study's frictionless re-welds) is left out: its stages are the study's
    what-ifs, not the run's, and would otherwise enter the run's summary and README block. So is a
    subfolder with a report of its own (its :data:`SUMMARY_MD`, e.g. ``make real-arm``'s
    ``artefacts/real_arm``): another run, on another robot."""
    documents, unreadable = [], []
    studies = [path.parent for path in run_dir.rglob(STUDY_FILE) if path.is_file()]
    studies += [path.parent for path in run_dir.rglob(SUMMARY_MD) if path.is_file() and path.parent != run_dir]
    for path in sorted(run_dir.rglob("*.json")):
        if path.name.endswith((".truth.json", ".rx90.json")) or not path.is_file():
            continue
        if any(folder in path.parents for folder in studies):
            continue
        try:
            data = load_json(path)
        except Rx90Error as exc:  # truncated or corrupt: said on the page, the rest still shown
            unreadable.append({"file": str(path.relative_to(run_dir)), "reason": exc.message})
            continue
        stage, command = _stage_of(path)
        if stage is not None:
            documents.append(Document(path, stage, data, command))
    return documents, unreadable


# --------------------------------------------------------------------------------------------
# HTML pieces
# --------------------------------------------------------------------------------------------


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _number(value: Any, digits: int = 4) -> str:
    """A number for a table cell: 4 significant digits, '-' for None/NaN."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            return "–"
        return f"{value:.{digits}g}" if isinstance(value, float) else str(value)
    return _e(value)


def _table(header: list[str], rows: list[list[str]], table_id: str | None = None, caption: str | None = None) -> str:
    """An HTML table; cells are already escaped or formatted HTML."""
    ident = f' id="{_e(table_id)}"' if table_id else ""
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    cap = f"<caption>{_e(caption)}</caption>" if caption else ""
    return f'<div class="scroll"><table{ident}>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'


def _figure_paths(data: Any) -> list[str]:
    """The figures a summary names (``figures`` lists and ``figure`` entries, at any depth)."""
    found: list[str] = []

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key in ("figures", "figure"):
                    for item in value if isinstance(value, list) else [value]:
                        if isinstance(item, str) and item.lower().endswith(".png") and item not in found:
                            found.append(item)
                else:
                    walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(data)
    return found


def _resolve_figure(name: str, document: Path, run_dir: Path) -> Path | None:
    """A figure the summary names, within the run folder: beside its summary, under the run, or as recorded.

    A recorded path outside ``run_dir`` (another copy of the run) is not used: the page shows this run.
    """
    recorded = Path(name)
    root = run_dir.resolve()
    for candidate in (document.parent / recorded.name, run_dir / recorded, recorded):
        if candidate.is_file() and candidate.resolve().is_relative_to(root):
            return candidate
    return None


def _png_is_valid(data: bytes) -> bool:
    return data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 64


def _embed(path: Path, run_dir: Path) -> str:
    encoded = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{_e(path.name)}" src="data:image/png;base64,{encoded}">'
            f"<figcaption>{_e(path.resolve().relative_to(run_dir.resolve()))}</figcaption></figure>")


def _named_figures(document: Document, run_dir: Path) -> list[tuple[str, Path | None]]:
    """(name as recorded, file or None when missing or not a PNG) of every figure the summary names."""
    out = []
    for name in _figure_paths(document.data):
        path = _resolve_figure(name, document.path, run_dir)
        out.append((name, path if path is not None and _png_is_valid(path.read_bytes()) else None))
    return out


def _figures_html(document: Document, run_dir: Path, state: dict) -> str:
    """The figures the summary names, then (first summary of a folder only) the folder's PNGs no summary names."""
    parts = []
    for name, path in _named_figures(document, run_dir):
        if path is None:
            state["missing"].append(name)
            parts.append(f'<p class="missing">figure {_e(Path(name).name)}: not found or not a PNG file</p>')
        elif str(path.resolve()) not in state["embedded"]:
            state["embedded"].add(str(path.resolve()))
            parts.append(_embed(path, run_dir))
    folder = document.path.parent.resolve()
    if folder not in state["folders"]:
        state["folders"].add(folder)
        for path in sorted(folder.glob("*.png")):
            if str(path.resolve()) not in state["claimed"] and _png_is_valid(path.read_bytes()):
                state["embedded"].add(str(path.resolve()))
                parts.append(_embed(path, run_dir))
    return "".join(parts)


def _flatten(data: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """Scalars and short lists of a summary as (key path, value) rows, long lists summarised."""
    rows: list[tuple[str, Any]] = []
    if isinstance(data, dict):
        for key, value in data.items():
            rows += _flatten(value, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(data, list):
        if all(not isinstance(v, (dict, list)) for v in data):
            rows.append((prefix, ", ".join(_number(v) for v in data) if len(data) <= 12 else f"list of {len(data)} values"))
        elif len(data) <= 12:
            for k, value in enumerate(data):
                rows += _flatten(value, f"{prefix}[{k}]")
        else:
            rows.append((prefix, f"list of {len(data)} entries"))
    else:
        rows.append((prefix, _number(data)))
    return rows


def _details(document: Document, run_dir: Path) -> str:
    rows = _flatten(document.data)
    more = ""
    if len(rows) > MAX_FLAT_ROWS:
        more = f"<p>… and {len(rows) - MAX_FLAT_ROWS} more values in the file</p>"
        rows = rows[:MAX_FLAT_ROWS]
    table = _table(["key", "value"], [[_e(k), v] for k, v in rows])
    return (f"<details><summary>all values of {_e(document.path.relative_to(run_dir))}"
            f"{' (' + _e(document.command) + ')' if document.command else ''}</summary>{table}{more}</details>")


# --------------------------------------------------------------------------------------------
# Stage sections
# --------------------------------------------------------------------------------------------


def _verdict_html(run: dict) -> str:
    if run.get("emergency_stop"):
        return f'<span class="bad">emergency stop (joint {_e(run["emergency_stop"].get("joint"))})</span>'
    if run.get("within_tolerance"):
        return '<span class="good">within tolerance</span>'
    return '<span class="bad">out of tolerance</span>'


def seam_runs(doc: Document) -> list[dict]:
    """The seam runs of a simulation/1 summary (``rx90 simulate``); none for the other summaries of
    that schema (``rx90 max-speed`` counts its runs in a mapping)."""
    runs = doc.data.get("runs") if isinstance(doc.data, dict) else None
    return [run for run in runs if isinstance(run, dict)] if isinstance(runs, list) else []


def seam_verdicts(documents: list[Document], run_dir: Path) -> str:
    """The table of seam verdicts: every run of every ``simulate`` summary."""
    rows = []
    for doc in documents:
        for run in seam_runs(doc):
            tol = run.get("tolerance_mm") or [None, None]
            comparison = run.get("comparison") or {}
            diff = comparison.get("max_abs_difference_mm")
            rows.append([
                _e(run.get("seam", "")), _number(run.get("speed_mm_s")), _number(run.get("radius_mm")),
                _e(run.get("method", "")) + (" (elastic)" if run.get("flexible") else ""),
                _verdict_html(run),
                _number(run.get("max_abs_error_y_mm")), _number(run.get("max_abs_error_z_mm")),
                f"±{_number(tol[0])} / ±{_number(tol[1])}", _number(run.get("length_out_of_tolerance_mm")),
                "–" if not diff else f"{_number(diff[0] * 1e3, 3)} / {_number(diff[1] * 1e3, 3)}",
                _e(run.get("model", "")), _e(doc.path.relative_to(run_dir)),
            ])
    if not rows:
        return '<p class="absent">No seam was simulated in this run (no simulation/1 summary): no verdicts.</p>'
    return _table(["seam", "speed [mm/s]", "radius [mm]", "method", "verdict", "peak |y| [mm]", "peak |z| [mm]",
                   "tolerance y / z [mm]", "length out [mm]", "predicted − measured max y / z [µm]", "model", "file"],
                  rows, table_id="seam-verdicts")


def seam_answer(documents: list[Document], run_dir: Path, state: dict) -> str:
    """The page's first word: each seam run's verdict against its tolerance, its peaks and how far the
    prediction was from the measured run, then each simulation's path-error figures."""
    rows, figures = [], []
    for doc in documents:
        runs = seam_runs(doc)
        for run in runs:
            diff = (run.get("comparison") or {}).get("max_abs_difference_mm")
            rows.append([_e(run.get("seam", "")), _number(run.get("speed_mm_s")),
                         _e(doc.path.parent.name) + (" (elastic)" if run.get("flexible") else ""), _verdict_html(run),
                         _number(run.get("max_abs_error_y_mm")), _number(run.get("max_abs_error_z_mm")),
                         "–" if not diff else f"{_number(diff[0] * 1e3, 3)} / {_number(diff[1] * 1e3, 3)}"])
        for name, path in _named_figures(doc, run_dir) if runs else []:
            if path is not None and "path_error" in Path(name).name and str(path.resolve()) not in state["embedded"]:
                state["embedded"].add(str(path.resolve()))
                figures.append(_embed(path, run_dir))
    if not rows:
        return '<p class="absent">No seam was simulated in this run (no simulation/1 summary): no verdicts.</p>'
    return _table(["seam", "speed [mm/s]", "model", "verdict", "peak |y| [mm]", "peak |z| [mm]",
                   "predicted − measured y / z [µm]"], rows, table_id="seam-answer") + "".join(figures)


def _identify_section(doc: Document) -> str:
    d = doc.data
    parts = []
    payload, prior = d.get("payload_mass_kg"), d.get("payload_mass_prior_kg")
    payload_text = "–" if payload is None else f"{payload:.4g} kg" + (
        f" (prior {prior:.4g} kg, {100 * (payload - prior) / prior:+.2f} %)" if prior else "")
    realisable = d.get("realisable_links", [])
    parts.append(_table(["rank", "singular values kept", "parameters", "condition number", "scaled residual std",
                         "payload estimate", "physically realisable links"],
                        [[_number(d.get("rank")), _number(d.get("n_singular")), _number(d.get("n_parameters")),
                          _number(d.get("condition_number")), _number(d.get("residual_std_scaled")), _e(payload_text),
                          _e(f"{len(realisable)} of 6: {', '.join(map(str, realisable)) or 'none'}")]],
                        table_id="identification-quality"))
    for link, reason in (d.get("not_realisable") or {}).items():
        parts.append(f'<p class="bad">link {_e(link)} not physically realisable: {_e(reason)}</p>')
    return "".join(parts)


def joint_residuals(identify: list[Document], validate: list[Document]) -> str:
    """Residual per joint: identification and validation, rms [N·m] and relative to the measured rms."""
    columns, series = [], []
    # identify's "joints" are through its parallel filter, validate's at the raw rate ("joints_filtered" beside)
    keys = {"identification": (("joints", "filtered"), ("joints_raw", "raw")),
            "validation": (("joints_filtered", "filtered"), ("joints", "raw"))}
    for label, docs in (("identification", identify), ("validation", validate)):
        for doc in docs:
            for key, kind in keys[label]:
                joints = doc.data.get(key) if isinstance(doc.data, dict) else None
                if joints:
                    columns.append(f"{label}, {kind} ({doc.path.parent.name})")
                    series.append({int(j["joint"]): j for j in joints})
    if not series:
        return ""
    rows = []
    for joint in range(1, 7):
        row = [str(joint)]
        for s in series:
            j = s.get(joint, {})
            row += [_number(j.get("rms_residual")), _number(None if j.get("relative_rms") is None else 100 * j["relative_rms"], 3)]
        rows.append(row)
    header = ["joint"] + [h for c in columns for h in (f"{c}: rms [N·m]", f"{c}: relative [%]")]
    return _table(header, rows, table_id="joint-residuals", caption="Torque residual per joint")


def verdict_table(doc: Document) -> str:
    """rx90 validate --verdict: pass/fail per joint with the reasons (empty without a verdict)."""
    v = doc.data.get("verdict") if isinstance(doc.data, dict) else None
    if not isinstance(v, dict) or not v.get("joints"):
        return ""
    th = v.get("thresholds", {})
    rows = [[str(r["joint"]), "pass" if r["pass"] else "fail", _number(r.get("noise_ratio")), _number(r.get("block_mean_z")),
             _number(r.get("trend_z")), _e("; ".join(r.get("reasons", [])))] for r in v["joints"]]
    caption = (f"Verdict on {doc.path.parent.name}: {'pass' if v.get('pass') else 'fail'} (residual ≤ {th.get('noise_ratio_max')} x noise, "
               f"time-block means and trend within {th.get('bias_z_max')} standard errors, no parameter at a bound)")
    return _table(["joint", "verdict", "residual / noise", "worst block mean [std. errors]", "trend [std. errors]", "reasons"], rows,
                  table_id="validation-verdict", caption=caption)


def _friction_section(doc: Document) -> str:
    models = doc.data.get("models") if isinstance(doc.data, dict) else None
    if not models:
        return ""
    rows = [[_e(k), _e(m.get("kind", "")), _number(m.get("T_aBL")), _number(m.get("qd_s")), _number(m.get("delta_a")),
             _number(m.get("c_v", m.get("T_vl"))), _number(m.get("rms_log_error")), _number(m.get("classic_rms_log_error"))]
            for k, m in models.items()]
    return _table(["model", "kind", "T_aBL [N·m]", "qd_s [rad/s]", "delta_a", "c_v or T_vl", "rms log error",
                   "classic model rms log error"], rows, caption="Friction models (thesis 3.48, 3.50)")


def _flexibility_section(doc: Document) -> str:
    d = doc.data
    if not isinstance(d, dict) or "stiffness_Nm_per_rad" not in d:
        return ""
    zeta = _damping_ratios(d)
    rows = [[str(j + 1), _number(k), _number((d.get("damping_Nm_s_per_rad") or [None] * 6)[j]), _number(zeta[j])]
            for j, k in enumerate(d["stiffness_Nm_per_rad"])]
    note = (f"<p>elastic joints {_e(d.get('joints'))} of the candidates {_e(d.get('candidates'))}; fitted lowest mode at the "
            f"candle {_number(d.get('frequency_hz_candle'))} Hz; "
            f"{'rigid within the band' if d.get('rigid_within_band') else 'a transmission mode within the band'} "
            f"{_e(d.get('band_hz'))} Hz</p>")
    return note + _table(["joint", "stiffness [N·m/rad]", "damping [N·m·s/rad]", "damping ratio"], rows) + _static_table(d)


def _static_table(d: dict) -> str:
    """flexibility/1's static load test beside the tap fit (empty without one)."""
    st = d.get("static")
    if not isinstance(st, dict) or "stiffness_Nm_per_rad" not in st:
        return ""
    rows = []
    for j, k in enumerate(st["stiffness_Nm_per_rad"]):
        std = (st.get("stiffness_std_Nm_per_rad") or [None] * 6)[j]
        shown = f"{_number(k)} ± {_number(std)}" if k is not None else f"rigid (≥ {_number(st['stiffness_lower_bound_Nm_per_rad'][j])})"
        rows.append([str(j + 1), shown, _number((st.get("static_over_tap") or [None] * 6)[j])])
    note = (f"<p>static load test: {_e(st.get('loads'))} loads, rms residual {_number(1e6 * st['residual_rms_m'])} µm; the wrist "
            f"(5, 6) {'in the model' if st.get('wrist_in_model') else 'not in the model: ' + _e(st.get('wrist_reason'))}</p>")
    return note + _table(["joint", "static stiffness [N·m/rad] (± std)", "static / tap"], rows)


def _damping_ratios(d: dict) -> list:
    """flexibility/1's damping ratios per joint (a list; older files: one number for every elastic joint)."""
    zeta = d.get("damping_ratio")
    if isinstance(zeta, list):
        return zeta
    return [float(zeta) if k > 0 and zeta is not None else float("nan") for k in d["stiffness_Nm_per_rad"]]


def _diagnose_section(doc: Document) -> str:
    d = doc.data
    if not isinstance(d, dict):
        return ""
    parts = [f'<p class="conclusion">{_e(d.get("conclusion", ""))}</p>']
    rows = [[_e(e.get("name", "")), _e(", ".join(map(str, e.get("joints", [])))),
             "<br>".join(f"{_e(t.get('term'))}: {_number(t.get('magnitude'))} ± {_number(t.get('std'), 2)} {_e(t.get('unit', ''))}"
                         for t in e.get("terms", []))] for e in d.get("effects", [])]
    if rows:
        parts.append(_table(["effect", "joints", "terms"], rows, table_id="diagnosis-effects"))
    before, after = d.get("residual_rms_before"), d.get("residual_rms_after")
    if before and after:
        noise = d.get("noise_floor") or [None] * len(before)
        parts.append(_table(["joint", "residual rms before [N·m]", "after [N·m]", "noise floor [N·m]"],
                            [[str(j + 1), _number(b), _number(a), _number(n)] for j, (b, a, n) in enumerate(zip(before, after, noise))]))
    for u in d.get("unexplained", []):
        parts.append(f"<p>joint {_e(u.get('joint'))}: unexplained: {_e(u.get('note', 'structured residual'))}, "
                     f"rms {_number(u.get('rms'))} N·m "
                     f"(noise {_number(u.get('noise'))})</p>")
    return "".join(parts)


def _sweep_section(doc: Document) -> str:
    d = doc.data
    if not isinstance(d, dict) or "highest_feasible" not in d:
        return ""
    placements = [p["name"] for p in d.get("placements", [])]
    cells = {(h["seam"], h["placement"]): h for h in d["highest_feasible"]}

    def cell(seam: str, placement: str) -> str:
        h = cells.get((seam, placement))
        if h is None:
            return "–"
        if not h.get("reachable"):
            return '<span class="bad">unreachable</span>'
        v = h.get("highest_feasible_mm_s")
        return _number(v) if v else '<span class="bad">none</span>'

    rows = [[_e(seam)] + [cell(seam, p) for p in placements] for seam in d.get("seams", [])]
    part = d.get("best_placement", {}).get("part_speed_per_placement_mm_s", {})
    rows.append(["<b>whole part (slowest seam)</b>"] + [_number(part.get(p) or None) for p in placements])
    best = d.get("best_placement", {})
    counts = d.get("counts", {})
    parts = [f"<p>{_e(d.get('rows'))} runs: {_e(counts.get('ok', 0))} simulated, {_e(counts.get('unreachable', 0))} unreachable, "
             f"{_e(counts.get('failed', 0))} failed; speeds {_e(', '.join(f'{v:g}' for v in d.get('speeds_mm_s', [])))} mm/s; "
             f"cell {_e(d.get('cell'))}; model: {_e(d.get('model'))}; {_e(d.get('executor'))}</p>",
             _table(["seam"] + placements, rows, table_id="sweep-highest-speed", caption="Highest feasible speed [mm/s]")]
    if best.get("speed_mm_s"):
        parts.append(f'<p class="conclusion">Best placement: <b>{_e(best.get("placement"))}</b>, every seam within tolerance up to '
                     f'{_number(best.get("speed_mm_s"))} mm/s (slowest seam {_e(best.get("bottleneck_seam"))}).</p>')
    else:
        parts.append('<p class="conclusion bad">No placement welds every seam within tolerance at any swept speed; '
                     f'the most seams at <b>{_e(best.get("placement"))}</b>: {_e(best.get("feasible_seams"))} of '
                     f'{len(d.get("seams", []))} (not: {_e(", ".join(best.get("infeasible_seams", [])))}).</p>')
    for u in d.get("unreachable", []):
        parts.append(f"<p>unreachable: seam {_e(u['seam'])} at {_e(u['placement'])} "
                     f"({_e(', '.join(f'{v:g}' for v in u['speeds_mm_s']))} mm/s): {_e(u['reason'])}</p>")
    for f in d.get("failed_tasks", []):
        parts.append(f'<p class="bad">failed: {_e(f["task"])}: {_e(f["reason"])}</p>')
    return "".join(parts)


def _config_section(doc: Document) -> str:
    d = doc.data
    if not isinstance(d, dict):
        return ""
    keys = [k for k in ("name", "kind", "kinematics", "payload_kg", "friction", "spring", "parameter_count") if k in d]
    return _table(keys, [[_number(d[k]) for k in keys]])


_SECTIONS = {"fit-friction": _friction_section, "fit-flexibility": _flexibility_section,
             "diagnose": _diagnose_section, "sweep": _sweep_section, "config": _config_section}

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
.scroll { max-width: 100%; overflow-x: auto; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; } caption { text-align: left; font-weight: bold; padding: 4px 0; }
figure { margin: 1em 0; } img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.8em; color: #666; }
.good { color: #176117; font-weight: bold; } .bad { color: #a11; font-weight: bold; }
.absent, .missing { color: #8a6d00; } .conclusion { font-size: 1.05em; }
details { margin: 0.6em 0; } summary { cursor: pointer; color: #345; }
"""


def render(run_dir: Path, documents: list[Document], unreadable: list[dict]) -> tuple[str, dict]:
    """The HTML page and its summary (stages found and absent, figures embedded and missing)."""
    by_stage: dict[str, list[Document]] = {key: [] for key, _, _ in STAGES}
    for doc in documents:
        by_stage[doc.stage].append(doc)
    claimed = {str(path.resolve()) for doc in documents for _, path in _named_figures(doc, run_dir) if path is not None}
    state = {"embedded": set(), "missing": [], "claimed": claimed, "folders": set()}
    absent = [key for key, docs in by_stage.items() if not docs]
    overview = _table(["stage", "found"], [
        [_e(_TITLES[key]), ", ".join(_e(d.path.relative_to(run_dir)) for d in docs) if docs else '<span class="absent">absent</span>']
        for key, docs in by_stage.items()], table_id="stages")
    body = [f"<h1>rx90 run report: {_e(run_dir.resolve().name)}</h1>",
            "<h2 id=\"answer\">The answer: each seam within its tolerance?</h2>",
            seam_answer(by_stage["simulate"], run_dir, state)]
    for u in unreadable:
        body.append(f'<p class="bad">unreadable: {_e(u["file"])}: {_e(u["reason"])}</p>')
    body.append("<h2>Seam verdicts, every run</h2>" + seam_verdicts(by_stage["simulate"], run_dir))
    body.append("<h2>Identification quality</h2>")
    if by_stage["identify"] or by_stage["validate"]:
        body += [_identify_section(d) for d in by_stage["identify"]]
        body.append(joint_residuals(by_stage["identify"], by_stage["validate"]))
        body += [verdict_table(d) for d in by_stage["validate"]]
    else:
        body.append('<p class="absent">No identification in this run (no params/1 summary): the model is the config\'s priors.</p>')
    for key, title, _ in STAGES:
        docs = by_stage[key]
        body.append(f'<h2 id="stage-{_e(key)}">{_e(title)}</h2>')
        if not docs:
            body.append(f'<p class="absent">{_e(title)}: absent from this run.</p>')
            continue
        for doc in docs:
            section = _SECTIONS.get(key)
            body.append(f"<h3>{_e(doc.path.relative_to(run_dir))}</h3>")
            if section is not None:
                body.append(section(doc))
            body.append(_figures_html(doc, run_dir, state))
            body.append(_details(doc, run_dir))
    body += ["<h2 id=\"sources\">What this page was made from</h2>",
             f"<p>Run folder <code>{_e(run_dir)}</code>; rx90 {_e(__version__)}. Every stage summary found under it, "
             "recognised by its rx90.schema; figures inline.</p>", overview]
    if absent:
        body.append(f'<p class="absent">Absent from this run: {_e(", ".join(_TITLES[k] for k in absent))}.</p>')
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>rx90 report: {_e(run_dir.resolve().name)}</title><style>{_STYLE}</style></head>"
            f"<body>{''.join(body)}</body></html>\n")
    summary = {
        "stages": {key: [str(d.path.relative_to(run_dir)) for d in docs] for key, docs in by_stage.items() if docs},
        "absent": absent,
        "figures": len(state["embedded"]),
        "missing_figures": state["missing"],
        "unreadable": unreadable,
        "seam_runs": sum(len(seam_runs(d)) for d in by_stage["simulate"]),
    }
    return page, summary


# --------------------------------------------------------------------------------------------
# The run's numbers as Markdown (summary.md), and the README's quotation of them
# --------------------------------------------------------------------------------------------

README_BEGIN = "<!-- demo-summary:begin (written by `make demo` from artefacts/summary.md; do not edit) -->"
README_END = "<!-- demo-summary:end -->"
FRONT_BEGIN = "<!-- demo-verdict:begin (written by `make demo`; do not edit) -->"
FRONT_END = "<!-- demo-verdict:end -->"


def virtual_truth(doc: Document) -> dict | None:
    """The virtual robot's truth (its truth/1 sidecar) of the first measurement a stage read, or None for
    data from anywhere else. For scoring a demo on the virtual robot only: the report is the one command that
    reads it, and only to print it beside the estimate; no estimating stage reads it."""
    try:
        inputs = read_provenance(doc.path).inputs
    except (ArtefactError, ValueError):
        return None
    for name in inputs:
        source = Path(name)
        truth = source.with_name(source.stem + ".truth.json")
        if source.suffix == ".parquet" and truth.is_file():
            try:
                return load_json(truth, TRUTH.id)
            except Rx90Error:
                return None
    return None


def _truth_payload(truth: dict | None) -> str:
    head = (truth or {}).get("payload") or (truth or {}).get("this_robot", {}).get("head")  # effects applied first
    return f", virtual robot's truth {head['mass']:.2f} kg" if isinstance(head, dict) and "mass" in head else ""


def _truth_parameters(d: dict, truth: dict | None) -> str:
    """The identified spring and rotor inertias against the virtual robot's truth (parameters the data
    sees one by one; link parameters are seen only in base combinations)."""
    if not truth or not isinstance(truth.get("parameters"), dict) or not d.get("params"):
        return ""
    try:
        table, _ = load_table(d["params"], PARAMS.id, required_columns=["name", "value"])
    except Rx90Error:
        return ""
    value = dict(zip(table["name"], table["value"].astype(float)))
    true = truth["parameters"]
    parts = []
    if "k_c" in value and "k_c" in true:
        parts.append(f"spring stiffness {value['k_c']:.5g} N/m (truth {true['k_c']:.5g})")
    rotors = [abs(value[n] / true[n] - 1.0) for n in (f"Jm{j}" for j in range(2, 7)) if n in value and true.get(n)]
    if rotors:
        parts.append(f"rotor inertias Jm2-Jm6 within {100 * max(rotors):.1f} % of the truth")
    return "; " + ", ".join(parts) if parts else ""


def _truth_flexibility(truth: dict | None, fitted: list | None = None) -> str:
    """The virtual robot's own stiffness on the joints its elasticity effect softened and on those the fit
    found elastic (every transmission of the plant is a spring), and its lowest mode."""
    truth = truth or {}
    details = (truth.get("effect_details") or {}).get("elasticity")
    details = details if isinstance(details, dict) else {}
    k = details.get("stiffness_Nm_per_rad") or (truth.get("this_robot") or {}).get("transmission_stiffness_Nm_per_rad") or []
    joints = sorted(set(details.get("joints") or []) | {j + 1 for j, v in enumerate(fitted or []) if v and v > 0})
    text = ", ".join(f"k{j} {k[j - 1]:.4g}" for j in joints if 0 < j <= len(k))
    if not text:
        return ""
    mode = details.get("lowest_locked_rotor_hz")
    return (f" (virtual robot's truth: {text} N·m/rad"
            + (", damping ratios " + " / ".join(f"{z:.3g}" for z in details["damping_ratios"])
               + f" on joints {', '.join(map(str, details.get('joints', [])))}" if details.get("damping_ratios") else "")
            + (f", lowest locked-rotor mode {mode:.2f} Hz" if mode is not None else "") + ")")


def _seam_model_comparison(simulate: list[Document]) -> list[str]:
    """Per seam, the identified model's and the priors' largest |predicted - measured| path error, and
    their ratio (the prior run is the simulate summary whose run has no params/1, in the folder ``priors``)."""
    peak: dict[tuple[str, str], float] = {}
    for doc in simulate:
        which = "priors" if doc.path.parent.name == "priors" else "identified"
        for run in seam_runs(doc):
            diff = (run.get("comparison") or {}).get("max_abs_difference_mm")
            if diff:
                peak[(str(run.get("seam")), which)] = 1e3 * max(diff)
    rows = []
    for seam in sorted({s for s, _ in peak}):
        a, b = peak.get((seam, "identified")), peak.get((seam, "priors"))
        if a is not None and b is not None:
            rows.append(f"{seam} {a:.1f} vs {b:.1f} µm" + (f" ({b / a:.1f}x)" if a > 0 else ""))
    return [f"- **Prediction against measurement** (largest |predicted - measured| path error, identified model vs "
            f"the config's priors, both with their elastic joints): {'; '.join(rows)}."] if rows else []


def _friction_measured(d: dict) -> str:
    """How identify took the friction magnitudes: with the Stribeck fit's as measured values, and how far it moved them."""
    far = d.get("friction_farthest")
    if not far:
        return ", friction magnitudes from the torques alone" if d.get("friction_magnitudes") == "free" else ""
    return (f", {len(d['friction_measured'])} friction magnitudes combined with the Stribeck fit's, the farthest "
            f"{far['name']} {far['shift_std']:+.1f} σ")


def _pct(rows) -> str:
    return " / ".join(f"{100 * r['relative_rms']:.2f}" for r in rows)


def summary_markdown(documents: list[Document]) -> str:
    """The headline numbers of a run as Markdown: identification, validation, flexibility, seams,
    LTV check, diagnosis, max-speed and sweep, each from its stage's summary (nothing typed by hand)."""
    by_stage: dict[str, list[Document]] = {}
    for doc in documents:
        by_stage.setdefault(doc.stage, []).append(doc)
    lines = []
    for doc in by_stage.get("identify", []):
        d = doc.data
        if not isinstance(d, dict) or "joints" not in d:
            continue
        lines.append(f"- **Identification** ({d.get('method', 'svd')}, {d.get('presliding')} friction at reversals"
                     + (f" x{d['presliding_stiffness_factor']:g}" if d.get("presliding") == "lugre" else "")
                     + f", {d.get('n_singular')} of {d.get('rank')} singular values by {d.get('rank_selection', 'the 10 s rule')}"
                     + _friction_measured(d) + "): "
                     f"relative rms residual per joint {_pct(d['joints'])} % filtered"
                     + (f", {_pct(d['joints_raw'])} % raw" if d.get("joints_raw") else "")
                     + (f"; payload {d['payload_mass_kg']:.2f} kg (prior {d['payload_mass_prior_kg']:.2f} kg"
                        f"{_truth_payload(virtual_truth(doc))}"
                        + ("" if d.get("payload_mass_identifiable", True) else "; m6 not identifiable in one experiment")
                        + ")" if d.get("payload_mass_kg") is not None else "")
                     + _truth_parameters(d, virtual_truth(doc))
                     + f"; realisable links {d.get('realisable_links')}.")
    for doc in by_stage.get("validate", []):
        d = doc.data
        if isinstance(d, dict) and "joints" in d:
            lines.append(f"- **Validation** on another trajectory: {_pct(d['joints'])} % raw"
                         + (f", {_pct(d['joints_filtered'])} % filtered" if d.get("joints_filtered") else "") + ".")
    for doc in by_stage.get("fit-flexibility", []):
        d = doc.data
        if isinstance(d, dict) and "stiffness_Nm_per_rad" in d:
            zeta = _damping_ratios(d)
            prior = set(d.get("damping_ratio_prior_joints") or [])
            k = [f"k{j + 1} {v:.4g} (ζ {zeta[j]:.3g}{' prior' if j + 1 in prior else ''})"
                 for j, v in enumerate(d["stiffness_Nm_per_rad"]) if v > 0]
            loop = {"fitted cabinet": " (the tap through the fitted closed loop)",
                    "config cabinet": " (first pass, the tap through the config's cabinet)"}.get(d.get("closed_loop"), "")
            lines.append(f"- **Joint flexibility**{loop}: {', '.join(k) or 'rigid within the band'} N·m/rad, "
                         f"candle mode {d.get('frequency_hz_candle', float('nan')):.2f} Hz"
                         f"{_truth_flexibility(virtual_truth(doc), d.get('stiffness_Nm_per_rad'))}.")
    for doc in by_stage.get("fit-tracking", []):
        d = doc.data
        if isinstance(d, dict) and "factors" in d:
            logs = [Path(str(p)).name for p in (d.get("data") or [])]
            change = "; ".join(f"{name}: " + ", ".join(f"j{j + 1} {b:.1f} -> {a:.1f}" for j, (b, a) in enumerate(zip(before, after))
                                                       if b is not None and a is not None)
                               for name, before, after in zip(logs, d.get("rms_mismatch_input_urad") or [],
                                                              d.get("rms_mismatch_fitted_urad") or []))
            gains = d.get("gains") or {}
            fields = gains.get("fields") or []
            cabinet = ", ".join(f"{k} {v}" for k, v in (d.get("controller") or {}).items() if k not in fields) \
                or "the config's"
            cabinet += "".join(f"; {f} x " + ", ".join(f"{x:.3f}" for x in (gains.get("factors_on_config") or {}).get(f, []))
                               + " on the config's per joint" for f in fields)
            laws = d.get("presliding_laws") or {}
            law = (f"; pre-sliding {d.get('presliding_law')} (tracking cost "
                   + ", ".join(f"{k} {v.get('cost', float('nan')):.2f}" for k, v in laws.items()) + ")") if len(laws) > 1 else ""
            lines.append(f"- **Closed loop fitted on the tracking error** ({', '.join(logs)}): cabinet {cabinet}{law}; c0 x "
                         + ", ".join(f"{k} {f:.2f}" for k, f in zip(d.get("models", []), d["factors"]))
                         + f" ({d.get('choice')}) on the identified model's; rms tracking mismatch after starts, stops "
                           f"and reversals, identified -> fitted [µrad]: {change}.")
    seam_rows = []
    for doc in by_stage.get("simulate", []):
        for run in seam_runs(doc):
            comparison = run.get("comparison") or {}
            check = run.get("check") or {}
            seam_rows.append("| {seam} ({run}) | {speed:.0f} | {y:.4f} | {z:.4f} | {verdict} | {cmp} | {chk} |".format(
                seam=run.get("seam"), run=doc.path.parent.name + (", elastic joints" if run.get("flexible") else ""),
                speed=run.get("speed_mm_s", float("nan")), y=run.get("max_abs_error_y_mm", float("nan")),
                z=run.get("max_abs_error_z_mm", float("nan")),
                verdict="within" if run.get("within_tolerance") else "out", chk=(
                    f"{check['path_error_difference_max_um']:.3f} µm" if "path_error_difference_max_um" in check else ""),
                cmp=_comparison_text(comparison)))
    for doc in by_stage.get("simulate", []):
        d = doc.data
        if isinstance(d, dict) and "max_speed_mm_s" in d:
            lines.append(f"- **Max speed** of {d.get('seam')}: {d.get('verdict')}.")
    lines += _seam_model_comparison(by_stage.get("simulate", []))
    if seam_rows:
        lines += ["", "| seam | speed [mm/s] | peak lateral [mm] | peak vertical [mm] | ±tolerance | predicted - measured | LTV - nonlinear |",
                  "|---|---|---|---|---|---|---|", *seam_rows, ""]
    for doc in by_stage.get("diagnose", []):
        d = doc.data
        if isinstance(d, dict) and "conclusion" in d:
            before, after = d.get("residual_rms_before"), d.get("residual_rms_after")
            shrink = (", residual rms per joint " + " / ".join(f"{b:.3g}" for b in before) + " -> "
                      + " / ".join(f"{a:.3g}" for a in after) + " N·m") if before and after else ""
            lines.append(f"- **Diagnosis**: {d['conclusion']}{shrink}.")
    for doc in by_stage.get("sweep", []):
        d = doc.data
        if isinstance(d, dict) and isinstance(d.get("best_placement"), dict):
            b = d["best_placement"]
            speed = "no speed at which every seam passes" if b.get("speed_mm_s") is None else f"every seam up to {b['speed_mm_s']:.0f} mm/s"
            lines.append(f"- **Sweep** ({len(d.get('seams', []))} seams x {len(d.get('speeds_mm_s', []))} speeds x "
                         f"{len(d.get('placements', []))} placements, {d.get('rows')} runs, {d.get('counts')}): best placement "
                         f"{b.get('placement')} ({speed}; {b.get('feasible_seams')} seams feasible"
                         + (f", not: {', '.join(b['infeasible_seams'])}" if b.get("infeasible_seams") else "") + ").")
            lines += _sweep_table(d)
    return "\n".join(lines).strip() + "\n"


def verdict_markdown(documents: list[Document]) -> str:
    """The answer, one line per seam: the identified model's predicted peak path error (elastic joints),
    against the ±tolerance, and how far the prediction was from the measured run (the front page's
    example verdicts, ``rx90 report --front``)."""
    lines = []
    for doc in documents:
        if doc.stage != "simulate" or doc.path.parent.name != "simulate":
            continue
        for run in seam_runs(doc):
            if not run.get("flexible") or "max_abs_error_y_mm" not in run:
                continue
            comparison = _comparison_text(run.get("comparison") or {})
            lines.append(f"- **{run.get('seam')}** at {run.get('speed_mm_s', float('nan')):.0f} mm/s: peak path error "
                         f"{run['max_abs_error_y_mm']:.3f} mm lateral, {run.get('max_abs_error_z_mm', float('nan')):.3f} mm "
                         f"vertical: **{'within' if run.get('within_tolerance') else 'out of'}** ±0.1 mm"
                         + (f" (predicted - measured on the virtual robot: {comparison})" if comparison else ""))
    return "\n".join(sorted(lines)) + "\n" if lines else ""


def _sweep_table(d: dict) -> list[str]:
    """Highest feasible speed [mm/s] per seam (rows) and placement (columns) of a sweep summary."""
    pairs = [p for p in d.get("highest_feasible") or [] if isinstance(p, dict)]
    placements = [p["name"] for p in d.get("placements", []) if isinstance(p, dict)]
    if not pairs or not placements:
        return []
    cells = {(p["seam"], p["placement"]): ("unreachable" if not p.get("reachable", True) else
                                           "none" if not p.get("highest_feasible_mm_s") else f"{p['highest_feasible_mm_s']:.0f}")
             for p in pairs}
    out = ["", "| highest feasible speed [mm/s] | " + " | ".join(placements) + " |", "|---" * (len(placements) + 1) + "|"]
    for seam in d.get("seams", []):
        out.append(f"| {seam} | " + " | ".join(cells.get((seam, p), "") for p in placements) + " |")
    return out + [""]


def _comparison_text(comparison: dict) -> str:
    """Largest |predicted - measured| path error, lateral / vertical [µm] (rx90 simulate --compare)."""
    diff = comparison.get("max_abs_difference_mm")
    return " / ".join(f"{1e3 * v:.1f}" for v in diff) + " µm" if diff else ""


def quote_in_readme(readme: Path, markdown: str, *, begin: str = README_BEGIN, end: str = README_END) -> bool:
    """Replace the README's block between ``begin`` and ``end`` (default: the demo summary,
    ``README_BEGIN`` ... ``README_END``) with ``markdown``; True when the text changed. A README
    without the markers is refused."""
    text = readme.read_text(encoding="utf-8")
    if begin not in text or end not in text:
        raise Rx90Error(f"has no quotation block ({begin} ... {end})", file=readme, field="--readme")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    new = f"{head}{begin}\n{markdown}{end}{tail}"
    if new != text:
        with atomic_write(readme) as temporary:
            temporary.write_text(new, encoding="utf-8")
    return new != text



def write_study(out: Path, document: dict, markdown: str, *, readme: Path | None = None, begin: str, end: str) -> None:
    """A benchmark study's results: ``OUT/study.json`` (``document``) and ``OUT/study.md``
    (``markdown``), each written atomically (an interrupted run leaves the older file, not half of
    one); with ``readme``, ``markdown`` quoted in its block ``begin`` ... ``end`` (:func:`quote_in_readme`)."""
    for name, content in ((STUDY_FILE, json.dumps(document, indent=2)), ("study.md", markdown)):
        with atomic_write(Path(out) / name) as temporary:
            temporary.write_text(content, encoding="utf-8")
    if readme is not None:
        quote_in_readme(Path(readme), markdown, begin=begin, end=end)

def readme_quotation(readme: Path) -> str:
    """The README's demo-summary block as it stands."""
    text = readme.read_text(encoding="utf-8")
    return text.split(README_BEGIN, 1)[1].split(README_END, 1)[0].lstrip("\n")


def run_report(*, run_dir: Path, out: Path | None = None, readme: Path | None = None,
               front: Path | None = None) -> ReportResult:
    """Write the run's report page (default ``RUN_DIR/report.html``) and ``summary.md`` beside it, and
    with ``readme`` quote that summary in that file's demo-summary block, with ``front`` the seam
    verdicts (:func:`verdict_markdown`) in that file's demo-verdict block; return the summary."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise Rx90Error("not a folder of rx90 artefacts (it does not exist or is a file)", file=run_dir, field="RUN_DIR")
    out = Path(out) if out is not None else run_dir / "report.html"
    if out.suffix.lower() not in (".html", ".htm"):
        raise Rx90Error(f"the report is an HTML page; give a .html file, got {out.name!r}", file=out, field="--out")
    # every quotation target is checked before anything is written: a README or front page without its
    # block is refused with no page, no summary.md and no quotation half done
    for target, option, begin, end in ((readme, "--readme", README_BEGIN, README_END), (front, "--front", FRONT_BEGIN, FRONT_END)):
        if target is None:
            continue
        if not Path(target).is_file():
            raise Rx90Error("file not found" if not Path(target).exists() else "is not a file", file=target, field=option)
        text = Path(target).read_text(encoding="utf-8")
        if begin not in text or end not in text:
            raise Rx90Error(f"has no quotation block ({begin} ... {end}); add the two marker lines where the quotation goes",
                            file=target, field=option)
    documents, unreadable = find_documents(run_dir)
    if not documents:
        raise Rx90Error("holds no rx90 stage summary (*.summary.json, *.import.json, ...; unreadable: "
                        f"{len(unreadable)}): nothing to report; give the folder a stage wrote with --out (e.g. artefacts/)",
                        file=run_dir, field="RUN_DIR")
    if front is not None and not verdict_markdown(documents):
        raise Rx90Error("the run has no seam simulated by the identified model with elastic joints to quote",
                        file=run_dir, field="--front")
    page, summary = render(run_dir, documents, unreadable)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(out) as temporary:
            temporary.write_text(page, encoding="utf-8")
    except OSError as exc:
        raise Rx90Error(f"cannot write the report ({exc.strerror or exc})", file=out, field="--out") from None
    summary["report"] = str(out)
    summary["bytes"] = len(page.encode("utf-8"))
    markdown = summary_markdown(documents)
    summary_md = out.parent / SUMMARY_MD
    with atomic_write(summary_md) as temporary:
        temporary.write_text(markdown, encoding="utf-8")
    summary["summary_md"] = str(summary_md)
    if readme is not None:
        summary["readme_updated"] = quote_in_readme(Path(readme), markdown)
    if front is not None:
        summary["front_updated"] = quote_in_readme(Path(front), verdict_markdown(documents), begin=FRONT_BEGIN, end=FRONT_END)
    return ReportResult(out, summary, documents)

