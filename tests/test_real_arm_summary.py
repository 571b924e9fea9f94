"""make real-arm's summary (benchmarks/real_arm_summary.py, issue 28): the keys the issue names, six
numbers each, from the stages' own JSON; a folder without the validation is refused in one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rx90.artefacts import Provenance, save_json

from conftest import ROOT

SCRIPT = ROOT / "benchmarks" / "real_arm_summary.py"


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, cwd=ROOT)


def test_summary_has_the_issue_keys_and_quotes_the_docs(tmp_path):
    identified = {"raw": [0.2, 0.15, 0.1, 0.4, 0.2, 0.25], "decimated": [0.16, 0.13, 0.1, 0.27, 0.2, 0.22]}
    priors = {"raw": [0.33, 0.39, 0.2, 0.58, 0.53, 0.3], "decimated": [0.29, 0.39, 0.2, 0.52, 0.53, 0.28]}
    save_json(tmp_path / "validate" / "validation.json", {"validation": {"identified": identified, "priors": priors}},
              Provenance.new("validation/1", "rx90 validate", {}))
    save_json(tmp_path / "closed_loop" / "predicted" / "run_B_closed_loop.json",
              {"following_error_ratio": [2.5, 1.3, 1.0, 1.1, 1.0, 0.8], "torque_ratio": [0.5] * 6,
               "baselines": {"kinematic_lag": [1.0] * 6}}, Provenance.new("simulation/1", "rx90 simulate", {}))
    doc = tmp_path / "real_arm.md"
    doc.write_text("# x\n<!-- real-arm:begin (written by `make real-arm`; do not edit) -->\nold\n<!-- real-arm:end -->\n")
    result = _run("--artefacts", tmp_path, "--readme", doc)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    for name in ("identified", "priors"):
        for kind in ("raw", "decimated"):
            assert len(summary["validation"][name][kind]) == 6
    assert summary["validation"]["identified"]["raw"] == identified["raw"]
    assert summary["validation"]["ratio_priors_over_identified"]["raw"][1] == 0.39 / 0.15
    assert summary["closed_loop"]["following_error_ratio"] == [2.5, 1.3, 1.0, 1.1, 1.0, 0.8]
    text = doc.read_text()
    assert "old" not in text and "| priors / identified, raw | 1.65 | 2.6 |" in text


def test_summary_without_a_validation_is_refused_in_one_line(tmp_path):
    result = _run("--artefacts", tmp_path)
    assert result.returncode == 2 and "validation.json" in result.stderr and "make real-arm" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "summary.json").exists()
