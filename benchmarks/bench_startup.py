"""Start-up cost: what a command costs before its first useful line (issue 20, item 10).

Each case runs in a fresh interpreter (``sys.executable``, this source tree first on the path):

* ``bare``: ``python -c pass``, the floor every ratio is taken against;
* ``rx90 --help`` and ``rx90 CMD --help``: only Typer and Rich should load (the commands import
  their stage inside the command body);
* ``rx90 CMD`` on a missing input: the command imports its stage (numpy, pandas, Pinocchio,
  numba, the model modules) and stops at its one-line error, so the wall time is the cost paid
  before any work; ``import rx90.pipeline.STAGE`` beside it is the same without the CLI;
* the heaviest modules a stage's import pulls in, from ``python -X importtime``.

Prints JSON: per case the best (minimum) wall time over ``--repeats`` runs [s] and its ratio to
the bare interpreter. The machine is shared: the minimum is the least disturbed run. Run:
``.venv/bin/python benchmarks/bench_startup.py [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# command -> the stage module it imports (the one-line error comes after that import)
COMMANDS = {
    "identify": (["identify", "--data", "{missing}"], "rx90.pipeline.identify"),
    "validate": (["validate", "--params", "{missing}", "--data", "{missing}"], "rx90.pipeline.identify"),
    "fit-friction": (["fit-friction", "--data", "{missing}"], "rx90.pipeline.fit_friction"),
    "simulate": (["simulate", "--seam", "{missing}"], "rx90.pipeline.simulate"),
    "preprocess": (["preprocess", "--seam", "{missing}"], "rx90.pipeline.preprocess"),
    "diagnose": (["diagnose", "--data", "{missing}"], "rx90.pipeline.diagnose"),
    "fit-flexibility": (["fit-flexibility", "--data", "{missing}"], "rx90.pipeline.fit_flexibility"),
    "measure seam": (["measure", "seam", "--seam", "{missing}"], "rx90.pipeline.measure"),
    "excite": (["excite", "--robot", "{missing}"], "rx90.pipeline.excite"),
}
HEAVY = ("scipy.signal", "scipy.optimize", "scipy.stats", "matplotlib", "matplotlib.pyplot", "pinocchio", "numba",
         "pandas", "pyarrow", "h5py", "cvxpy", "mujoco", "dask", "rx90.config")


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), "RX90_PROGRESS": "off"}


def wall(argv: list[str], repeats: int) -> float:
    """Best wall time [s] of ``argv`` over ``repeats`` fresh runs."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(argv, env=_env(), cwd=ROOT, capture_output=True, check=False)
        best = min(best, time.perf_counter() - start)
    return best


def heavy_imports(module: str) -> dict[str, float]:
    """Cumulative import time [s] of the heavy modules ``module`` pulls in (``-X importtime``)."""
    result = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {module}"], env=_env(), cwd=ROOT,
                            capture_output=True, text=True, check=False)
    found = {}
    for line in result.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[2].strip() in HEAVY:
            found[parts[2].strip()] = round(int(parts[1]) * 1e-6, 3)
    return dict(sorted(found.items(), key=lambda item: -item[1]))


def main(repeats: int) -> dict:
    python = sys.executable
    cli = [python, "-c", "from rx90.cli import app; app()"]
    bare = wall([python, "-c", "pass"], repeats)
    cases: dict[str, float] = {"import rx90.cli": wall([python, "-c", "import rx90.cli"], repeats),
                               "rx90 --help": wall(cli + ["--help"], repeats),
                               "rx90 identify --help": wall(cli + ["identify", "--help"], repeats)}
    with tempfile.TemporaryDirectory() as tmp:
        missing = str(Path(tmp) / "missing.parquet")
        for name, (argv, module) in COMMANDS.items():
            args = [a.format(missing=missing) for a in argv] + ["--out", str(Path(tmp) / "out")]
            cases[f"rx90 {name} (to its first line)"] = wall(cli + args, repeats)
            cases.setdefault(f"import {module}", wall([python, "-c", f"import {module}"], repeats))
    report = {
        "bare_python_s": round(bare, 3),
        "cases": {name: {"s": round(t, 3), "ratio_to_bare": round(t / bare, 1)} for name, t in cases.items()},
        "heavy_imports_s": {module: heavy_imports(module) for module in sorted({m for _, m in COMMANDS.values()})},
    }
    return report


def run() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    print(json.dumps(main(parser.parse_args().repeats), indent=2))


if __name__ == "__main__":
    run()
