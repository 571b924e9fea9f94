"""Stage ``rx90 import``: a robot controller's logs (CSV or Parquet) -> measurement/1 with provenance.

Inputs: positions (required), motor torques *or* motor currents, optionally velocities, in one
file or one file per signal, all with the same rows. A file already in the measurement/1 layout
(``t``, ``q1..q6``, ``tau1..tau6`` or ``i1..i6``, optional ``qd1..6``, ``qdd1..6``, ``qr1..6``,
``period``, ``repeat``, ``temperature1..6``; a Parquet file's key-value metadata ``robot``,
``experiment``, ``sample_rate_hz``, ``period_s``, ``fourier``) needs no other option than
``--positions``: its layout columns are found by name.

Columns (``--columns``, repeatable): ``[SIGNAL=]ITEM,ITEM,...`` with SIGNAL one of positions,
torques, currents, velocities (without it: every signal that has no list of its own); an ITEM is
a column name, a 0-based column index (the first column is 0, as pandas numbers a headerless
file) or an inclusive index range ``A-B``. Six columns per signal, joints 1..6 in order. Default:
the layout names, else the first six numeric columns of the file (the time column excluded).

Time: ``--time-column`` (name or index, seconds) or ``--sample-rate`` (``5000``, ``"5 kHz"``;
``t = k / rate``); a layout file's ``t`` or a Parquet ``sample_rate_hz`` otherwise. Time must
increase uniformly (relative step tolerance 1e-6, that of :mod:`rx90.pipeline.measurements`;
per ``repeat`` when the file has repeats).

Conversion (thesis 2.3, 2.6), with the robot config's drive: ``--side motor`` reads positions
and velocities as motor angles phi [rad] and rates, q = T^-1 phi, and torques as motor torques
tau_m [N·m], tau = T^T tau_m, T the gear matrix with the 5-6 coupling n56; ``--side joint``
(default) takes them as joint-side values. Currents [A] are motor currents on either side:
tau = T^T K^(m) i (2.6). ``--joint-offsets`` (``0,-90deg,90deg,0,0,0``; config units, default
rad) are the model's joint angles where the controller reads zero: q = q_controller + offset,
applied after the gear conversion.

Output, in ``--out``: ``<experiment>.parquet`` (measurement/1: ``t``, ``q1..6``, ``tau1..6``
joint side, ``qd1..6`` if given, the layout extras; metadata ``robot``, ``experiment``,
``sample_rate_hz`` and ``import``: the sources, columns, side, offsets, time base),
``<experiment>.png`` (the imported joint angles and torques over time) and
``<experiment>.import.json`` (the summary). Bad input is one :class:`Rx90Error` naming the file,
the row (0-based data row, and the line of a CSV file) and the column: NaN or non-numeric cells,
time that does not increase or is not uniform, a row with the wrong number of columns, fewer
than six columns, files of different lengths. The output folder is checked before any file is
read; writes are atomic.
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_json, save_table
from rx90.config import parse_quantity
from rx90.errors import Rx90Error
from rx90.model.arm.robot import load_robot
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.pipeline.measurements import CURRENT, MEASUREMENT_SCHEMA, Q, QD, QDD, TAU

N_JOINTS = 6
SIGNALS = ("positions", "torques", "currents", "velocities")
#: measurement/1 column names that identify a signal in a file already in that layout
LAYOUT = {"positions": Q, "torques": TAU, "currents": CURRENT, "velocities": QD}
QR = [f"qr{j}" for j in range(1, N_JOINTS + 1)]
TEMPERATURE = [f"temperature{j}" for j in range(1, N_JOINTS + 1)]
#: metadata carried over from a source Parquet file (plain key-value or rx90.extra)
CARRIED_METADATA = ("experiment", "period_s", "fourier")
UNIFORM_RELATIVE_TOL = 1e-6  # as rx90.pipeline.measurements checks a time base
_CSV_SUFFIXES = (".csv", ".txt", ".tsv", ".dat")
_PARQUET_SUFFIXES = (".parquet", ".pq")
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


# --------------------------------------------------------------------------------------------
# option parsers (pure)
# --------------------------------------------------------------------------------------------


def parse_column_list(text: str, *, option: str = "--columns") -> list[str | int]:
    """``"J1,J2,3,4-5"`` -> ``["J1", "J2", 3, 4, 5]``: names, 0-based indices, inclusive index ranges."""
    if not isinstance(text, str) or not text.strip():
        raise Rx90Error("expected a comma-separated list of column names or 0-based indices", field=option)
    items: list[str | int] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            raise Rx90Error(f"empty item in {text!r} (two commas, or a trailing comma?)", field=option)
        if re.fullmatch(r"\d+", item):
            items.append(int(item))
        elif re.fullmatch(r"\d+\s*-\s*\d+", item):
            start, stop = (int(v) for v in item.split("-"))
            if stop < start:
                raise Rx90Error(f"index range {item!r} runs backwards", field=option)
            items.extend(range(start, stop + 1))
        else:
            items.append(item)
    return items


def parse_columns(specs: Sequence[str]) -> dict[str | None, list[str | int]]:
    """``--columns`` options -> {signal or None (every other signal): items}; see the module docstring."""
    out: dict[str | None, list[str | int]] = {}
    for spec in specs:
        signal: str | None = None
        text = spec
        head, sep, tail = spec.partition("=")
        if sep:
            signal = head.strip().lower()
            if signal not in SIGNALS:
                raise Rx90Error(f"unknown signal {head.strip()!r} in {spec!r}; expected one of {', '.join(SIGNALS)}",
                                field="--columns")
            text = tail
        if signal in out:
            raise Rx90Error(f"columns given twice for {'every signal' if signal is None else signal}", field="--columns")
        out[signal] = parse_column_list(text)
    return out


def parse_joint_offsets(text: str | None) -> np.ndarray:
    """``"0,-90deg,90deg,0,0,0"`` -> six offsets [rad] (config units: rad, deg; a bare number is rad)."""
    if text is None:
        return np.zeros(N_JOINTS)
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != N_JOINTS:
        raise Rx90Error(f"expected {N_JOINTS} comma-separated offsets (one per joint), got {len(parts)} in {text!r}",
                        field="--joint-offsets")
    values = []
    for j, part in enumerate(parts, start=1):
        try:
            values.append(parse_quantity(part, "angle"))
        except ValueError as exc:
            raise Rx90Error(f"joint {j}: {exc}", field="--joint-offsets") from None
    return np.array(values)


def parse_sample_rate(text: str | float | None) -> float | None:
    """``"5 kHz"``, ``"5000"`` -> 5000.0 [Hz]; must be positive."""
    if text is None:
        return None
    try:
        rate = parse_quantity(text, "frequency")
    except ValueError as exc:
        raise Rx90Error(str(exc), field="--sample-rate") from None
    if rate <= 0:
        raise Rx90Error(f"must be positive, got {text!r}", field="--sample-rate")
    return rate


# --------------------------------------------------------------------------------------------
# reading one log file
# --------------------------------------------------------------------------------------------


@dataclass
class LogTable:
    """One source file: its cells (columns named as text), metadata, and how rows map to lines."""

    path: Path
    frame: pd.DataFrame
    metadata: dict = field(default_factory=dict)
    first_data_line: int | None = None  # CSV: 1-based line of data row 0; None for Parquet
    delimiter: str = ","

    def where(self, row: int) -> str:
        """'row R' (0-based data row) and, for a CSV file, its line number."""
        if self.first_data_line is None:
            return f"row {row}"
        return f"row {row} (line {row + self.first_data_line})"


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_csv(path: Path) -> LogTable:
    try:
        with open(path, "r", encoding="utf-8", newline="") as handle:
            sample = handle.read(1 << 16)
    except UnicodeDecodeError:
        raise Rx90Error("not a UTF-8 text file (expected CSV)", file=path) from None
    except OSError as exc:
        raise Rx90Error(f"cannot read the file ({exc.strerror or exc})", file=path) from None
    first = sample.splitlines()[0] if sample.strip() else ""
    if not first.strip():
        raise Rx90Error("is empty or starts with a blank line (expected CSV with one row per sample)", file=path)
    try:
        delimiter = csv.Sniffer().sniff(sample, delimiters=",;\t ").delimiter
    except csv.Error:
        delimiter = ","
    fields = [f.strip() for f in next(csv.reader([first], delimiter=delimiter))]
    has_header = not all(_is_number(f) for f in fields if f)
    try:
        frame = pd.read_csv(path, sep=delimiter, header=0 if has_header else None, skip_blank_lines=False,
                            skipinitialspace=True, engine="c", low_memory=False)
    except pd.errors.ParserError as exc:
        match = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(exc))
        if match:
            expected, line, saw = (int(v) for v in match.groups())
            raise Rx90Error(f"line {line} has {saw} columns, expected {expected} (as the {'header' if has_header else 'first row'})",
                            file=path) from None
        raise Rx90Error(f"not a readable CSV file: {' '.join(str(exc).split())}", file=path) from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise Rx90Error(f"not a readable CSV file: {exc}", file=path) from None
    if not isinstance(frame.index, pd.RangeIndex):  # pandas took the first column as an index: rows longer than the header
        raise Rx90Error(f"the header has {len(fields)} columns, the data rows {len(fields) + 1} (line 2 on)", file=path)
    frame.columns = [str(c).strip() for c in frame.columns]
    if len(set(frame.columns)) != len(frame.columns):
        raise Rx90Error(f"repeated column names in the header: {list(frame.columns)}", file=path)
    return LogTable(path, frame, {}, 2 if has_header else 1, delimiter)


def _parquet_metadata(schema_metadata: dict | None) -> dict:
    import json

    meta: dict = {}
    for key, value in (schema_metadata or {}).items():
        key, value = key.decode(errors="replace"), value.decode(errors="replace")
        if key == "rx90.extra":
            try:
                extra = json.loads(value)
            except ValueError:
                continue
            if isinstance(extra, dict):
                meta = {**extra, **meta}
        elif not key.startswith(("rx90.", "pandas", "ARROW")):
            try:
                meta[key] = json.loads(value)
            except ValueError:
                meta[key] = value
    return meta


def _read_parquet(path: Path) -> LogTable:
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError, ValueError):
        raise Rx90Error("not a readable Parquet file (truncated or corrupt?)", file=path) from None
    frame = table.to_pandas()
    frame.columns = [str(c) for c in frame.columns]
    return LogTable(path, frame.reset_index(drop=True), _parquet_metadata(table.schema.metadata), None)


def read_log(path: str | Path) -> LogTable:
    """Read one controller log: CSV (delimiter sniffed, header detected) or Parquet (by suffix)."""
    path = Path(path)
    if not path.is_file():
        raise Rx90Error("file not found" if not path.exists() else "is not a file", file=path)
    suffix = path.suffix.lower()
    if suffix in _PARQUET_SUFFIXES:
        return _read_parquet(path)
    if suffix in _CSV_SUFFIXES:
        return _read_csv(path)
    raise Rx90Error(f"unknown log format {suffix or '(no suffix)'!r}; expected CSV ({', '.join(_CSV_SUFFIXES)}) or "
                    f"Parquet ({', '.join(_PARQUET_SUFFIXES)})", file=path)


def _resolve(table: LogTable, item: str | int, option: str) -> str:
    columns = list(table.frame.columns)
    if isinstance(item, str):
        if item in columns:
            return item
        raise Rx90Error(f"no column {item!r}; the file has {', '.join(columns)}", file=table.path, field=option)
    if not 0 <= item < len(columns):
        raise Rx90Error(f"column index {item} is out of range: the file has {len(columns)} columns (0..{len(columns) - 1})",
                        file=table.path, field=option)
    return columns[item]


def numeric_column(table: LogTable, column: str) -> np.ndarray:
    """The column as floats; a NaN, empty or non-numeric cell is an error naming the row and column."""
    series = table.frame[column]
    if pd.api.types.is_bool_dtype(series.dtype):
        raise Rx90Error("holds booleans, expected numbers", file=table.path, field=f"column {column}")
    values = pd.to_numeric(series, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        row = int(bad[0])
        cell = series.iloc[row]
        if isinstance(cell, str) and cell.strip() and cell.strip().lower() not in ("nan", "inf", "-inf", "+inf"):
            what = f"{cell.strip()!r} is not a number"
        elif table.first_data_line is not None and _csv_fields(table, row) != table.frame.shape[1]:
            count = _csv_fields(table, row)
            what = f"the row has {count} columns, expected {table.frame.shape[1]}" if count else "the row is empty"
        else:
            what = "NaN, infinite or empty value"
        raise Rx90Error(f"{table.where(row)}: {what} ({bad.size} bad row{'s' if bad.size > 1 else ''} in this column)",
                        file=table.path, field=f"column {column}")
    return values


def _csv_fields(table: LogTable, row: int) -> int:
    """Number of fields on the CSV line of data row ``row`` (0 for a blank line)."""
    line_number = row + table.first_data_line
    with open(table.path, "r", encoding="utf-8", newline="") as handle:
        for k, line in enumerate(handle, start=1):
            if k == line_number:
                if not line.strip():
                    return 0
                return len(next(csv.reader([line], delimiter=table.delimiter, skipinitialspace=True)))
    return 0


def _looks_numeric(series: pd.Series) -> bool:
    """A numeric column, or a text column whose cells are numbers but for a few (<= 10 %: bad cells, reported later)."""
    if pd.api.types.is_bool_dtype(series.dtype):
        return False
    if pd.api.types.is_numeric_dtype(series.dtype):
        return True
    values = pd.to_numeric(series, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    return values.size > 0 and np.count_nonzero(np.isfinite(values)) >= 0.9 * values.size


def select_columns(table: LogTable, signal: str, items: list[str | int] | None, exclude: Sequence[str] = ()) -> list[str]:
    """The six columns of ``signal`` in ``table``: ``items``, else the layout names, else the first six numeric.

    Numeric: a number column, or one whose cells are numbers but for at most 10 % (a status or
    text column is skipped; a few bad cells are then reported with their row).
    """
    option = "--columns"
    if items is not None:
        chosen = [_resolve(table, item, option) for item in items]
        if len(chosen) != N_JOINTS:
            raise Rx90Error(f"{signal}: {len(chosen)} columns given ({', '.join(chosen)}), expected {N_JOINTS} (one per joint)",
                            file=table.path, field=option)
        return chosen
    layout = LAYOUT[signal]
    if all(c in table.frame.columns for c in layout):
        return list(layout)
    numeric = [c for c in table.frame.columns if c not in exclude and _looks_numeric(table.frame[c])]
    if len(numeric) < N_JOINTS:
        raise Rx90Error(f"{signal}: the file has {len(numeric)} numeric column(s) ({', '.join(numeric) or 'none'}) besides the "
                        f"time, expected {N_JOINTS} (one per joint); choose them with --columns", file=table.path, field=option)
    return numeric[:N_JOINTS]


# --------------------------------------------------------------------------------------------
# time base
# --------------------------------------------------------------------------------------------


def check_time(table: LogTable, t: np.ndarray, column: str, repeat: np.ndarray | None = None) -> float:
    """Sample rate [Hz] of a time column that increases uniformly (per repeat); else an error naming the row."""
    groups = [np.arange(t.size)] if repeat is None else [np.flatnonzero(repeat == r) for r in np.unique(repeat)]
    rates = []
    for rows in groups:
        if rows.size < 2:
            continue
        dt = np.diff(t[rows])
        back = np.flatnonzero(dt <= 0.0)
        if back.size:
            k = int(rows[back[0] + 1])
            raise Rx90Error(f"{table.where(k)}: time {t[k]:.9g} s does not increase (previous row {t[rows[back[0]]]:.9g} s)",
                            file=table.path, field=f"column {column}")
        step = (t[rows[-1]] - t[rows[0]]) / (rows.size - 1)
        off = np.abs(dt - step) > UNIFORM_RELATIVE_TOL * step + 1e-9
        if np.any(off):
            i = int(np.flatnonzero(off)[0])
            k = int(rows[i + 1])
            raise Rx90Error(f"{table.where(k)}: time step {dt[i]:.6g} s, the log's mean step is {step:.6g} s: the samples "
                            "are not uniform (measurement/1 needs one sample rate; resample the log first)",
                            file=table.path, field=f"column {column}")
        rates.append(1.0 / step)
    if not rates:
        raise Rx90Error(f"only {t.size} sample(s)", file=table.path, field=f"column {column}")
    rate = float(np.mean(rates))
    if any(abs(r - rate) > UNIFORM_RELATIVE_TOL * rate for r in rates):
        raise Rx90Error(f"the repeats have different sample rates ({min(rates):.6g} to {max(rates):.6g} Hz)", file=table.path,
                        field=column)
    return rate


# --------------------------------------------------------------------------------------------
# the stage
# --------------------------------------------------------------------------------------------


@dataclass
class ImportResult:
    measurement_path: Path
    figures: list[Path]
    summary: dict
    skipped: bool = False


def _check_out(out: Path, name: str) -> None:
    """Fail before reading any log when the output cannot be written."""
    if out.exists() and not out.is_dir():
        raise Rx90Error("exists and is not a folder", file=out, field="--out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise Rx90Error(f"cannot create the output folder ({exc.strerror or exc})", file=out, field="--out") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise Rx90Error("the output folder is not writable", file=out, field="--out")
    target = out / name
    if target.exists() and not target.is_file():
        raise Rx90Error("exists and is not a file", file=target, field="--out")


def _experiment_name(experiment: str | None, positions: Path) -> str:
    """``--experiment``, else a Parquet file's ``experiment`` metadata (schema only, no data read), else the file stem."""
    name = experiment
    if name is None and positions.suffix.lower() in _PARQUET_SUFFIXES and positions.is_file():
        try:
            name = _parquet_metadata(pq.read_schema(positions).metadata).get("experiment")
        except (pa.ArrowException, OSError, ValueError):
            name = None  # reported when the file is read
    name = positions.stem if name is None else str(name)
    if not _NAME.match(name):
        raise Rx90Error(f"{name!r} is not usable as a file name: letters, digits, '_', '-', '.' only", field="--experiment")
    return name


