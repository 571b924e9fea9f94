"""Trace where one input travels through rx90's code: the files visited in order, and how often the
path returns to a file it has left (issue 31's measure of "one place for each idea").

Two paths, each followed from a stage's argument by taint: the argument object is tainted; a call
into rx90's code is on the path when one of its arguments is tainted (directly, or as an element of
a tuple, list or dict argument; a path or string argument naming the same file counts as the file);
whatever such a call returns is tainted in turn (a returned tuple's items and a returned record's
fields too). Attributes are not followed: a robot built with the
friction is not the friction. The visits are the files of those calls, consecutive calls in one file
counted once.

* ``identify``: :func:`rx90.pipeline.identify.run_identify`'s ``friction`` argument (a friction/1 file);
* ``simulate``: :func:`rx90.pipeline.simulate.run_simulate`'s seam file.

Run: ``.venv/bin/python benchmarks/trace_call_paths.py --friction F --data M [--json]`` (the
identification path needs a friction/1 and an excitation measurement, e.g. from ``make demo``'s
``artefacts/friction/friction.parquet`` and ``artefacts/measure/excitation/excitation.parquet``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PACKAGE = str(ROOT / "rx90")


def _contains(value, tainted: set[int], depth: int = 0, names: frozenset = frozenset()) -> bool:
    if id(value) in tainted or (isinstance(value, (str, Path)) and str(value) in names):
        return True
    if depth >= 1:
        return False
    if isinstance(value, (tuple, list)):
        return any(_contains(v, tainted, depth + 1, names) for v in value[:50])
    if isinstance(value, dict):
        return any(_contains(v, tainted, depth + 1, names) for v in list(value.values())[:50])
    return False


def trace(call, tainted_object) -> list[str]:
    """Files of the calls on the tainted object's path, in order (consecutive repeats merged)."""
    tainted = {id(tainted_object)}
    names = frozenset({str(tainted_object), str(Path(tainted_object).resolve())}) if isinstance(tainted_object, (str, Path)) else frozenset()
    keep = [tainted_object]  # ids stay valid while the objects live
    on_path: set[int] = set()
    visits: list[str] = []

    def profile(frame, event, arg):
        file = frame.f_code.co_filename
        if not file.startswith(PACKAGE):
            return
        if event == "call":
            n_args = frame.f_code.co_argcount + frame.f_code.co_kwonlyargcount
            arguments = frame.f_code.co_varnames[:n_args]
            if any(_contains(frame.f_locals.get(name), tainted, 0, names) for name in arguments):
                on_path.add(id(frame))
                rel = str(Path(file).relative_to(ROOT))
                if not visits or visits[-1] != rel:
                    visits.append(rel)
        elif event == "return" and id(frame) in on_path:
            on_path.discard(id(frame))
            if arg is not None and not isinstance(arg, (bool, int, float, str)):
                # what the call produced: the returned object, a returned tuple's items and a returned
                # record's fields (a file read into a record of its parts is still that file)
                parts = list(arg) if isinstance(arg, tuple) else list(getattr(arg, "__dict__", {}).values())
                for value in [arg] + [v for v in parts if not isinstance(v, (bool, int, float, str, type(None)))]:
                    tainted.add(id(value))
                    keep.append(value)

    sys.setprofile(profile)
    try:
        call()
    finally:
        sys.setprofile(None)
    return visits


def returns(visits: list[str]) -> int:
    """How often the path comes back to a file it had already left."""
    seen: set[str] = set()
    count = 0
    for previous, file in zip([None] + visits, visits):
        if file in seen and file != previous:
            count += 1
        seen.add(file)
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--friction", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--seam", type=Path, default=ROOT / "configs/seams/line.yaml")
    parser.add_argument("--robot", type=Path, default=ROOT / "configs/robots/rx90b.yaml")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from rx90.pipeline.identify import run_identify
    from rx90.pipeline.simulate import run_simulate

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        friction = Path(args.friction)
        out["identify"] = trace(lambda: run_identify(robot_path=args.robot, data=[args.data], friction=friction,
                                                     out=Path(tmp) / "identify", n_singular=40, figures=False,
                                                     presliding="switching"), friction)
        seam = Path(args.seam)
        out["simulate"] = trace(lambda: run_simulate(seam_path_file=seam, robot_path=args.robot, out=Path(tmp) / "sim"), seam)
    report = {name: {"files": len(set(v)), "visits": len(v), "returns": returns(v), "path": v} for name, v in out.items()}
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        for name, r in report.items():
            print(f"{name}: {r['visits']} visits of {r['files']} files, {r['returns']} returns to a file left before")
            print("  " + " -> ".join(Path(f).stem for f in r["path"]))


if __name__ == "__main__":
    main()
