"""Tests for rx90.artefacts: provenance round trips, schema checks, atomic writes, make-style checks."""

from __future__ import annotations

import ast
import json
import math
import re
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import rx90
from rx90 import __version__, artefacts, schemas
from rx90.artefacts import (
    SCHEMAS,
    Provenance,
    atomic_write,
    describe,
    is_up_to_date,
    load_hdf5,
    load_hdf5_attrs,
    load_json,
    load_table,
    read_provenance,
    save_figure,
    save_hdf5,
    save_json,
    save_table,
    sha256_file,
)
from rx90.errors import ArtefactError

# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def stribeck_frame() -> pd.DataFrame:
    """A small stribeck/1 table: one row per plateau."""
    return pd.DataFrame(
        {
            "joint": np.array([1, 1, 2, 2], dtype=np.int64),
            "qd": [0.1, 0.5, -0.1, -0.5],  # rad/s
            "tau": [3.2, 4.1, -2.9, -3.8],  # N·m
        }
    )


def write_file(path: Path, text: str) -> Path:
    """Write a small text file (an input or config) and return its path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def cut_in_half(path: Path) -> None:
    """Truncate a file to half its size, like an interrupted copy."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def dir_names(folder: Path) -> set[str]:
    """Names of everything in a folder (hidden temporaries included)."""
    return {p.name for p in folder.iterdir()}


@pytest.fixture
def inputs(tmp_path: Path) -> tuple[Path, Path]:
    """An input measurement stand-in and a robot config stand-in."""
    measurement = write_file(tmp_path / "in" / "m.parquet.txt", "plateaus v1\n")
    robot = write_file(tmp_path / "configs" / "robot.yaml", "name: rx90b\n")
    return measurement, robot


def make_provenance(schema: str, measurement: Path, config: Path, /, **extra: object) -> Provenance:
    """A provenance as a stage would build it."""
    return Provenance.new(
        schema,
        "rx90 fit-friction",
        {"joint": 2, "out": Path("artefacts")},
        inputs=[measurement],
        configs=[config],
        extra=extra,
    )


# ---------------------------------------------------------------------------------------------
# provenance and round trips
# ---------------------------------------------------------------------------------------------


def test_schema_registry_holds_the_contract_versions() -> None:
    expected = [
        "measurement", "stribeck", "friction", "params", "trajectory", "svd", "ltv", "simulation",
        "diagnosis", "validation", "flexibility", "tracking", "sweep", "truth", "program", "kinematics",
    ]  # fmt: skip
    assert SCHEMAS == {name: 2 if name == "ltv" else 1 for name in expected}  # ltv/2: per-parameter tensors (issue 18)
    assert SCHEMAS == {schema.name: schema.major for schema in schemas.ALL}  # derived from the declarations
    assert len({schema.name for schema in schemas.ALL}) == len(schemas.ALL)
    assert schemas.PARAMS.id == "params/1" and str(schemas.LTV) == "ltv/2"
    assert schemas.by_name("truth") is schemas.TRUTH
    with pytest.raises(KeyError, match="unknown schema"):
        schemas.by_name("nope")


def test_no_schema_string_outside_the_schema_module() -> None:
    """Every ``name/major`` string constant in rx90/ lives in rx90/schemas.py (issue 20, "the house")."""
    names = "|".join(sorted({s.name for s in schemas.ALL}))
    pattern = re.compile(rf"(?:{names})s?/[0-9]+")
    root = Path(artefacts.__file__).parent
    found = []
    for path in sorted(root.rglob("*.py")):
        if path.name == "schemas.py" and path.parent == root:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and pattern.fullmatch(node.value.strip()):
                found.append(f"{path.relative_to(root)}:{node.lineno}: {node.value!r}")
    assert not found, "schema strings outside rx90/schemas.py:\n" + "\n".join(found)
    # the scan itself sees a schema string where there is one
    assert pattern.fullmatch(ast.parse('x = "params/1"').body[0].value.value)


