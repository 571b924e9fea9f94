"""rx90 report: one self-contained HTML page of a run, checked in headless Chromium."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rx90.cli import app
from rx90.errors import Rx90Error
from rx90.pipeline.report import run_report
from rx90.pipeline.simulate import run_simulate
from rx90.pipeline.sweep import run_sweep

from conftest import RX90B
from test_sweep import _cell_file, _seam_files

runner = CliRunner()
#: Records in the page's body and title how many of its images decoded (naturalWidth > 0).
IMAGE_PROBE = ("<script>window.addEventListener('load', () => { const all = [...document.images];"
               " const ok = all.filter(i => i.complete && i.naturalWidth > 0).length;"
               " document.body.setAttribute('data-images', ok + '/' + all.length);"
               " document.title = 'images ' + ok + '/' + all.length; });</script>")


def chromium() -> str:
    """The headless browser, or a skip (a failure in CI, where it must be installed: apt-get install -y chromium)."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found
    if os.environ.get("CI"):
        pytest.fail("chromium is not installed (CI must run: apt-get install -y chromium)")
    pytest.skip("chromium is not installed (Debian: apt-get install -y chromium); the page was written but not rendered")


def render_in_chromium(page: Path, tmp_path: Path) -> str:
    """The DOM of ``page`` after load in headless Chromium, with :data:`IMAGE_PROBE` appended."""
    probe = tmp_path / "probed.html"
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", IMAGE_PROBE + "</body>"), encoding="utf-8")
    command = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
               "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def images_decoded(dom: str) -> tuple[int, int]:
    match = re.search(r'data-images="(\d+)/(\d+)"', dom)
    assert match, "the probe did not run: " + dom[:300]
    return int(match.group(1)), int(match.group(2))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run with a sweep and a simulated seam (the config priors), no identification or diagnosis."""
    folder = tmp_path_factory.mktemp("run")
    seams = _seam_files(folder)
    cell = _cell_file(folder, "kind: cell\nname: one\nplacements:\n  - {name: nominal}\n")
    run_sweep(seam_files=seams, speeds="60,200", cell_file=cell, robot_path=RX90B, out=folder / "sweep", serial=True)
    run_simulate(seam_path_file=seams[0], robot_path=RX90B, out=folder / "simulate")
    return folder


def test_report_page_renders_with_every_figure_and_the_verdict_table(run_dir, tmp_path):
    result = run_report(run_dir=run_dir)
    s = result.summary
    assert result.path == run_dir / "report.html" and sorted(s["stages"]) == ["simulate", "sweep"]
    assert "identify" in s["absent"] and "diagnose" in s["absent"] and s["missing_figures"] == []
    assert s["figures"] == 5  # the sweep's map and errors, the seam's path error, joints and torques
    text = result.path.read_text(encoding="utf-8")
    assert 'src="http' not in text and "<link" not in text  # self-contained
    assert "No identification in this run" in text and "Diagnosis (rx90 diagnose): absent from this run" in text
    # the page leads with the answer (each seam's verdict and its path-error figure), then the evidence,
    # and says what it was made from last (issue 31)
    answer = text.index('id="seam-answer"')
    assert answer < text.index("short_line_path_error") < text.index("Identification quality") < text.index('id="stages"')
    dom = render_in_chromium(result.path, tmp_path)
    assert images_decoded(dom) == (5, 5)
    table = re.search(r'<table id="seam-verdicts">.*?</table>', dom, re.S).group(0)
    assert "short_line" in table and "within tolerance" in table
    assert 'id="sweep-highest-speed"' in dom and "unreachable" in dom


def test_report_says_what_is_missing_or_broken(run_dir, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    for png in (copy / "simulate").glob("*_joints.png"):
        png.unlink()
    (copy / "sweep" / "sweep.summary.json").write_text('{"rx90.schema": "sweep/1", "rows": ')  # truncated
    result = run_report(run_dir=copy, out=tmp_path / "page.html")
    s = result.summary
    assert [Path(m).name for m in s["missing_figures"]] == ["short_line_joints.png"]
    assert s["unreadable"][0]["file"] == "sweep/sweep.summary.json" and "truncated" in s["unreadable"][0]["reason"]
    dom = render_in_chromium(result.path, tmp_path)
    assert images_decoded(dom) == (2, 2)  # the seam's path error and torques; a missing figure is a note, never a broken image
    assert "short_line_joints.png: not found" in dom and "Cell planning (rx90 sweep): absent" in dom


def test_report_of_an_empty_folder_and_bad_arguments(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["report", str(empty), "--json"])  # nothing to report: refused, nothing written (issue 34)
    assert result.exit_code == 2 and "RUN_DIR" in result.stderr and "no rx90 stage summary" in result.stderr, result.output
    assert list(empty.iterdir()) == []
    check = runner.invoke(app, ["config", "check", str(Path(__file__).resolve().parents[1] / "configs" / "robots" / "rx90b.yaml"),
                                  "--out", str(empty)])
    assert check.exit_code == 0, check.output
    result = runner.invoke(app, ["report", str(empty), "--json"])
    assert result.exit_code == 0, result.output
    assert '"absent"' in result.stdout and (empty / "report.html").exists()
    for _ in range(2):  # an existing page is replaced
        result = runner.invoke(app, ["report", str(empty), "--out", str(tmp_path / "pages" / "run.html")])
        assert result.exit_code == 0 and "report -> " in result.stdout, result.output
    for args, words in ([str(tmp_path / "nope")], "not a folder"), ([str(empty), "--out", str(tmp_path / "r.pdf")], "HTML"):
        result = runner.invoke(app, ["report", *args])
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert result.exit_code == 2 and len(lines) == 1 and words in lines[0], result.stderr


@pytest.mark.slow  # identification and validation on synthetic excitation data: about 20 s
def test_report_shows_identification_quality(run_dir, tmp_path, rx90b):
    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic import excitation_measurement

    from rx90.pipeline.identify import run_identify, run_validate

    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    m1 = excitation_measurement(tmp_path / "m1.parquet", rx90b, seed=1, repeats=1)
    m2 = excitation_measurement(tmp_path / "m2.parquet", rx90b, seed=2, repeats=1)
    ident = run_identify(robot_path=RX90B, data=[m1], out=copy / "identify")
    run_validate(robot_path=RX90B, params=ident.params_path, data=m2, out=copy / "validate")
    result = run_report(run_dir=copy)
    assert {"identify", "validate"} <= set(result.summary["stages"])
    dom = render_in_chromium(result.path, tmp_path)
    decoded, total = images_decoded(dom)
    assert decoded == total and total >= 5 + len(ident.figures) + 1
    quality = re.search(r'<table id="identification-quality">.*?</table>', dom, re.S).group(0)
    assert "6 of 6" in quality and "prior 4.12 kg" in quality
    residuals = re.search(r'<table id="joint-residuals">.*?</table>', dom, re.S).group(0)
    assert residuals.count("<tr>") == 7 and "validation" in residuals


def test_summary_markdown_is_quoted_in_the_readme(tmp_path):
    """#20: `make demo` writes artefacts/summary.md from the stages' summaries and quotes it in the
    README's demo-summary block (rx90 report --readme); the numbers are never typed by hand."""
    from rx90.artefacts import Provenance, save_json
    from rx90.errors import Rx90Error
    from rx90.pipeline.report import README_BEGIN, README_END, readme_quotation, run_report

    run = tmp_path / "run"
    joints = [{"joint": j, "rms_residual": 0.1 * j, "relative_rms": 0.001 * j} for j in range(1, 7)]
    save_json(run / "identify" / "identify.summary.json",
              {"method": "consistent", "presliding": "lugre", "presliding_stiffness_factor": 0.3, "n_singular": 49,
               "rank": 55, "rank_selection": "time-block cross-validation", "joints": joints, "joints_raw": joints,
               "payload_mass_kg": 4.14, "payload_mass_prior_kg": 4.12, "realisable_links": [1, 2, 3, 4, 5, 6]},
              Provenance.new("params/1", "rx90 identify", {}))
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{README_BEGIN}\nold numbers\n{README_END}\n\nrest\n")
    result = run_report(run_dir=run, readme=readme)
    markdown = (run / "summary.md").read_text()
    assert "0.10 / 0.20 / 0.30 / 0.40 / 0.50 / 0.60 % filtered" in markdown
    assert "payload 4.14 kg (prior 4.12 kg)" in markdown and "lugre friction at reversals x0.3" in markdown
    assert result.summary["readme_updated"] and readme_quotation(readme) == markdown
    assert readme.read_text().endswith(f"{README_END}\n\nrest\n") and "old numbers" not in readme.read_text()
    assert not run_report(run_dir=run, readme=readme).summary["readme_updated"]  # settles
    readme.write_text("# no block\n")
    with pytest.raises(Rx90Error, match="demo-summary"):
        run_report(run_dir=run, readme=readme)