def run_import(
    *,
    robot_path: str | Path,
    positions: str | Path,
    torques: str | Path | None = None,
    currents: str | Path | None = None,
    velocities: str | Path | None = None,
    columns: Sequence[str] = (),
    time_column: str | None = None,
    sample_rate: str | float | None = None,
    side: str = "joint",
    joint_offsets: str | None = None,
    experiment: str | None = None,
    out: str | Path = "artefacts/import",
    force: bool = False,
    command: str = "rx90 import",
) -> ImportResult:
    """Convert controller logs into one measurement/1 file (see the module docstring)."""
    robot_path, positions, out = Path(robot_path), Path(positions), Path(out)
    if torques is not None and currents is not None:
        raise Rx90Error("give motor torques (--torques) or motor currents (--currents), not both", field="--currents")
    if side not in ("motor", "joint"):
        raise Rx90Error(f"expected motor or joint, got {side!r}", field="--side")
    column_specs = parse_columns(columns)
    offsets = parse_joint_offsets(joint_offsets)
    rate_option = parse_sample_rate(sample_rate)
    time_item = None if time_column is None else parse_column_list(time_column, option="--time-column")
    if time_item is not None and len(time_item) != 1:
        raise Rx90Error(f"expected one column, got {time_column!r}", field="--time-column")
    sources = {"positions": positions}
    if torques is not None:
        sources["torques"] = Path(torques)
    if currents is not None:
        sources["currents"] = Path(currents)
    if velocities is not None:
        sources["velocities"] = Path(velocities)
    name = _experiment_name(experiment, positions)
    measurement_path = out / f"{name}.parquet"
    summary_path = out / f"{name}.import.json"
    _check_out(out, measurement_path.name)
    arguments = {"positions": str(positions), "torques": None if torques is None else str(torques),
                 "currents": None if currents is None else str(currents),
                 "velocities": None if velocities is None else str(velocities), "columns": list(columns),
                 "time_column": time_column, "sample_rate": None if sample_rate is None else str(sample_rate), "side": side,
                 "joint_offsets": joint_offsets, "experiment": experiment}
    inputs = sorted({str(p) for p in sources.values()})
    if not force and summary_path.is_file() and is_up_to_date(measurement_path, inputs, [robot_path], arguments):
        summary = load_json(summary_path)
        return ImportResult(measurement_path, [Path(p) for p in summary.get("figures", [])], summary, skipped=True)

    robot = load_robot(robot_path)
    tables: dict[Path, LogTable] = {}
    for path in sources.values():
        if path not in tables:
            tables[path] = read_log(path)
    main = tables[positions]
    n_rows = len(main.frame)
    for signal, path in sources.items():
        if len(tables[path].frame) != n_rows:
            raise Rx90Error(f"{signal} has {len(tables[path].frame)} rows, the positions file {positions} has {n_rows}: the files "
                            "must hold the same samples", file=path)
    if n_rows < 2:
        raise Rx90Error(f"only {n_rows} row(s)", file=positions)
    meta = main.metadata
    if meta.get("robot") is not None and str(meta["robot"]) != robot.name:
        raise Rx90Error(f"logged on robot {meta['robot']!r}, but the robot config is {robot.name!r}", file=positions, field="robot")

    # which signal gives the torque: an option, else the positions file's layout columns
    torque_signal = "torques" if torques is not None else "currents" if currents is not None else None
    if torque_signal is None:
        if all(c in main.frame.columns for c in TAU):
            torque_signal, sources["torques"] = "torques", positions
        elif all(c in main.frame.columns for c in CURRENT):
            torque_signal, sources["currents"] = "currents", positions
        else:
            raise Rx90Error("no torques: give --torques FILE (motor or joint torques [N·m]) or --currents FILE (motor currents [A]), "
                            "or a positions file with columns tau1..tau6 or i1..i6", field="--torques")
    if velocities is None and all(c in main.frame.columns for c in QD):
        sources["velocities"] = positions
    for signal in column_specs:
        if signal is not None and signal not in sources:
            raise Rx90Error(f"columns given for {signal}, but there is no --{signal} file", field="--columns")

    # time base
    repeat = numeric_column(main, "repeat").astype(int) if "repeat" in main.frame.columns else None
    if repeat is not None and np.any(numeric_column(main, "repeat") != repeat):
        raise Rx90Error("repeat numbers must be integers", file=positions, field="repeat")
    time_name = None
    if time_item is not None:
        time_name = _resolve(main, time_item[0], "--time-column")
    elif "t" in main.frame.columns and rate_option is None:
        time_name = "t"
    if time_name is not None:
        t = numeric_column(main, time_name)
        rate = check_time(main, t, time_name, repeat)
        if rate_option is not None and abs(rate - rate_option) > UNIFORM_RELATIVE_TOL * rate_option:
            raise Rx90Error(f"the time column gives {rate:.9g} Hz, --sample-rate says {rate_option:.9g} Hz", file=positions,
                            field=f"column {time_name}")
        if meta.get("sample_rate_hz") is not None and abs(rate - float(meta["sample_rate_hz"])) > UNIFORM_RELATIVE_TOL * rate:
            raise Rx90Error(f"the time column gives {rate:.9g} Hz, the file's metadata sample_rate_hz {meta['sample_rate_hz']}",
                            file=positions, field=f"column {time_name}")
        time_source = f"column {time_name!r} of {positions}"
    else:
        rate = rate_option
        if rate is None and meta.get("sample_rate_hz") is not None:
            rate = parse_sample_rate(meta["sample_rate_hz"])
        if rate is None:
            raise Rx90Error("no time base: give --time-column NAME (seconds) or --sample-rate HZ", field="--sample-rate")
        if repeat is not None:
            raise Rx90Error("a file with repeats needs its time column (--time-column)", file=positions, field="repeat")
        t = np.arange(n_rows) / rate
        time_source = f"sample rate {rate:g} Hz (t = k / rate)"

    exclude = [c for c in (time_name, "repeat", "period") if c is not None]
    chosen: dict[str, list[str]] = {}
    raw: dict[str, np.ndarray] = {}
    for signal, path in sources.items():
        table = tables[path]
        items = column_specs.get(signal, column_specs.get(None))
        chosen[signal] = select_columns(table, signal, items, exclude=exclude if path == positions else
                                        [c for c in (time_name,) if c is not None and c in table.frame.columns])
        if time_name is not None and path != positions and time_name in table.frame.columns and time_name not in chosen[signal]:
            t_other = numeric_column(table, time_name)
            if np.abs(t_other - t).max() > UNIFORM_RELATIVE_TOL / rate:
                k = int(np.argmax(np.abs(t_other - t)))
                raise Rx90Error(f"{table.where(k)}: time {t_other[k]:.9g} s, the positions file has {t[k]:.9g} s: the files "
                                "must hold the same samples", file=path, field=f"column {time_name}")
        raw[signal] = np.column_stack([numeric_column(table, c) for c in chosen[signal]])

    signals = list(sources)
    for a_index, first in enumerate(signals):
        for second in signals[a_index + 1:]:
            shared = [c for c in chosen[first] if c in chosen[second]] if sources[first] == sources[second] else []
            if shared:
                raise Rx90Error(f"{first} and {second} would both read column(s) {', '.join(shared)}: name each signal's columns, "
                                f"e.g. --columns {first}=... --columns {second}=...", file=sources[first], field="--columns")

    # thesis 2.3 and 2.6: motor side -> joint side
    T = robot.gear_matrix
    motor = side == "motor"
    q = (np.linalg.solve(T, raw["positions"].T).T if motor else raw["positions"]) + offsets
    if torque_signal == "currents":
        tau = robot.motor_torque_from_current(raw["currents"])
    else:
        tau = raw["torques"] @ T if motor else raw["torques"]
    frame = {"t": t}
    frame.update({c: q[:, j] for j, c in enumerate(Q)})
    frame.update({c: tau[:, j] for j, c in enumerate(TAU)})
    if "velocities" in raw:
        qd = np.linalg.solve(T, raw["velocities"].T).T if motor else raw["velocities"]
        frame.update({c: qd[:, j] for j, c in enumerate(QD)})
    carried = []
    joint_side_extras = [(QDD, 0.0), (QR, offsets)] if not motor else []
    for names, shift in joint_side_extras:
        if all(c in main.frame.columns for c in names):
            values = np.column_stack([numeric_column(main, c) for c in names]) + shift
            frame.update({c: values[:, j] for j, c in enumerate(names)})
            carried += names
    for c in ("period", "repeat", *TEMPERATURE):
        if c in main.frame.columns and c != time_name:
            values = numeric_column(main, c)
            frame[c] = values.astype(int) if c in ("period", "repeat") else values
            carried.append(c)
    df = pd.DataFrame(frame)

    import_meta = {
        "sources": {s: str(p) for s, p in sources.items()},
        "columns": chosen,
        "side": side,
        "torque": "motor currents, T^T K i (thesis 2.6)" if torque_signal == "currents"
        else ("motor torques, T^T tau_m (thesis 2.3)" if motor else "joint torques"),
        "joint_offsets_rad": offsets.tolist(),
        "time": time_source,
        "carried_columns": carried,
    }
    extra = {k: meta[k] for k in CARRIED_METADATA if k in meta}
    extra.update({"robot": robot.name, "experiment": name,
                  "sample_rate_hz": rate, "import": import_meta})
    provenance = Provenance.new(MEASUREMENT_SCHEMA, command, arguments, inputs=inputs, configs=[robot_path], extra=extra)
    save_table(measurement_path, df, provenance)
    figures = [_figure(out / f"{name}.png", df, robot.name, name)]
    summary = {
        "measurement": str(measurement_path),
        "robot": robot.name,
        "experiment": extra["experiment"],
        "samples": int(n_rows),
        "sample_rate_hz": rate,
        "duration_s": float(t[-1] - t[0]),
        "side": side,
        "torque_from": torque_signal,
        "columns": chosen,
        "time": time_source,
        "joint_offsets_rad": offsets.tolist(),
        "q_range_rad": [[float(q[:, j].min()), float(q[:, j].max())] for j in range(N_JOINTS)],
        "tau_rms_Nm": [float(np.sqrt(np.mean(tau[:, j] ** 2))) for j in range(N_JOINTS)],
        "velocities": "velocities" in raw,
        "carried_columns": carried,
        "figures": [str(p) for p in figures],
    }
    save_json(summary_path, summary, provenance)
    return ImportResult(measurement_path, figures, summary)


def _figure(path: Path, df: pd.DataFrame, robot: str, experiment: str) -> Path:
    """Joint angles [deg] and joint-side torques [N·m] over time, one line per joint."""
    plt = pyplot()
    step = max(1, len(df) // 20000)  # at most ~20k points per line
    view = df.iloc[::step]
    fig, (ax_q, ax_tau) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for j in range(N_JOINTS):
        ax_q.plot(view["t"], np.rad2deg(view[Q[j]]), lw=0.8, label=f"q{j + 1}")
        ax_tau.plot(view["t"], view[TAU[j]], lw=0.8, label=f"tau{j + 1}")
    ax_q.set_ylabel("joint angle [deg]")
    ax_tau.set_ylabel("joint-side motor torque [N·m]")
    ax_tau.set_xlabel("t [s]")
    ax_q.legend(ncol=6, fontsize=8, loc="upper right")
    ax_tau.legend(ncol=6, fontsize=8, loc="upper right")
    ax_q.set_title(f"rx90 import: {experiment} on {robot} ({len(df)} samples)")
    for ax in (ax_q, ax_tau):
        ax.grid(alpha=0.3)
    return finish_figure(path, fig)