def test_params_metadata_is_declared_and_checked() -> None:
    """params/1 metadata goes through :meth:`Schema.extra`/:meth:`Schema.meta`, which refuse unknown keys."""
    extra = schemas.PARAMS.extra(method="weighted", rank=40, presliding="lugre", presliding_stiffness_factor=1.5)
    assert extra == {"method": "weighted", "rank": 40, "presliding": "lugre", "presliding_stiffness_factor": 1.5}
    assert schemas.PARAMS.meta(extra, "rank") == 40
    assert schemas.PARAMS.meta(extra, "effects", []) == []  # declared, absent (an older file): the default
    for bad in (lambda: schemas.PARAMS.extra(presliding_factor=1.0), lambda: schemas.PARAMS.meta(extra, "ranks")):
        with pytest.raises(KeyError, match="declares no metadata key"):
            bad()
    for key in ("method", "rank", "n_singular", "presliding", "presliding_stiffness_factor", "filter",
                "friction_models", "effects"):
        assert key in schemas.PARAMS.metadata


def test_provenance_new_hashes_files_and_normalises(inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    prov = make_provenance("stribeck", measurement, robot, coefficients=np.arange(3.0))
    assert prov.schema == "stribeck/1"
    assert prov.rx90_version == __version__
    assert prov.inputs == {measurement.as_posix(): sha256_file(measurement)}
    assert prov.config_sha256 == {robot.as_posix(): sha256_file(robot)}
    assert prov.arguments == {"joint": 2, "out": "artefacts"}
    assert prov.extra == {"coefficients": [0.0, 1.0, 2.0]}
    assert prov.created.endswith("Z") and "T" in prov.created
    assert len(sha256_file(measurement)) == 64
    no_config = Provenance.new("params/1", "rx90 identify", {})
    assert no_config.config_sha256 is None and no_config.inputs == {}


def test_provenance_new_refuses_a_missing_input(tmp_path: Path) -> None:
    with pytest.raises(ArtefactError, match="does not exist") as info:
        Provenance.new("friction", "rx90 fit-friction", {}, inputs=[tmp_path / "nope.parquet"])
    assert "nope.parquet" in str(info.value)


def test_parquet_round_trip(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    fourier = np.array([[0.1, -0.2], [0.3, 0.4]])
    prov = make_provenance(
        "stribeck/1", measurement, robot,
        robot="rx90b", sample_rate_hz=250.0, fourier=fourier, nested={"a": [1, 2], "b": None},
    )  # fmt: skip
    target = tmp_path / "out" / "deep" / "stribeck.parquet"  # parent folders are created
    save_table(target, stribeck_frame(), prov)

    df, back = load_table(target, "stribeck/1", required_columns=("joint", "qd", "tau"),
                          numeric_columns=("qd", "tau"))  # fmt: skip
    pd.testing.assert_frame_equal(df, stribeck_frame())
    assert back == prov
    assert back.extra["fourier"] == [[0.1, -0.2], [0.3, 0.4]]
    assert read_provenance(target) == prov

    raw = pq.read_schema(target).metadata
    for key in ("schema", "version", "command", "arguments", "inputs", "config", "created", "extra"):
        assert f"rx90.{key}".encode() in raw
    assert json.loads(raw[b"rx90.arguments"]) == {"joint": 2, "out": "artefacts"}
    # a bare registered name means its current major
    assert load_table(target, "stribeck")[1] == prov


def test_hdf5_round_trip_with_groups_and_attrs(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    prov = make_provenance("ltv", measurement, robot, seam="seam1", poles=np.array([1.0, 2.0]))
    arrays = {
        "t": np.linspace(0.0, 1.0, 1001),  # large enough to be compressed
        "ltv": {"A": np.arange(24.0).reshape(2, 3, 4), "B": np.eye(3), "inner": {"k": np.int64(7)}},
        "names": np.array(["q1", "q2"]),
        "ok": np.array([True, False]),
    }
    target = tmp_path / "ltv.h5"
    save_hdf5(target, arrays, prov, attrs={"method": "ltv", "t": {"units": "s"}})

    back, back_prov = load_hdf5(target, "ltv/2", required=("t", "ltv/A", "ltv/inner/k"))
    assert back_prov == prov
    assert back_prov.extra["poles"] == [1.0, 2.0]
    np.testing.assert_array_equal(back["t"], arrays["t"])
    np.testing.assert_array_equal(back["ltv"]["A"], arrays["ltv"]["A"])
    np.testing.assert_array_equal(back["ltv"]["B"], np.eye(3))
    assert back["ltv"]["inner"]["k"] == 7
    assert list(back["names"]) == ["q1", "q2"]
    assert back["ok"].dtype == bool
    assert load_hdf5_attrs(target) == {"/": {"method": "ltv"}, "t": {"units": "s"}}
    with h5py.File(target, "r") as handle:
        assert handle["t"].compression == "gzip"
        assert handle.attrs["rx90.schema"] == "ltv/2"
    assert read_provenance(target) == prov


def test_json_round_trip_with_and_without_provenance(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    truth = {"c_v": np.array([0.5, 0.25]), "seed": np.int64(3), "label": "hidden"}
    plain = save_json(tmp_path / "run.truth.json", truth)
    assert load_json(plain) == {"c_v": [0.5, 0.25], "seed": 3, "label": "hidden"}

    prov = make_provenance("validation", measurement, robot)
    summary = save_json(tmp_path / "summary.json", {"rms": 0.1}, prov)
    assert load_json(summary, "validation/1") == {"rms": 0.1}
    assert json.loads(summary.read_text())["rx90.schema"] == "validation/1"
    assert read_provenance(summary) == prov
    with pytest.raises(ArtefactError, match="rx90.schema"):
        load_json(plain, "validation")


def test_figure_is_saved_with_a_sidecar(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    from matplotlib.figure import Figure

    measurement, robot = inputs
    fig = Figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    prov = make_provenance("simulation", measurement, robot)
    target = save_figure(tmp_path / "figs" / "error.png", fig, prov)
    assert target.read_bytes()[:4] == b"\x89PNG"
    assert read_provenance(target) == prov
    assert is_up_to_date(target, [measurement], [robot])
    assert dir_names(target.parent) == {"error.png", "error.png.rx90.json"}


# ---------------------------------------------------------------------------------------------
# atomic writes
# ---------------------------------------------------------------------------------------------


def test_atomic_write_failure_removes_temporary_and_keeps_old_file(tmp_path: Path) -> None:
    target = tmp_path / "summary.json"
    save_json(target, {"old": True})
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_write(target) as temporary:
            assert temporary.parent == tmp_path and temporary.name.startswith(".summary.json.tmp-")
            temporary.write_text('{"new": tr')
            raise RuntimeError("boom")
    assert dir_names(tmp_path) == {"summary.json"}
    assert load_json(target) == {"old": True}

    fresh = tmp_path / "fresh.json"
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(fresh) as temporary:
            temporary.write_text("{")
            raise KeyboardInterrupt
    assert dir_names(tmp_path) == {"summary.json"}


def test_parquet_writer_failing_midway_leaves_nothing(
    tmp_path: Path, inputs: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    measurement, robot = inputs
    prov = make_provenance("stribeck", measurement, robot)
    old = tmp_path / "old.parquet"
    save_table(old, stribeck_frame(), prov)
    old_bytes = old.read_bytes()

    def failing_write_table(table: object, where: object, **kwargs: object) -> None:
        Path(where).write_bytes(b"PAR1" + b"\0" * 100)  # some bytes, then the crash
        raise OSError("disk full")

    monkeypatch.setattr(artefacts.pq, "write_table", failing_write_table)
    with pytest.raises(OSError, match="disk full"):
        save_table(tmp_path / "new.parquet", stribeck_frame(), prov)
    with pytest.raises(OSError, match="disk full"):
        save_table(old, stribeck_frame().iloc[:1], prov)
    assert dir_names(tmp_path) == {"in", "configs", "old.parquet"}
    assert old.read_bytes() == old_bytes


def test_hdf5_writer_failing_midway_leaves_nothing(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    prov = make_provenance("ltv", measurement, robot)
    old = tmp_path / "ltv.h5"
    save_hdf5(old, {"A": np.ones(3)}, prov)
    old_bytes = old.read_bytes()
    # the first dataset is written, the second cannot be stored: the write fails midway
    bad = {"A": np.zeros(5000), "B": np.array([object(), object()])}
    with pytest.raises(TypeError, match="B"):
        save_hdf5(old, bad, prov)
    with pytest.raises(TypeError, match="B"):
        save_hdf5(tmp_path / "other.h5", bad, prov)
    assert dir_names(tmp_path) == {"in", "configs", "ltv.h5"}
    assert old.read_bytes() == old_bytes


# ---------------------------------------------------------------------------------------------
# refusing bad artefacts
# ---------------------------------------------------------------------------------------------


def test_another_schema_is_refused_naming_both(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    table = save_table(tmp_path / "f.parquet", stribeck_frame(), make_provenance("friction", measurement, robot))
    with pytest.raises(ArtefactError) as info:
        load_table(table, "stribeck/1")
    message = str(info.value)
    assert "friction" in message and "stribeck" in message and "f.parquet" in message
    assert "\n" not in message

    arrays = save_hdf5(tmp_path / "s.h5", {"x": np.ones(2)}, make_provenance("svd", measurement, robot))
    with pytest.raises(ArtefactError) as info:
        load_hdf5(arrays, "ltv")
    assert "svd" in str(info.value) and "ltv" in str(info.value)


@pytest.mark.parametrize("kind", ["parquet", "h5"])
def test_newer_and_older_major_versions_are_refused(
    tmp_path: Path, inputs: tuple[Path, Path], kind: str
) -> None:
    measurement, robot = inputs
    for major, word in ((2, "a newer"), (0, "an older")):
        prov = make_provenance(f"friction/{major}", measurement, robot)
        path = tmp_path / f"f{major}.{kind}"
        if kind == "parquet":
            save_table(path, stribeck_frame(), prov)
            load = lambda: load_table(path, "friction")  # noqa: E731
        else:
            save_hdf5(path, {"x": np.ones(2)}, prov)
            load = lambda: load_hdf5(path, "friction/1")  # noqa: E731
        with pytest.raises(ArtefactError) as info:
            load()
        message = str(info.value)
        assert f"written by {word} rx90" in message
        assert f"schema friction/{major}" in message and "this reader supports friction/1" in message
        assert not is_up_to_date(path, [measurement], [robot])


def test_truncated_parquet_gives_a_clear_error(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    path = save_table(tmp_path / "s.parquet", stribeck_frame(), make_provenance("stribeck", measurement, robot))
    cut_in_half(path)
    with pytest.raises(ArtefactError) as info:
        load_table(path, "stribeck")
    assert str(info.value) == f"{path}: not a readable Parquet file (truncated or corrupt?)"
    assert info.value.__cause__ is None and info.value.__suppress_context__
    with pytest.raises(ArtefactError, match="truncated or corrupt"):
        describe(path)
    assert not is_up_to_date(path, [measurement], [robot])


def test_truncated_hdf5_gives_a_clear_error(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    path = save_hdf5(tmp_path / "l.h5", {"A": np.random.default_rng(0).normal(size=(50, 6, 6))},
                     make_provenance("ltv", measurement, robot))  # fmt: skip
    cut_in_half(path)
    with pytest.raises(ArtefactError) as info:
        load_hdf5(path, "ltv")
    assert str(info.value) == f"{path}: not a readable HDF5 file (truncated or corrupt?)"
    with pytest.raises(ArtefactError, match="truncated or corrupt"):
        describe(path)


def test_garbage_and_missing_files_are_refused(tmp_path: Path) -> None:
    garbage = write_file(tmp_path / "g.parquet", "hello")
    with pytest.raises(ArtefactError, match="not a readable Parquet file"):
        load_table(garbage, "stribeck")
    with pytest.raises(ArtefactError, match="not a readable HDF5 file"):
        load_hdf5(write_file(tmp_path / "g.h5", "hello"), "ltv")
    with pytest.raises(ArtefactError, match="not a readable JSON file"):
        load_json(write_file(tmp_path / "g.json", '{"a": '))
    with pytest.raises(ArtefactError, match="does not exist") as info:
        load_table(tmp_path / "absent.parquet", "stribeck")
    assert "absent.parquet" in str(info.value)


def test_foreign_parquet_without_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "foreign.parquet"
    stribeck_frame().to_parquet(path)
    with pytest.raises(ArtefactError, match="rx90.schema"):
        load_table(path, "stribeck")
    assert describe(path)["schema"] is None  # still describable


def test_missing_required_columns_are_named(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    path = save_table(tmp_path / "s.parquet", stribeck_frame().drop(columns=["tau"]),
                      make_provenance("stribeck", measurement, robot))  # fmt: skip
    with pytest.raises(ArtefactError) as info:
        load_table(path, "stribeck", required_columns=("joint", "qd", "tau", "tau_std"))
    message = str(info.value)
    assert "tau" in message and "tau_std" in message and "missing required column" in message
    assert info.value.field == "tau, tau_std"


def test_non_finite_and_non_numeric_columns_are_named_with_row(
    tmp_path: Path, inputs: tuple[Path, Path]
) -> None:
    measurement, robot = inputs
    prov = make_provenance("stribeck", measurement, robot)
    frame = stribeck_frame()
    frame.loc[2, "tau"] = np.nan
    frame.loc[3, "tau"] = np.inf
    path = save_table(tmp_path / "s.parquet", frame, prov)
    with pytest.raises(ArtefactError) as info:
        load_table(path, "stribeck", numeric_columns=("joint", "qd", "tau"))
    assert info.value.field == "tau"
    assert "row 2" in str(info.value) and "2 bad row(s)" in str(info.value)

    frame = stribeck_frame().assign(qd=["fast", "slow", "fast", "slow"])
    path = save_table(tmp_path / "t.parquet", frame, prov)
    with pytest.raises(ArtefactError, match="must be numeric") as info:
        load_table(path, "stribeck", numeric_columns=("qd",))
    assert info.value.field == "qd"


# ---------------------------------------------------------------------------------------------
# up-to-date checks and describe
# ---------------------------------------------------------------------------------------------


def save_any(out: Path, prov: Provenance) -> None:
    """Write a small artefact of the format given by ``out``'s suffix."""
    if out.suffix == ".parquet":
        save_table(out, stribeck_frame(), prov)
    elif out.suffix == ".h5":
        save_hdf5(out, {"x": np.ones(2)}, prov)
    else:
        save_json(out, {"x": 1}, prov)


@pytest.mark.parametrize("suffix", [".parquet", ".h5", ".json"])
def test_is_up_to_date_tracks_inputs_configs_and_arguments(
    tmp_path: Path, inputs: tuple[Path, Path], suffix: str
) -> None:
    measurement, robot = inputs
    prov = make_provenance("friction", measurement, robot)
    out = tmp_path / f"friction{suffix}"
    args = {"joint": 2, "out": Path("artefacts")}
    assert not is_up_to_date(out, [measurement], [robot], args)  # not written yet
    save_any(out, prov)

    assert is_up_to_date(out, [measurement], [robot], args)
    assert is_up_to_date(out, [measurement], [robot])  # arguments not compared
    assert not is_up_to_date(out, [measurement], [robot], {"joint": 3, "out": "artefacts"})
    assert not is_up_to_date(out, [measurement], [])  # a config was recorded
    assert not is_up_to_date(out, [measurement, robot], [robot])  # another input set

    robot.write_text("name: rx90b\nrobot changed: true\n")
    assert not is_up_to_date(out, [measurement], [robot], args)
    robot.write_text("name: rx90b\n")  # same content again: up to date (content hashes)
    assert is_up_to_date(out, [measurement], [robot], args)

    measurement.write_text("plateaus v2\n")
    assert not is_up_to_date(out, [measurement], [robot], args)
    measurement.unlink()
    assert not is_up_to_date(out, [measurement], [robot], args)


def drop_code_key(out: Path) -> None:
    """Remove ``rx90.code`` from an artefact, as in files written before the key existed."""
    if out.suffix == ".parquet":
        table = pq.read_table(out)
        metadata = {k: v for k, v in table.schema.metadata.items() if k != b"rx90.code"}
        pq.write_table(table.replace_schema_metadata(metadata), out)
    elif out.suffix == ".h5":
        with h5py.File(out, "r+") as handle:
            del handle.attrs["rx90.code"]
    else:
        document = json.loads(out.read_text())
        del document["rx90.code"]
        out.write_text(json.dumps(document))


@pytest.fixture(params=[".parquet", ".h5", ".json"])
def written(request: pytest.FixtureRequest, tmp_path: Path, inputs: tuple[Path, Path]) -> tuple[Path, Provenance]:
    """A friction artefact just written in each format, and its provenance."""
    prov = make_provenance("friction", *inputs)
    out = tmp_path / f"friction{request.param}"
    save_any(out, prov)
    return out, prov


def test_code_digest_is_recorded_and_round_trips(written: tuple[Path, Provenance]) -> None:
    out, prov = written
    assert re.fullmatch(r"[0-9a-f]{64}", prov.code_sha256)
    assert prov.code_sha256 == artefacts.code_digest()
    if out.suffix == ".parquet":
        raw = pq.read_schema(out).metadata[b"rx90.code"].decode()
    elif out.suffix == ".h5":
        with h5py.File(out, "r") as handle:
            raw = handle.attrs["rx90.code"]
    else:
        raw = json.loads(out.read_text())["rx90.code"]
    assert raw == prov.code_sha256
    back = read_provenance(out)
    assert back.code_sha256 == prov.code_sha256 and back == prov
    assert describe(out)["provenance"]["code_sha256"] == prov.code_sha256


def test_is_up_to_date_refuses_an_artefact_of_other_code(
    written: tuple[Path, Provenance], inputs: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    out, prov = written
    measurement, robot = inputs
    assert is_up_to_date(out, [measurement], [robot])

    # the code changed since (another digest in this process): recompute
    monkeypatch.setattr(artefacts, "code_digest", lambda: "0" * 64)
    assert not is_up_to_date(out, [measurement], [robot])
    monkeypatch.undo()
    assert is_up_to_date(out, [measurement], [robot])

    # an artefact written by other code, same inputs, configs and arguments
    other = out.with_name(f"other{out.suffix}")
    save_any(other, replace(prov, code_sha256="f" * 64))
    assert read_provenance(other).code_sha256 == "f" * 64
    assert not is_up_to_date(other, [measurement], [robot], {"joint": 2, "out": "artefacts"})


def test_an_artefact_without_the_code_key_reads_as_unknown_code_and_is_stale(
    written: tuple[Path, Provenance], inputs: tuple[Path, Path]
) -> None:
    out, _ = written
    measurement, robot = inputs
    assert is_up_to_date(out, [measurement], [robot])
    drop_code_key(out)
    back = read_provenance(out)
    assert back.code_sha256 == ""
    assert back.schema == "friction/1" and back.inputs == {measurement.as_posix(): sha256_file(measurement)}
    assert not is_up_to_date(out, [measurement], [robot])


def test_code_digest_is_deterministic_and_follows_the_sources(tmp_path: Path) -> None:
    assert artefacts.code_digest() == artefacts.code_digest()
    copy = tmp_path / "elsewhere" / "rx90"
    shutil.copytree(Path(rx90.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__"))
    digest = artefacts._package_digest(copy)
    assert digest == artefacts._package_digest(copy)  # deterministic
    assert digest == artefacts.code_digest()  # relative paths: the location does not count

    source = copy / "model" / "friction" / "models.py"
    original = source.read_bytes()
    source.write_bytes(original + b"# a change\n")
    changed = artefacts._package_digest(copy)
    assert changed != digest
    source.write_bytes(original)
    assert artefacts._package_digest(copy) == digest  # content, not modification time

    source.rename(copy / "model" / "friction_renamed.py")
    assert artefacts._package_digest(copy) not in (digest, changed)
    (copy / "model" / "friction_renamed.py").rename(source)

    (copy / "__pycache__").mkdir()
    (copy / "__pycache__" / "stale.py").write_text("x = 1\n")
    (copy / "notes.txt").write_text("not code\n")
    assert artefacts._package_digest(copy) == digest  # only the package's own *.py count
    (copy / "model" / "new_module.py").write_text("y = 2\n")
    assert artefacts._package_digest(copy) != digest


def test_describe_parquet_and_hdf5(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    measurement, robot = inputs
    frame = stribeck_frame().assign(kind=["gear"] * 4)
    frame.loc[1, "tau"] = np.nan
    table = save_table(tmp_path / "s.parquet", frame, make_provenance("stribeck", measurement, robot))
    info = describe(table)
    json.dumps(info, allow_nan=False)  # strict JSON
    assert info["format"] == "parquet" and info["schema"] == "stribeck/1"
    assert info["provenance"]["command"] == "rx90 fit-friction"
    assert info["contents"]["rows"] == 4
    columns = {c["name"]: c for c in info["contents"]["columns"]}
    assert columns["qd"]["min"] == -0.5 and columns["qd"]["max"] == 0.5
    assert math.isclose(columns["qd"]["mean"], 0.0, abs_tol=1e-15)
    assert columns["tau"]["non_finite"] == 1 and columns["tau"]["max"] == 3.2
    assert "min" not in columns["kind"]

    arrays = save_hdf5(tmp_path / "l.h5", {"t": np.zeros(5), "ltv": {"A": np.zeros((5, 2, 2))}},
                       make_provenance("ltv", measurement, robot))  # fmt: skip
    info = describe(arrays)
    json.dumps(info, allow_nan=False)
    assert info["format"] == "hdf5" and info["schema"] == "ltv/2"
    datasets = {d["name"]: d for d in info["contents"]["datasets"]}
    assert datasets["ltv/A"] == {"name": "ltv/A", "shape": [5, 2, 2], "dtype": "float64"}
    assert datasets["t"]["shape"] == [5]
    assert info["contents"]["groups"] == ["ltv"]


# ---------------------------------------------------------------------------------------------
# property-based: free metadata round-trips through Parquet metadata
# ---------------------------------------------------------------------------------------------

json_scalars = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text()
json_values = st.recursive(
    json_scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(), children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=75, deadline=None)
@given(extra=st.dictionaries(st.text(), json_values, max_size=6))
def test_extra_metadata_round_trips_through_parquet(extra: dict) -> None:
    prov = Provenance.new("measurement/1", "rx90 measure excitation", {"seed": 1}, extra=extra)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "m.parquet"
        save_table(path, pd.DataFrame({"t": [0.0, 0.004]}), prov)
        _, back = load_table(path, "measurement")
    assert back.extra == extra
    assert back == prov