def _demo_rows(quoted: str) -> list[dict]:
    """The seam rows of docs/demo.md's quoted table that compare a prediction with a measurement."""
    rows = []
    for line in quoted.splitlines():
        m = re.match(r"\| (\w+) \((simulate|priors), elastic joints\) \| (\d+) \| ([\d.]+) \| ([\d.]+) \| (within|out) "
                     r"\| ([\d.]+) / ([\d.]+) µm \|", line)
        if m:
            rows.append({"seam": m[1], "folder": m[2], "speed_mm_s": float(m[3]), "max_abs_error_y_mm": float(m[4]),
                         "max_abs_error_z_mm": float(m[5]), "within_tolerance": m[6] == "within",
                         "comparison": {"max_abs_difference_mm": [float(m[7]) * 1e-3, float(m[8]) * 1e-3]}})
    return rows


def _same_but_for_double_rounding(page: str, generated: str) -> None:
    """``page`` (written from the unrounded summaries) and ``generated`` (from the demo table's rows, rounded
    to 4 decimals) say the same: identical text, each number within one unit of its last printed digit (a
    value at a rounding boundary, e.g. 0.61849 printed 0.618 by the page and 0.619 from the row's 0.6185)."""
    number = re.compile(r"\d+\.\d+")
    assert number.sub("#", page) == number.sub("#", generated)
    for a, b in zip(number.findall(page), number.findall(generated)):
        unit = 10.0 ** -len(a.split(".")[1])
        assert abs(float(a) - float(b)) <= unit * 1.001, (a, b)


