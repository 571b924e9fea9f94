"""Stage ``rx90 import``: a robot controller's logs -> measurement/1 with provenance.

Formats: CSV, Parquet, MATLAB ``.mat`` fields (v5 and v7.3) and ROS 2 bags of
``sensor_msgs/msg/JointState`` (readers for the last two in :mod:`rx90.pipeline.measurements`).

Inputs: positions (required), motor torques *or* motor currents, optionally velocities, in one
file or one file per signal, all with the same rows. Optional signals: link-side joint angles
(secondary encoders, ``--link-positions`` on the joints ``--link-joints``, e.g. 1,2,3 only), the
controller's reference angles (``--references``) and its position error (``--position-errors``,
as the controller logs it, on the KR 300 q_r - q). A file already in the measurement/1 layout
(``t``, ``q1..q6``, ``tau1..tau6`` or ``i1..i6``, optional ``qd1..6``, ``qdd1..6``, ``qr1..6``,
``q_link1..6`` (some), ``e1..6``, ``period``, ``repeat``, ``temperature1..6``; a Parquet file's
key-value metadata ``robot``, ``experiment``, ``sample_rate_hz``, ``period_s``, ``fourier``) needs
no other option than ``--positions``: its layout columns are found by name.

A source is a file (CSV, Parquet) or ``FILE.mat:STRUCT.FIELD``, a numeric field of a MATLAB
struct by its dotted path (``run_A.mat:rec.act_pos_mot_deg``), joints as rows or as columns: the
axis as long as the time vector (``--time FILE.mat:FIELD``) holds the samples, else the axis with
six joints holds the joints; a shape that fits both ways is refused. ``--rosbag DIR --topic T``
replaces ``--positions``: its positions, velocities and efforts (when the messages carry them)
are the positions, velocities and torques, joints mapped by ``--joint-names`` or by the names
ending in 1..6.

Columns (``--columns``, repeatable): ``[SIGNAL=]ITEM,ITEM,...`` with SIGNAL one of positions,
torques, currents, velocities, link-positions, references, position-errors (without it: every
signal that has no list of its own); an ITEM is a column name, a 0-based column index (the first
column is 0, as pandas numbers a headerless file; a .mat field's columns are its joints,
``FIELD[1]..FIELD[6]``) or an inclusive index range ``A-B``. Six columns per signal, joints 1..6 in
order (link-side: six, or one per ``--link-joints`` joint). Default: the layout names, else the
first six numeric columns of the file (the time column excluded).

Time: ``--time-column`` (name or index, seconds), ``--time FILE.mat:FIELD`` [s] or
``--sample-rate`` (``5000``, ``"5 kHz"``; ``t = k / rate``; 10 Hz to 20 kHz), with ``--time-unit`` (s, ms, us, ns); a layout file's ``t`` or a Parquet
``sample_rate_hz`` otherwise (a time column wins over ``--sample-rate``, which is then checked against it).
Time must increase (a step <= 0 is an error naming the row). Uniformity is judged at the stamps'
own resolution (:func:`rx90.pipeline.measurements.time_base`: the decimal quantum they are rounded
to, or their float32/float64 precision at their magnitude), and a time base uniform at it is
written on its grid t0 + k / rate (epoch stamps beyond 10^6 s from 0, the origin in the metadata).
A time base that is not uniform (the first irregular row named; per ``repeat`` when the file has
repeats) is refused unless
``--resample linear|cubic`` is given: then every signal is interpolated (``numpy.interp``, or
``scipy.interpolate.CubicSpline``, not-a-knot) onto the uniform grid t0 + k h, h the median step
(or 1 / ``--sample-rate``), after a check that no step exceeds ``--max-gap`` (default 3) nominal
steps h; the metadata ``resampled`` records the method, the grid step and the source steps
(min/median/max, ms). A uniform log passes unchanged. Files with repeats are not resampled.

Plausibility (:func:`check_plausible`, :func:`check_sample_rate`): angles within the config's limits,
speeds within its qd_max, torques within its drives and the sample rate within 10 Hz-20 kHz, each
with a margin (``docs/cli.md``); otherwise refused naming the likely cause (degrees read as
radians, a time column in ms, motor-side values read as joint side, ...).

Units: ``--position-unit`` (rad, deg) for positions, link-side angles, references, position
errors and bare ``--joint-offsets`` numbers; ``--velocity-unit`` (rad/s, deg/s); torques [N·m],
currents [A], time [s].

Conversion (thesis 2.3, 2.6), with the robot config's drive: ``--side motor`` reads positions,
velocities, references and position errors as motor angles phi and rates, q = T^-1 phi, and
torques as motor torques tau_m [N·m], tau = T^T tau_m, T the gear matrix with the 5-6 coupling
n56; ``--side joint`` (default) takes them as joint-side values. ``--torque-side`` (default: as
``--side``) sets the torques' side alone: the KR 300 logs joint angles (motor encoders already
divided by the gear ratio) beside motor torques. Link-side angles are joint side by nature.
Currents [A] are motor currents on either side: tau = T^T K^(m) i (2.6). ``--joint-offsets``
(``0,-90,90,0,0,0`` in the position unit, or with units ``0,-90deg,90deg,0,0,0``) are the model's
joint angles where the controller reads zero: q = q_controller + offset, applied after the gear
conversion to positions, link-side angles and references (not to the position error, a
difference).

Output, in ``--out``: ``<experiment>.parquet`` (measurement/1: ``t``, ``q1..6``, ``tau1..6``
joint side, ``qd1..6`` if given, ``q_link<j>`` for the link-side joints only, ``qr1..6``,
``e1..6``, the layout extras; metadata ``robot``, ``experiment``, ``sample_rate_hz``,
``link_joints``, ``resampled`` and ``import``: the sources, columns, units, sides, offsets, time
base), ``<experiment>.png`` (the imported joint angles and torques over time) and
``<experiment>.import.json`` (the summary). Bad input is one :class:`Rx90Error` naming the file,
the row (0-based data row, and the line of a CSV file; a .mat field's sample; a bag's message) and
the column or field: NaN or non-numeric cells, time that does not increase, is not uniform (without
``--resample``) or has a gap, a row with the wrong number of columns, fewer than six columns, files
of different lengths, a missing struct field (the fields that exist are listed), a field of the
wrong shape, unknown or missing joint names in a bag. The output folder is checked before any file
is read; writes are atomic.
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
from rx90.pipeline.measurements import (CURRENT, POSITION_ERROR, POSITION_MARGIN, Q, Q_LINK, QD, QDD, QR, TAU,
                                        TORQUE_MARGIN, UNIFORM_RELATIVE_TOL, first_outside, mat_variables, read_joint_states,
                                        read_mat_values, samples_by_joints, time_base, time_vector)
from rx90.schemas import MEASUREMENT

N_JOINTS = 6
SIGNALS = ("positions", "torques", "currents", "velocities", "link-positions", "references", "position-errors")
#: measurement/1 column names that identify a signal in a file already in that layout
LAYOUT = {"positions": Q, "torques": TAU, "currents": CURRENT, "velocities": QD, "link-positions": Q_LINK,
          "references": QR, "position-errors": POSITION_ERROR}
RESAMPLE_METHODS = ("none", "linear", "cubic")
TEMPERATURE = [f"temperature{j}" for j in range(1, N_JOINTS + 1)]
#: metadata carried over from a source Parquet file (plain key-value or rx90.extra)
CARRIED_METADATA = ("experiment", "period_s", "fourier")
_CSV_SUFFIXES = (".csv", ".txt", ".tsv", ".dat")
_PARQUET_SUFFIXES = (".parquet", ".pq")
_MAT_SUFFIXES = (".mat",)
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
#: Sample rates robot controllers log at [Hz] (a slow PLC trace to a fast drive trace)
SAMPLE_RATE_HZ = (10.0, 20000.0)
#: The time units --time-unit takes, [s per unit]
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
#: Stamps beyond this [s] are a clock's (epoch seconds), not a log's time: the log is written from 0
EPOCH_S = 1e6
#: Plausibility of imported speeds (:func:`check_plausible`; angles and torques: POSITION_MARGIN and
#: TORQUE_MARGIN of :mod:`rx90.pipeline.measurements`): within this many qd_max (the virtual RX90B's
#: excitation reaches 0.98 qd_max, the KR 300's logs 0.24), from the positions over SPEED_WINDOW_S [s]
SPEED_MARGIN = 1.5
SPEED_WINDOW_S = 0.01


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


def parse_joint_offsets(text: str | None, unit_factor: float = 1.0) -> np.ndarray:
    """``"0,-90,90,0,0,0"`` or ``"0,-90deg,90deg,0,0,0"`` -> six offsets [rad].

    A bare number is in the position unit (``unit_factor`` [rad per unit], 1 for rad, the
    default); a number with a unit (rad, deg) is in that unit.
    """
    if text is None:
        return np.zeros(N_JOINTS)
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != N_JOINTS:
        raise Rx90Error(f"expected {N_JOINTS} comma-separated offsets (one per joint), got {len(parts)} in {text!r}",
                        field="--joint-offsets")
    values = []
    for j, part in enumerate(parts, start=1):
        try:
            bare = float(part)
        except ValueError:
            bare = None
        if bare is not None and np.isfinite(bare):
            values.append(bare * unit_factor)
            continue
        try:
            values.append(parse_quantity(part, "angle"))
        except ValueError as exc:
            raise Rx90Error(f"joint {j}: {exc}", field="--joint-offsets") from None
    return np.array(values)


def parse_unit(text: str, kind: str, option: str) -> float:
    """SI factor of a unit of ``kind`` (a :mod:`rx90.config` quantity kind): ``"deg"`` -> pi/180 for an angle."""
    if not isinstance(text, str) or not text.strip():
        raise Rx90Error("expected a unit, e.g. rad or deg", field=option)
    try:
        return parse_quantity(f"1 {text.strip()}", kind)
    except ValueError as exc:
        raise Rx90Error(str(exc).replace("'1 ", "'"), field=option) from None


def parse_link_joints(text: str | None) -> list[int] | None:
    """``"1,2,3"`` -> [1, 2, 3]: the joints (1..6, each once, any order given, sorted) with link-side encoders."""
    if text is None:
        return None
    joints = []
    for raw in str(text).split(","):
        item = raw.strip()
        if not re.fullmatch(r"[1-6]", item):
            raise Rx90Error(f"expected joint numbers 1..6 separated by commas, got {item!r} in {text!r}", field="--link-joints")
        if int(item) in joints:
            raise Rx90Error(f"joint {item} given twice in {text!r}", field="--link-joints")
        joints.append(int(item))
    return sorted(joints)


def parse_joint_names(text: str | None) -> list[str] | None:
    """``"a,b,c,d,e,f"`` -> six distinct names, joint 1 first (a ROS bag's JointState names)."""
    if text is None:
        return None
    names = [n.strip() for n in str(text).split(",")]
    if len(names) != N_JOINTS or not all(names):
        raise Rx90Error(f"expected {N_JOINTS} comma-separated joint names (joint 1 first), got {text!r}", field="--joint-names")
    if len(set(names)) != N_JOINTS:
        raise Rx90Error(f"repeated names in {text!r}", field="--joint-names")
    return names


@dataclass(frozen=True)
class Source:
    """Where one signal is read: a table file, a ``.mat`` file's struct field, or a ROS 2 bag's topic."""

    path: Path
    field: str | None = None  # the struct path of a .mat file, the topic of a bag
    kind: str = "table"  # "table" | "mat" | "rosbag"

    def __str__(self) -> str:
        return str(self.path) if self.field is None else f"{self.path}:{self.field}"

    def files(self) -> list[Path]:
        """The files whose content the signal comes from (a bag: every file of its folder)."""
        if self.kind == "rosbag" and self.path.is_dir():
            return sorted(p for p in self.path.iterdir() if p.is_file())
        return [self.path]


def parse_source(text: str | Path, option: str) -> Source:
    """``"log.csv"``, ``"run_A.mat:rec.act_pos_mot_deg"`` -> :class:`Source` (an existing file's name wins)."""
    text = str(text)
    path = Path(text)
    if not path.exists():
        head, sep, tail = text.rpartition(":")
        if sep and Path(head).suffix.lower() in _MAT_SUFFIXES:
            if not tail.strip():
                raise Rx90Error(f"no field after ':' in {text!r} (expected FILE.mat:STRUCT.FIELD)", field=option)
            return Source(Path(head), tail.strip(), "mat")
    if path.suffix.lower() in _MAT_SUFFIXES:
        return Source(path, None, "mat")
    return Source(path)


def parse_sample_rate(text: str | float | None, *, field: str = "--sample-rate", file: Path | None = None) -> float | None:
    """``"5 kHz"``, ``"5000"`` -> 5000.0 [Hz]; within what controllers log (:data:`SAMPLE_RATE_HZ`)."""
    if text is None:
        return None
    try:
        rate = parse_quantity(text, "frequency")
    except ValueError as exc:
        raise Rx90Error(str(exc), field=field, file=file) from None
    if rate <= 0:
        raise Rx90Error(f"must be positive, got {text!r}", field=field, file=file)
    lo, hi = SAMPLE_RATE_HZ
    if not lo <= rate <= hi:
        raise Rx90Error(f"{rate:.6g} Hz is outside what robot controllers log ({lo:g} Hz to {hi / 1e3:g} kHz); "
                        "write the unit, e.g. '250 Hz' or '5 kHz'", field=field, file=file)
    return rate


def check_sample_rate(rate: float, time_unit: str, *, file: Path, field: str) -> None:
    """Refuse a time column whose rate lies outside :data:`SAMPLE_RATE_HZ`, naming the time unit that
    would put it inside (stamps in ms read as seconds give a 250 Hz log as 0.25 Hz)."""
    lo, hi = SAMPLE_RATE_HZ
    if lo <= rate <= hi:
        return
    factor = parse_unit(time_unit, "time", "--time-unit")
    likely = [u for u, f in TIME_UNITS.items() if u != time_unit and lo <= rate * factor / f <= hi]
    hint = (f"the stamps look like {likely[0]}: pass --time-unit {likely[0]}" if likely
            else "check the time column and its unit (--time-unit s, ms, us or ns)")
    raise Rx90Error(f"the time stamps (in {time_unit}) give {rate:.6g} Hz, outside what robot controllers log "
                    f"({lo:g} Hz to {hi / 1e3:g} kHz); {hint}", file=file, field=field)


def check_plausible(robot, columns: dict[str, np.ndarray], rate: float, *, sources: dict, chosen: dict, position_unit: str,
                    velocity_unit: str, side: str, torque_side: str, offsets: np.ndarray, offsets_given: bool) -> None:
    """Refuse imported signals no robot of this config produces, naming the likely cause.

    Joint angles within the config's ``limits.q_min``/``q_max`` widened by :data:`POSITION_MARGIN` of
    each joint's range; joint speeds (the logged velocities, else the positions' difference over
    :data:`SPEED_WINDOW_S`) within :data:`SPEED_MARGIN` x ``limits.qd_max``; joint torques within
    :data:`TORQUE_MARGIN` x ``drive.max_joint_torque``. The causes tried: degrees read as radians
    (``--position-unit deg``), offsets in degrees read as radians, motor-side angles read as joint
    side (``--side motor``), deg/s read as rad/s.
    """
    limits, drive = robot.config.limits, robot.config.drive
    lo, hi = np.asarray(limits.q_min), np.asarray(limits.q_max)
    margin = POSITION_MARGIN * (hi - lo)
    band = (lo - margin, hi + margin)
    deg = np.pi / 180.0
    T = robot.gear_matrix
    q = np.column_stack([columns[c] for c in Q])

    def inside(values: np.ndarray) -> bool:
        return np.all(np.isfinite(values)) and first_outside(values, *band) is None

    def hint_angles(values: np.ndarray, signal: str) -> str:
        raw = values - offsets
        offsets_in_degrees = offsets_given and np.any(np.abs(offsets) > 2 * np.pi)
        if position_unit == "rad" and offsets_in_degrees and inside(raw + offsets * deg):
            return "the --joint-offsets look like degrees: write their unit (e.g. 0,-90deg,90deg,0,0,0) or pass --position-unit deg"
        causes = []  # each reading that puts every sample inside the limits (degrees and a gear of ~100 can both)
        if position_unit == "rad" and inside(raw * deg + (offsets * deg if offsets_in_degrees else offsets)):
            causes.append("degrees (pass --position-unit deg)")
        if side == "joint" and inside(np.linalg.solve(T, raw.T).T + offsets):
            causes.append("motor-side angles (pass --side motor: q = T^-1 phi, thesis 2.3)")
        if causes:
            return "the angles look like " + " or ".join(causes)
        if offsets_given and inside(raw):
            return "the --joint-offsets put them there: check their signs and unit"
        return f"check --position-unit ({position_unit}), --side ({side}), --joint-offsets and the robot config's limits"

    for signal, names in (("positions", Q), ("references", QR)):
        if not all(c in columns for c in names):
            continue
        values = np.column_stack([columns[c] for c in names])
        where = first_outside(values, *band)
        if where is not None:
            row, j = where
            raise Rx90Error(f"row {row}: joint {j + 1} at {values[row, j] / deg:.6g} deg, outside the robot config's limits "
                            f"{lo[j] / deg:g} .. {hi[j] / deg:g} deg (+{100 * POSITION_MARGIN:g} % of the range); "
                            f"{hint_angles(values, signal)}", file=sources[signal].path, field=f"column {chosen[signal][j]}")
    qd_max = SPEED_MARGIN * np.asarray(limits.qd_max)
    if all(c in columns for c in QD):
        qd = np.column_stack([columns[c] for c in QD])
        where = first_outside(qd, -qd_max, qd_max)
        if where is not None:
            row, j = where
            if velocity_unit == "rad/s" and first_outside(qd * deg, -qd_max, qd_max) is None:
                hint = "the velocities look like deg/s: pass --velocity-unit deg/s"
            elif side == "joint" and first_outside(np.linalg.solve(T, qd.T).T, -qd_max, qd_max) is None:
                hint = "the velocities look like motor-side rates: pass --side motor"
            else:
                hint = f"check --velocity-unit ({velocity_unit}) and --side ({side})"
            raise Rx90Error(f"row {row}: joint {j + 1} at {qd[row, j] / deg:.6g} deg/s, more than {SPEED_MARGIN:g} x the robot "
                            f"config's qd_max {limits.qd_max[j] / deg:g} deg/s; {hint}", file=sources["velocities"].path,
                            field=f"column {chosen['velocities'][j]}")
    else:
        w = max(1, int(round(SPEED_WINDOW_S * rate)))
        if q.shape[0] > w:
            qd = (q[w:] - q[:-w]) * (rate / w)
            where = first_outside(qd, -qd_max, qd_max)
            if where is not None:
                row, j = where
                raise Rx90Error(f"rows {row}..{row + w}: joint {j + 1} moves at {qd[row, j] / deg:.6g} deg/s, more than "
                                f"{SPEED_MARGIN:g} x the robot config's qd_max {limits.qd_max[j] / deg:g} deg/s: a jump in the "
                                f"angles or a wrong time base ({rate:g} Hz; check --sample-rate or the time column)",
                                file=sources["positions"].path, field=f"column {chosen['positions'][j]}")
    tau = np.column_stack([columns[c] for c in TAU])
    t_max = TORQUE_MARGIN * np.asarray(drive.max_joint_torque)
    where = first_outside(tau, -t_max, t_max)
    if where is not None:
        row, j = where
        signal = "currents" if "currents" in sources else "torques"
        hint = ("check the currents' unit (A) and the config's motor constants" if signal == "currents" else
                "joint-side torques in N·m expected: a log in mN·m, or motor currents passed as --torques?"
                + (" Motor-side torques need --torque-side motor" if torque_side == "joint" else ""))
        raise Rx90Error(f"row {row}: joint {j + 1} torque {tau[row, j]:.6g} N·m, more than {TORQUE_MARGIN:g} x the robot "
                        f"config's max_joint_torque {drive.max_joint_torque[j]:g} N·m; {hint}", file=sources[signal].path,
                        field=f"column {chosen[signal][j]}")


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
    row_word: str = "row"  # what a row is: a .mat field's "sample", a bag's "message"
    notes: dict = field(default_factory=dict)  # how the reader made the table (a bag: topic, time origin, names)

    def where(self, row: int) -> str:
        """'row R' (0-based data row) and, for a CSV file, its line number."""
        if self.first_data_line is None:
            return f"{self.row_word} {row}"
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


def read_mat_signal(source: Source, *, cache: dict, n_samples: int | None = None, joint_counts: Sequence[int] = (N_JOINTS,),
                    time_name: str | None = None, is_time: bool = False) -> LogTable:
    """A ``.mat`` struct field as a log table: one column ``FIELD`` (the time vector, ``is_time``),
    else one column ``FIELD[j]`` per joint j (1-based, as MATLAB counts), one row per sample."""
    if not source.path.is_file():
        raise Rx90Error("file not found" if not source.path.exists() else "is not a file", file=source.path)
    if source.field is None:
        variables = mat_variables(source.path, cache)
        raise Rx90Error("a MATLAB file needs the field to read: FILE.mat:STRUCT.FIELD, e.g. "
                        f"{source.path.name}:rec.act_pos_mot_deg" + (f" (its variables: {', '.join(variables)})" if variables else ""),
                        file=source.path)
    values = read_mat_values(source.path, source.field, cache)
    if is_time:
        frame = pd.DataFrame({source.field: time_vector(values, source.path, source.field)})
    else:
        matrix = samples_by_joints(values, source.path, source.field, n_samples=n_samples, joint_counts=joint_counts,
                                   time_name=time_name)
        frame = pd.DataFrame(matrix, columns=[f"{source.field}[{j + 1}]" for j in range(matrix.shape[1])])
    return LogTable(source.path, frame, {}, None, row_word="sample")


def read_rosbag_table(source: Source, joint_names: Sequence[str] | None) -> LogTable:
    """A bag's JointState topic as a table in the measurement/1 layout: ``t``, ``q1..6``, and
    ``qd1..6``, ``tau1..6`` when the messages carry velocities and efforts (ROS units: rad, rad/s, N·m)."""
    log = read_joint_states(source.path, source.field, joint_names)
    frame = {"t": log.t, **{c: log.position[:, j] for j, c in enumerate(Q)}}
    if log.velocity is not None:
        frame.update({c: log.velocity[:, j] for j, c in enumerate(QD)})
    if log.effort is not None:
        frame.update({c: log.effort[:, j] for j, c in enumerate(TAU)})
    return LogTable(source.path, pd.DataFrame(frame), {}, None, row_word="message", notes=log.notes)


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


def select_columns(table: LogTable, signal: str, items: list[str | int] | None, exclude: Sequence[str] = (),
                   joints: Sequence[int] = tuple(range(1, N_JOINTS + 1))) -> list[str]:
    """The columns of ``signal`` for ``joints`` (1-based) in ``table``: ``items``, else the layout
    names, else the first six numeric columns.

    ``items`` and the numeric columns are six (one per joint, of which those of ``joints`` are
    taken) or, for a subset of joints (link-side encoders), one per joint of ``joints``.
    Numeric: a number column, or one whose cells are numbers but for at most 10 % (a status or
    text column is skipped; a few bad cells are then reported with their row).
    """
    option = "--columns"
    joints = list(joints)
    subset = len(joints) != N_JOINTS
    counts = f"{N_JOINTS} (one per joint)" + (f" or {len(joints)} (one per joint {','.join(map(str, joints))})" if subset else "")
    if items is not None:
        chosen = [_resolve(table, item, option) for item in items]
        twice = sorted({c for c in chosen if chosen.count(c) > 1})
        if twice:
            raise Rx90Error(f"{signal}: column(s) {', '.join(twice)} given for more than one joint; each joint reads a column "
                            "of its own", file=table.path, field=option)
        excluded = [c for c in chosen if c in exclude]
        if excluded:
            raise Rx90Error(f"{signal}: column {excluded[0]!r} is the {excluded[0] if excluded[0] in ('repeat', 'period') else 'time'} "
                            f"column, not a joint signal; choose the joints' columns (e.g. --columns {signal}=1-6)",
                            file=table.path, field=option)
        if len(chosen) == N_JOINTS:
            return [chosen[j - 1] for j in joints]
        if subset and len(chosen) == len(joints):
            return chosen
        raise Rx90Error(f"{signal}: {len(chosen)} columns given ({', '.join(chosen)}), expected {counts}",
                        file=table.path, field=option)
    layout = [LAYOUT[signal][j - 1] for j in joints]
    if all(c in table.frame.columns for c in layout):
        return layout
    present = [c for c in layout if c in table.frame.columns]
    if present and signal != "link-positions":
        missing = [c for c in layout if c not in table.frame.columns]
        raise Rx90Error(f"{signal}: the file has {', '.join(present)} but not {', '.join(missing)}; measurement/1 names six "
                        f"columns {layout[0]}..{layout[-1]} (or choose them with --columns {signal}=...)", file=table.path,
                        field=f"column {missing[0]}")
    numeric = [c for c in table.frame.columns if c not in exclude and _looks_numeric(table.frame[c])]
    if len(numeric) >= N_JOINTS:
        return [numeric[j - 1] for j in joints]
    if subset and len(numeric) == len(joints):
        return numeric
    raise Rx90Error(f"{signal}: the file has {len(numeric)} numeric column(s) ({', '.join(numeric) or 'none'}) besides the "
                    f"time, expected {counts}; choose them with --columns", file=table.path, field=option)


# --------------------------------------------------------------------------------------------
# time base
# --------------------------------------------------------------------------------------------


def check_time(table: LogTable, t: np.ndarray, column: str, repeat: np.ndarray | None = None, *,
               jitter_ok: bool = False, single_precision: bool = False, magnitude: float = 0.0) -> float | None:
    """Sample rate [Hz] of a time column [s] that increases uniformly (per repeat) at the stamps' own
    resolution (:func:`rx90.pipeline.measurements.time_base`: their decimal rounding, float32 or float64
    precision); else an error naming the first irregular row.

    ``jitter_ok`` (no repeats): a time base that increases but not uniformly gives None (to be
    resampled) instead of the error.
    """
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
        base = time_base(t[rows], single_precision=single_precision, magnitude=magnitude)
        if base.precision_limited:
            raise Rx90Error(f"the stamps ({'float32' if single_precision else 'float64'}, up to {magnitude:.6g} s) resolve only "
                            f"{base.resolution:.3g} s, more than a quarter of the {base.step:.3g} s step: they cannot tell the "
                            "samples apart; store the time as float64 (or import without the time column, with --sample-rate)", file=table.path,
                            field=f"column {column}")
        if not base.uniform:
            if jitter_ok and repeat is None:
                return None
            i = base.first_bad
            k = int(rows[i + 1])
            how = ("resample the log first" if repeat is not None else
                   "give --resample linear or cubic (onto a uniform grid at the median step, or at --sample-rate)")
            raise Rx90Error(f"{table.where(k)}: time step {dt[i]:.6g} s, the log's step is {base.step:.6g} s and its stamps "
                            f"resolve {base.resolution:.3g} s: the samples are not uniform (measurement/1 needs one sample rate; "
                            f"{how})", file=table.path, field=f"column {column}")
        rates.append(1.0 / base.step)
    if not rates:
        raise Rx90Error(f"only {t.size} sample(s)", file=table.path, field=f"column {column}")
    rate = float(np.mean(rates))
    if any(abs(r - rate) > UNIFORM_RELATIVE_TOL * rate for r in rates):
        raise Rx90Error(f"the repeats have different sample rates ({min(rates):.6g} to {max(rates):.6g} Hz)", file=table.path,
                        field=column)
    return rate


def on_grid(t: np.ndarray, rate: float, repeat: np.ndarray | None = None) -> np.ndarray:
    """The stamps [s] of a uniform log written exactly on its grid, t_0 + k / rate (per repeat): stamps that
    are uniform at their resolution (rounded, float32) pass into measurement/1 as the clock that made them."""
    out = np.array(t, float)
    groups = [np.arange(t.size)] if repeat is None else [np.flatnonzero(repeat == r) for r in np.unique(repeat)]
    for rows in groups:
        if np.all(np.abs(np.diff(t[rows]) * rate - 1.0) <= 0.1 * UNIFORM_RELATIVE_TOL):
            continue  # uniform in float64 already: unchanged
        out[rows] = t[rows[0]] + np.arange(rows.size) / rate
    return out


def uniform_grid(table: LogTable, t: np.ndarray, column: str, *, rate_hz: float | None, max_gap: float,
                 method: str) -> tuple[np.ndarray, float, dict]:
    """The uniform grid [s] for a jittered, increasing time base, its step [s] and its ``resampled`` record.

    Step h = 1 / ``rate_hz`` if given, else the median step; grid t0 + k h up to the last time.
    A step longer than ``max_gap`` h is an error naming its row and time (interpolating across it
    would invent the motion).
    """
    dt = np.diff(t)
    median = float(np.median(dt))
    step = 1.0 / rate_hz if rate_hz is not None else median
    long = np.flatnonzero(dt > max_gap * step)
    if long.size:
        i = int(long[0])
        raise Rx90Error(f"{table.where(i + 1)}: a gap of {dt[i] * 1e3:.6g} ms between t = {t[i]:.9g} s and {t[i + 1]:.9g} s, "
                        f"{dt[i] / step:.3g} nominal steps of {step * 1e3:.6g} ms, more than --max-gap {max_gap:g} "
                        f"({long.size} such gap{'s' if long.size > 1 else ''}); split the log there or raise --max-gap",
                        file=table.path, field=f"column {column}")
    n = int(np.floor((t[-1] - t[0]) / step * (1.0 + 1e-12) + 1e-9)) + 1
    grid = t[0] + step * np.arange(n)
    record = {
        "method": method,
        "step_ms": step * 1e3,
        "from_steps_ms": {"min": float(dt.min()) * 1e3, "median": median * 1e3, "max": float(dt.max()) * 1e3},
        "max_gap_steps": float(max_gap),
        "samples_in": int(t.size),
        "samples_out": int(n),
    }
    return grid, step, record


def resample_columns(t: np.ndarray, grid: np.ndarray, columns: dict[str, np.ndarray], method: str) -> dict[str, np.ndarray]:
    """Every column (samples at ``t``) interpolated onto ``grid``: ``linear`` (numpy.interp) or
    ``cubic`` (scipy.interpolate.CubicSpline, not-a-knot). Units unchanged."""
    if method == "linear":
        return {name: np.interp(grid, t, values) for name, values in columns.items()}
    from scipy.interpolate import CubicSpline

    names = list(columns)
    stacked = CubicSpline(t, np.column_stack([columns[c] for c in names]), axis=0)(grid)
    return {name: stacked[:, k] for k, name in enumerate(names)}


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


def _experiment_name(experiment: str | None, positions: Source) -> str:
    """``--experiment``, else a Parquet file's ``experiment`` metadata (schema only, no data read), else the file
    stem (a bag: its folder's name)."""
    name = experiment
    path = positions.path
    if name is None and positions.kind == "table" and path.suffix.lower() in _PARQUET_SUFFIXES and path.is_file():
        try:
            name = _parquet_metadata(pq.read_schema(path).metadata).get("experiment")
        except (pa.ArrowException, OSError, ValueError):
            name = None  # reported when the file is read
    name = (path.name if positions.kind == "rosbag" else path.stem) if name is None else str(name)
    if not _NAME.match(name):
        raise Rx90Error(f"{name!r} is not usable as a file name: letters, digits, '_', '-', '.' only", field="--experiment")
    return name


def _read_source(source: Source, signal: str, *, cache: dict, n_samples: int | None, time_name: str | None,
                 link_joints: Sequence[int] | None, joint_names: Sequence[str] | None) -> LogTable:
    if source.kind == "rosbag":
        return read_rosbag_table(source, joint_names)
    if source.kind == "mat":
        counts = (N_JOINTS, len(link_joints)) if signal == "link-positions" and link_joints else (N_JOINTS,)
        return read_mat_signal(source, cache=cache, n_samples=n_samples, joint_counts=counts, time_name=time_name)
    return read_log(source.path)


def run_import(
    *,
    robot_path: str | Path,
    positions: str | Path | None = None,
    torques: str | Path | None = None,
    currents: str | Path | None = None,
    velocities: str | Path | None = None,
    link_positions: str | Path | None = None,
    link_joints: str | None = None,
    references: str | Path | None = None,
    position_errors: str | Path | None = None,
    rosbag: str | Path | None = None,
    topic: str = "/joint_states",
    joint_names: str | None = None,
    columns: Sequence[str] = (),
    time_column: str | None = None,
    time: str | Path | None = None,
    sample_rate: str | float | None = None,
    time_unit: str = "s",
    resample: str = "none",
    max_gap: float = 3.0,
    side: str = "joint",
    torque_side: str | None = None,
    position_unit: str = "rad",
    velocity_unit: str = "rad/s",
    joint_offsets: str | None = None,
    experiment: str | None = None,
    out: str | Path = "artefacts/import",
    force: bool = False,
    command: str = "rx90 import",
) -> ImportResult:
    """Convert controller logs into one measurement/1 file (see the module docstring for every option and unit)."""
    robot_path, out = Path(robot_path), Path(out)
    if positions is None and rosbag is None:
        raise Rx90Error("no positions: give --positions FILE (CSV, Parquet or FILE.mat:STRUCT.FIELD) or --rosbag DIR",
                        field="--positions")
    if positions is not None and rosbag is not None:
        raise Rx90Error("give --positions or --rosbag, not both (a bag's JointState positions are the positions)", field="--rosbag")
    if torques is not None and currents is not None:
        raise Rx90Error("give motor torques (--torques) or motor currents (--currents), not both", field="--currents")
    torque_side = side if torque_side is None else torque_side
    for option, value in (("--side", side), ("--torque-side", torque_side)):
        if value not in ("motor", "joint"):
            raise Rx90Error(f"expected motor or joint, got {value!r}", field=option)
    if resample not in RESAMPLE_METHODS:
        raise Rx90Error(f"expected one of {', '.join(RESAMPLE_METHODS)}, got {resample!r}", field="--resample")
    if not (isinstance(max_gap, (int, float)) and np.isfinite(max_gap) and max_gap >= 1.0):
        raise Rx90Error(f"must be a number of nominal steps >= 1, got {max_gap!r}", field="--max-gap")
    position_factor = parse_unit(position_unit, "angle", "--position-unit")  # [rad per unit]
    velocity_factor = parse_unit(velocity_unit, "angular speed", "--velocity-unit")  # [rad/s per unit]
    time_factor = parse_unit(time_unit, "time", "--time-unit")  # [s per unit]
    column_specs = parse_columns(columns)
    offsets = parse_joint_offsets(joint_offsets, position_factor)
    link = parse_link_joints(link_joints)
    if link is not None and link_positions is None:
        raise Rx90Error("--link-joints names the joints of --link-positions, which is not given", field="--link-joints")
    names = parse_joint_names(joint_names)
    if names is not None and rosbag is None:
        raise Rx90Error("--joint-names maps a ROS bag's joint names; there is no --rosbag", field="--joint-names")
    rate_option = parse_sample_rate(sample_rate)
    time_item = None if time_column is None else parse_column_list(time_column, option="--time-column")
    if time_item is not None and len(time_item) != 1:
        raise Rx90Error(f"expected one column, got {time_column!r}", field="--time-column")
    time_source = None
    if time is not None:
        if time_column is not None:
            raise Rx90Error("give --time (a .mat field) or --time-column (a column of the positions file), not both", field="--time")
        time_source = parse_source(time, "--time")
        if time_source.kind != "mat":
            raise Rx90Error(f"expected a MATLAB field FILE.mat:STRUCT.FIELD, got {str(time)!r}; the time column of a CSV or "
                            "Parquet file is --time-column", field="--time")

    sources: dict[str, Source] = {"positions": Source(Path(rosbag), topic, "rosbag") if rosbag is not None
                                  else parse_source(positions, "--positions")}
    for signal, given in (("torques", torques), ("currents", currents), ("velocities", velocities),
                          ("link-positions", link_positions), ("references", references), ("position-errors", position_errors)):
        if given is not None:
            sources[signal] = parse_source(given, f"--{signal}")
    main_source = sources["positions"]
    name = _experiment_name(experiment, main_source)
    measurement_path = out / f"{name}.parquet"
    summary_path = out / f"{name}.import.json"
    _check_out(out, measurement_path.name)
    arguments = {"positions": None if positions is None else str(positions), "torques": None if torques is None else str(torques),
                 "currents": None if currents is None else str(currents),
                 "velocities": None if velocities is None else str(velocities), "columns": list(columns),
                 "time_column": time_column, "sample_rate": None if sample_rate is None else str(sample_rate), "side": side,
                 "joint_offsets": joint_offsets, "experiment": experiment}
    extended = {"link_positions": link_positions, "link_joints": link_joints, "references": references,
                "position_errors": position_errors, "rosbag": rosbag, "joint_names": joint_names, "time": time,
                "torque_side": None if torque_side == side else torque_side, "position_unit": position_unit,
                "velocity_unit": velocity_unit, "resample": resample, "max_gap": max_gap, "time_unit": time_unit}
    defaults = {"position_unit": "rad", "velocity_unit": "rad/s", "resample": "none", "max_gap": 3.0, "time_unit": "s"}
    arguments.update({k: (v if isinstance(v, (int, float)) else str(v)) for k, v in extended.items()
                      if v is not None and defaults.get(k) != v})  # a CSV import's arguments as before
    if rosbag is not None:
        arguments["topic"] = topic
    inputs = sorted({str(f) for source in [*sources.values(), *([time_source] if time_source else [])] for f in source.files()})
    if not force and summary_path.is_file() and is_up_to_date(measurement_path, inputs, [robot_path], arguments):
        summary = load_json(summary_path)
        return ImportResult(measurement_path, [Path(p) for p in summary.get("figures", [])], summary, skipped=True)

    robot = load_robot(robot_path)
    cache: dict = {}  # a .mat file's contents, read once for all its fields
    time_table = None
    if time_source is not None:
        time_table = read_mat_signal(time_source, cache=cache, is_time=True)
    n_time = None if time_table is None else len(time_table.frame)
    tables: dict[Source, LogTable] = {}
    for signal, source in sources.items():
        if source not in tables:
            tables[source] = _read_source(source, signal, cache=cache, n_samples=n_time,
                                          time_name=None if time_source is None else
                                          time_source.field if time_source.path == source.path else str(time_source),
                                          link_joints=link,
                                          joint_names=names)
    main = tables[main_source]
    n_rows = len(main.frame)
    for signal, source in sources.items():
        if len(tables[source].frame) != n_rows:
            raise Rx90Error(f"{signal} has {len(tables[source].frame)} {tables[source].row_word}s, the positions {main_source} has "
                            f"{n_rows}: the files must hold the same samples", file=source.path)
    if n_time is not None and n_time != n_rows:
        raise Rx90Error(f"has {n_time} samples, the positions {main_source} has {n_rows}: the files must hold the same samples",
                        file=time_source.path, field=time_source.field)
    if n_rows < 2:
        raise Rx90Error(f"only {n_rows} {main.row_word}(s)", file=main_source.path)
    meta = main.metadata
    if meta.get("robot") is not None and str(meta["robot"]) != robot.name:
        raise Rx90Error(f"logged on robot {meta['robot']!r}, but the robot config is {robot.name!r}", file=main_source.path,
                        field="robot")

    # which signal gives the torque: an option, else the positions file's layout columns
    torque_signal = "torques" if torques is not None else "currents" if currents is not None else None
    found_by_layout: list[str] = []
    if torque_signal is None:
        if all(c in main.frame.columns for c in TAU):
            torque_signal, sources["torques"] = "torques", main_source
        elif all(c in main.frame.columns for c in CURRENT):
            torque_signal, sources["currents"] = "currents", main_source
        elif any(c in main.frame.columns for c in TAU + CURRENT):
            layout = TAU if any(c in main.frame.columns for c in TAU) else CURRENT
            missing = [c for c in layout if c not in main.frame.columns]
            raise Rx90Error(f"has {', '.join(c for c in layout if c in main.frame.columns)} but not {', '.join(missing)}: "
                            "measurement/1 needs all six joints' torques (or give --torques FILE with --columns torques=...)",
                            file=main_source.path, field=f"column {missing[0]}")
        else:
            raise Rx90Error("no torques: give --torques FILE (motor or joint torques [N·m]) or --currents FILE (motor currents [A]), "
                            "or a positions file with columns tau1..tau6 or i1..i6", field="--torques")
    if velocities is None and all(c in main.frame.columns for c in QD):
        sources["velocities"] = main_source
    for signal, layout in (("references", QR), ("position-errors", POSITION_ERROR)):
        if signal not in sources and all(c in main.frame.columns for c in layout):
            sources[signal] = main_source
            found_by_layout.append(signal)
    if link_positions is None and any(c in main.frame.columns for c in Q_LINK):
        sources["link-positions"] = main_source
        found_by_layout.append("link-positions")
        link = [j for j, c in enumerate(Q_LINK, start=1) if c in main.frame.columns]
    elif link_positions is not None and link is None:
        link = list(range(1, N_JOINTS + 1))
    for signal in column_specs:
        if signal is not None and signal not in sources:
            raise Rx90Error(f"columns given for {signal}, but there is no --{signal} file", field="--columns")

    # time base
    repeat = numeric_column(main, "repeat").astype(int) if "repeat" in main.frame.columns else None
    if repeat is not None and np.any(numeric_column(main, "repeat") != repeat):
        raise Rx90Error("repeat numbers must be integers", file=main_source.path, field="repeat")
    time_name = None
    time_owner = main
    if time_table is not None:
        time_name, time_owner = time_source.field, time_table
    elif time_item is not None:
        time_name = _resolve(main, time_item[0], "--time-column")
    elif "t" in main.frame.columns:  # a layout file's time, checked against --sample-rate if that is given too
        time_name = "t"
    resampled = None
    time_origin = None
    if time_name is not None:
        stamps = numeric_column(time_owner, time_name)
        magnitude = float(np.max(np.abs(stamps))) * time_factor
        if repeat is None and abs(stamps[0]) * time_factor > EPOCH_S:  # a clock's stamps (epoch): relative to the first,
            time_origin = float(stamps[0]) * time_factor               # in their own unit first, so no digit is lost
            t = (stamps - stamps[0]) * time_factor
        else:
            t = stamps * time_factor
        single = str(time_owner.frame[time_name].dtype) == "float32"
        rate = check_time(time_owner, t, time_name, repeat, jitter_ok=resample != "none", single_precision=single,
                          magnitude=magnitude)
        if rate is not None:
            check_sample_rate(rate, time_unit, file=time_owner.path, field=f"column {time_name}")
            t = on_grid(t, rate, repeat)
        if rate is None:
            if "period" in main.frame.columns:
                raise Rx90Error("a file with a period column is not resampled (periods index the samples)", file=main_source.path,
                                field="--resample")
        elif rate_option is not None and abs(rate - rate_option) > UNIFORM_RELATIVE_TOL * rate_option:
            raise Rx90Error(f"the time column gives {rate:.9g} Hz, --sample-rate says {rate_option:.9g} Hz", file=time_owner.path,
                            field=f"column {time_name}")
        if rate is not None and meta.get("sample_rate_hz") is not None and \
                abs(rate - float(meta["sample_rate_hz"])) > UNIFORM_RELATIVE_TOL * rate:
            raise Rx90Error(f"the time column gives {rate:.9g} Hz, the file's metadata sample_rate_hz {meta['sample_rate_hz']}",
                            file=main_source.path, field=f"column {time_name}")
        time_text = f"{time_source}" if time_table is not None else f"column {time_name!r} of {main_source}"
    else:
        rate = rate_option
        if rate is None and meta.get("sample_rate_hz") is not None:
            rate = parse_sample_rate(meta["sample_rate_hz"])
        if rate is None:
            raise Rx90Error("no time base: give --time-column NAME (seconds, or --time-unit), --time FILE.mat:FIELD or "
                            "--sample-rate HZ", field="--sample-rate")
        if repeat is not None:
            raise Rx90Error("a file with repeats needs its time column (--time-column)", file=main_source.path, field="repeat")
        t = np.arange(n_rows) / rate
        time_text = f"sample rate {rate:g} Hz (t = k / rate)"

    exclude = [c for c in (time_name, "repeat", "period") if c is not None]
    chosen: dict[str, list[str]] = {}
    raw: dict[str, np.ndarray] = {}
    for signal, source in sources.items():
        table = tables[source]
        items = column_specs.get(signal) if signal in found_by_layout else column_specs.get(signal, column_specs.get(None))
        joints = link if signal == "link-positions" else range(1, N_JOINTS + 1)
        chosen[signal] = select_columns(table, signal, items, exclude=exclude if source == main_source else
                                        [c for c in (time_name,) if c is not None and c in table.frame.columns], joints=joints)
        if time_name is not None and source != main_source and time_name in table.frame.columns and time_name not in chosen[signal]:
            t_other = numeric_column(table, time_name)
            if np.abs(t_other - t).max() > UNIFORM_RELATIVE_TOL / (rate or 1.0 / float(np.median(np.diff(t)))):
                k = int(np.argmax(np.abs(t_other - t)))
                raise Rx90Error(f"{table.where(k)}: time {t_other[k]:.9g} s, the positions file has {t[k]:.9g} s: the files "
                                "must hold the same samples", file=source.path, field=f"column {time_name}")
        raw[signal] = np.column_stack([numeric_column(table, c) for c in chosen[signal]])

    signals = list(sources)
    for a_index, first in enumerate(signals):
        for second in signals[a_index + 1:]:
            shared = [c for c in chosen[first] if c in chosen[second]] if sources[first] == sources[second] else []
            if shared:
                raise Rx90Error(f"{first} and {second} would both read column(s) {', '.join(shared)}: name each signal's columns, "
                                f"e.g. --columns {first}=... --columns {second}=...", file=sources[first].path, field="--columns")

    # units, then thesis 2.3 and 2.6: motor side -> joint side; then the controller's zero
    T = robot.gear_matrix
    motor = side == "motor"

    def joint_side(values: np.ndarray, factor: float) -> np.ndarray:
        """Angles or rates in the log's unit and side -> joint side, SI (q = T^-1 phi on the motor side)."""
        values = values * factor
        return np.linalg.solve(T, values.T).T if motor else values

    q = joint_side(raw["positions"], position_factor) + offsets
    if torque_signal == "currents":
        tau = robot.motor_torque_from_current(raw["currents"])
    else:
        tau = raw["torques"] @ T if torque_side == "motor" else raw["torques"]
    columns_out: dict[str, np.ndarray] = {}
    columns_out.update({c: q[:, j] for j, c in enumerate(Q)})
    columns_out.update({c: tau[:, j] for j, c in enumerate(TAU)})
    if "velocities" in raw:
        qd = joint_side(raw["velocities"], velocity_factor)
        columns_out.update({c: qd[:, j] for j, c in enumerate(QD)})
    if "link-positions" in raw:  # link-side encoders: joint side by nature, only the joints that have them
        for k, j in enumerate(link):
            columns_out[Q_LINK[j - 1]] = raw["link-positions"][:, k] * position_factor + offsets[j - 1]
    if "references" in raw:
        qr = joint_side(raw["references"], position_factor) + offsets
        columns_out.update({c: qr[:, j] for j, c in enumerate(QR)})
    if "position-errors" in raw:  # a difference of angles: no offset
        e = joint_side(raw["position-errors"], position_factor)
        columns_out.update({c: e[:, j] for j, c in enumerate(POSITION_ERROR)})
    carried = [c for signal in found_by_layout for c in chosen[signal]]
    joint_side_extras = [(QDD, 0.0)] if not motor else []
    for layout_names, shift in joint_side_extras:
        if all(c in main.frame.columns for c in layout_names):
            values = np.column_stack([numeric_column(main, c) for c in layout_names]) + shift
            columns_out.update({c: values[:, j] for j, c in enumerate(layout_names)})
            carried += layout_names
    integer_columns = {}
    for c in ("period", "repeat", *TEMPERATURE):
        if c in main.frame.columns and c != time_name:
            values = numeric_column(main, c)
            if c in ("period", "repeat"):
                integer_columns[c] = values.astype(int)
            else:
                columns_out[c] = values
            carried.append(c)
    if rate is None:  # jittered time stamps onto a uniform grid, every signal by the same method
        grid, step, resampled = uniform_grid(time_owner, t, time_name, rate_hz=rate_option, max_gap=float(max_gap),
                                             method=resample)
        columns_out = resample_columns(t, grid, columns_out, resample)
        t, rate, n_rows = grid, (1.0 / step if rate_option is None else rate_option), grid.size
        check_sample_rate(rate, time_unit, file=time_owner.path, field=f"column {time_name}")
    check_plausible(robot, columns_out, rate, sources=sources, chosen=chosen, position_unit=position_unit,
                    velocity_unit=velocity_unit, side=side, torque_side=torque_side, offsets=offsets,
                    offsets_given=joint_offsets is not None)
    df = pd.DataFrame({"t": t, **columns_out, **integer_columns})

    import_meta = {
        "sources": {s: str(p) for s, p in sources.items()},
        "columns": chosen,
        "side": side,
        "torque_side": torque_side if torque_signal == "torques" else None,
        "torque": "motor currents, T^T K i (thesis 2.6)" if torque_signal == "currents"
        else ("motor torques, T^T tau_m (thesis 2.3)" if torque_side == "motor" else "joint torques"),
        "position_unit": position_unit,
        "velocity_unit": velocity_unit,
        "joint_offsets_rad": offsets.tolist(),
        "time": time_text,
        "time_unit": time_unit,
        "carried_columns": carried,
    }
    if time_origin is not None:
        import_meta["time_origin_s"] = time_origin
    if main.notes:
        import_meta["source_notes"] = main.notes
    extra = {k: meta[k] for k in CARRIED_METADATA if k in meta}
    extra.update({"robot": robot.name, "experiment": name,
                  "sample_rate_hz": rate, "import": import_meta})
    if link is not None and "link-positions" in raw:
        extra["link_joints"] = list(link)
    if resampled is not None:
        extra["resampled"] = resampled
    provenance = Provenance.new(MEASUREMENT.id, command, arguments, inputs=inputs, configs=[robot_path], extra=extra)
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
        "torque_side": import_meta["torque_side"],
        "torque_from": torque_signal,
        "columns": chosen,
        "time": time_text,
        "resampled": resampled,
        "joint_offsets_rad": offsets.tolist(),
        "q_range_rad": [[float(df[c].min()), float(df[c].max())] for c in Q],
        "tau_rms_Nm": [float(np.sqrt(np.mean(df[c].to_numpy() ** 2))) for c in TAU],
        "velocities": "velocities" in raw,
        "link_joints": extra.get("link_joints"),
        "references": "references" in raw,
        "position_errors": "position-errors" in raw,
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