def test_the_front_page_and_the_demo_page_quote_one_run(tmp_path):
    """The front page's verdicts and the demo page's prediction line are what rx90 report writes from
    the seam rows of the demo page's own table (all three are written by one `make demo`): a summary
    generated here from those rows must reproduce both exactly. Fails on a hand-edited number, on a
    page regenerated without the other, and on a format change not carried to the pages; after a local
    `make demo` the block also equals artefacts/summary.md."""
    from rx90.artefacts import Provenance, save_json
    from rx90.pipeline.report import (FRONT_BEGIN, FRONT_END, find_documents, readme_quotation, summary_markdown,
                                      verdict_markdown)

    root = Path(__file__).resolve().parents[1]
    quoted = readme_quotation(root / "docs" / "demo.md")
    assert "**Identification**" in quoted and "**Validation**" in quoted
    rows = _demo_rows(quoted)
    assert {r["folder"] for r in rows} == {"simulate", "priors"} and len(rows) >= 8, rows
    run = tmp_path / "run"
    for r in rows:
        folder = run / "simulate" / ("priors" if r["folder"] == "priors" else "")
        entry = {k: v for k, v in r.items() if k != "folder"} | {"flexible": True}
        save_json(folder / f"{r['seam']}.summary.json", {"runs": [entry]}, Provenance.new("simulation/1", "rx90 simulate", {}))
    documents = find_documents(run)[0]
    generated = summary_markdown(documents)
    prediction = [line for line in generated.splitlines() if line.startswith("- **Prediction against measurement**")]
    assert len(prediction) == 1
    line = [q for q in quoted.splitlines() if q.startswith("- **Prediction against measurement**")]
    ratio = re.compile(r" \(([\d.]+)x\)")
    assert len(line) == 1
    _same_but_for_double_rounding(ratio.sub("", line[0]), ratio.sub("", prediction[0]))
    # the page's ratios are of the unrounded peaks: within the table's 0.05 µm rounding of the two
    for seam, a, b, x in re.findall(r"(\w+) ([\d.]+) vs ([\d.]+) µm \(([\d.]+)x\)", line[0]):
        a, b, x = float(a), float(b), float(x)
        assert (b - 0.05) / (a + 0.05) - 0.05 <= x <= (b + 0.05) / (a - 0.05) + 0.05, seam
    front = (root / "README.md").read_text(encoding="utf-8")
    block = front.split(FRONT_BEGIN, 1)[1].split(FRONT_END, 1)[0].strip("\n")
    _same_but_for_double_rounding(block, verdict_markdown(documents).strip("\n"))
    demo = root / "artefacts" / "summary.md"
    if demo.is_file():  # a demo ran here: its last step quoted exactly this
        assert quoted == demo.read_text(encoding="utf-8")


def test_summary_scores_a_virtual_robot_run_against_its_truth(tmp_path):
    """Issue #17: where the data came from the virtual robot, the summary says its truth beside the
    estimate (payload, elastic joints) and the identified model's prediction against the priors' per
    seam; data from anywhere else (no truth sidecar) gets no truth line."""
    from rx90.artefacts import Provenance, save_json
    from rx90.pipeline.report import summary_markdown, find_documents

    run = tmp_path / "run"
    measured = run / "measure" / "excitation.parquet"
    measured.parent.mkdir(parents=True)
    measured.write_bytes(b"stand-in")
    save_json(run / "measure" / "excitation.truth.json",
              {"this_robot": {"head": {"mass": 4.12}},
               "effect_details": {"elasticity": {"joints": [1, 2], "stiffness_Nm_per_rad": [5e4, 4e4, 9e5, 1, 1, 1],
                                                 "damping_ratios": [0.03, 0.04], "lowest_locked_rotor_hz": 7.4}}},
              Provenance.new("truth/1", "rx90 measure excitation", {}))
    joints = [{"joint": j, "rms_residual": 0.1, "relative_rms": 0.01} for j in range(1, 7)]
    ident = {"method": "consistent", "presliding": "switching", "n_singular": 55, "rank": 55, "joints": joints,
             "payload_mass_kg": 3.9, "payload_mass_prior_kg": 4.12, "payload_mass_identifiable": False,
             "realisable_links": [1, 2, 3, 4, 5, 6]}
    save_json(run / "identify" / "identify.summary.json", ident,
              Provenance.new("params/1", "rx90 identify", {}, inputs=[measured]))
    save_json(run / "flexibility" / "flexibility.json",
              {"stiffness_Nm_per_rad": [4.8e4, 4.1e4, 0, 0, 0, 0], "damping_ratio": 0.035, "frequency_hz_candle": 7.2},
              Provenance.new("flexibility/1", "rx90 fit-flexibility", {}, inputs=[measured]))
    for folder, diff in (("simulate", [0.010, 0.004]), ("priors", [0.030, 0.012])):
        run_ = {"seam": "line", "speed_mm_s": 100, "comparison": {"max_abs_difference_mm": diff}}
        save_json(run / ("simulate/priors" if folder == "priors" else "simulate") / "line.summary.json",
                  {"runs": [run_]}, Provenance.new("simulation/1", "rx90 simulate", {}))
    markdown = summary_markdown(find_documents(run)[0])
    assert "payload 3.90 kg (prior 4.12 kg, virtual robot's truth 4.12 kg; m6 not identifiable in one experiment)" in markdown
    assert "virtual robot's truth: k1 5e+04, k2 4e+04 N·m/rad, damping ratios 0.03 / 0.04 on joints 1, 2" in markdown
    assert "line 10.0 vs 30.0 µm (3.0x)" in markdown
    (run / "measure" / "excitation.truth.json").unlink()
    assert "truth" not in summary_markdown(find_documents(run)[0])


def test_a_studys_own_runs_stay_out_of_the_runs_summary(tmp_path):
    """make diagnosis-study writes 20 seeded identify/diagnose runs under artefacts/diagnosis_study,
    beside its study.json: they are the study's what-ifs, not the demo's stages, so the run's
    summary (and the README block quoted from it) must not list them."""
    from rx90.artefacts import Provenance, save_json
    from rx90.pipeline.report import STUDY_FILE, find_documents, summary_markdown, write_study

    run = tmp_path / "run"
    joints = [{"joint": j, "rms_residual": 0.1, "relative_rms": 0.01} for j in range(1, 7)]
    ident = {"method": "consistent", "presliding": "switching", "n_singular": 55, "rank": 55, "joints": joints,
             "realisable_links": [1, 2, 3, 4, 5, 6]}
    save_json(run / "identify" / "identify.summary.json", ident, Provenance.new("params/1", "rx90 identify", {}))
    seeded = run / "diagnosis_study" / "seed01_thermal" / "identify" / "identify.summary.json"
    save_json(seeded, {**ident, "method": "svd"}, Provenance.new("params/1", "rx90 identify", {}))
    assert len(find_documents(run)[0]) == 2  # without the study's results file, both count
    write_study(run / "diagnosis_study", {"rows": []}, "| study |", begin="<!-- b -->", end="<!-- e -->")
    assert (run / "diagnosis_study" / STUDY_FILE).is_file()
    documents = find_documents(run)[0]
    assert [d.path for d in documents] == [run / "identify" / "identify.summary.json"]
    assert summary_markdown(documents).count("**Identification**") == 1


def test_another_runs_report_folder_stays_out_of_the_runs_summary(tmp_path):
    """make real-arm writes the KR 300's run, with its own report, under artefacts/real_arm: after it,
    make demo's summary of artefacts/ must not quote the KR 300's identification as the demo's."""
    from rx90.artefacts import Provenance, save_json
    from rx90.pipeline.report import SUMMARY_MD, find_documents, run_report, summary_markdown

    run = tmp_path / "run"
    joints = [{"joint": j, "rms_residual": 0.1, "relative_rms": 0.01} for j in range(1, 7)]
    ident = {"method": "consistent", "presliding": "switching", "n_singular": 55, "rank": 55, "joints": joints,
             "realisable_links": [1, 2, 3, 4, 5, 6]}
    save_json(run / "identify" / "identify.summary.json", ident, Provenance.new("params/1", "rx90 identify", {}))
    other = run / "real_arm"
    save_json(other / "identify" / "identify.summary.json", {**ident, "n_singular": 23}, Provenance.new("params/1", "rx90 identify", {}))
    assert len(find_documents(run)[0]) == 2  # before the other run has its report, both count
    run_report(run_dir=other, out=other / "report.html")
    assert (other / SUMMARY_MD).is_file()
    documents = find_documents(run)[0]
    assert [d.path for d in documents] == [run / "identify" / "identify.summary.json"]
    assert summary_markdown(documents).count("**Identification**") == 1
    assert len(find_documents(other)[0]) == 1  # the other run's own report still sees its stages


def test_the_front_page_verdicts_are_the_demo_tables_seams():
    """README.md's demo-verdict block (rx90 report --front) says, seam by seam, what docs/demo.md's
    demo-summary table says of the identified model's elastic-joint runs: the same peaks and verdicts."""
    import re

    from rx90.pipeline.report import FRONT_BEGIN, FRONT_END

    root = Path(__file__).resolve().parents[1]
    front = (root / "README.md").read_text(encoding="utf-8")
    assert len(front.splitlines()) <= 200, "the README is a front page"
    block = front.split(FRONT_BEGIN, 1)[1].split(FRONT_END, 1)[0]
    verdicts = re.findall(r"\*\*(\w+)\*\* at (\d+) mm/s: peak path error ([\d.]+) mm lateral, ([\d.]+) mm vertical: "
                          r"\*\*(within|out of)\*\*", block)
    table = re.findall(r"^\| (\w+) \(simulate, elastic joints\) \| (\d+) \| ([\d.]+) \| ([\d.]+) \| (within|out) \|",
                       (root / "docs" / "demo.md").read_text(encoding="utf-8"), re.M)
    assert len(verdicts) == len(table) >= 4
    for (seam, speed, y, z, verdict), row in zip(verdicts, sorted(table)):
        assert (seam, speed) == row[:2]
        assert float(y) == pytest.approx(float(row[2]), abs=6e-4) and float(z) == pytest.approx(float(row[3]), abs=6e-4)
        assert verdict.split()[0] == row[4]


def test_report_quotes_the_verdicts_on_the_front_page_and_refuses_one_without_its_block(tmp_path):
    from rx90.artefacts import Provenance, save_json
    from rx90.pipeline.report import FRONT_BEGIN, FRONT_END, run_report
    from rx90.schemas import SIMULATION

    run = tmp_path / "run" / "simulate"
    summary = {"seam": "line", "runs": [{"seam": "line", "speed_mm_s": 100.0, "flexible": True, "max_abs_error_y_mm": 0.0453,
                                         "max_abs_error_z_mm": 0.1757, "within_tolerance": False,
                                         "comparison": {"max_abs_difference_mm": [0.004, 0.0048]}}]}
    save_json(run / "line.summary.json", summary, Provenance.new(f"{SIMULATION.name}/{SIMULATION.major}", "rx90 simulate", {}))
    bare = tmp_path / "bare.md"
    bare.write_text("no block\n")
    with pytest.raises(Rx90Error, match="no quotation block"):
        run_report(run_dir=tmp_path / "run", front=bare)
    front = tmp_path / "front.md"
    front.write_text(f"top\n{FRONT_BEGIN}\nold\n{FRONT_END}\nrest\n")
    result = run_report(run_dir=tmp_path / "run", front=front)
    text = front.read_text()
    assert result.summary["front_updated"] and "old" not in text and text.endswith(f"{FRONT_END}\nrest\n")
    assert "**line** at 100 mm/s: peak path error 0.045 mm lateral, 0.176 mm vertical: **out of** ±0.1 mm" in text
    assert "4.0 / 4.8 µm" in text
