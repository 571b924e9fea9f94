"""Readers for controller logs that are not tables: MATLAB ``.mat`` fields and ROS 2 ``JointState`` bags.

Used by :mod:`rx90.pipeline.import_log` (the ``rx90 import`` stage), which turns what they return
into its log tables and does every unit, side and time-base conversion itself; nothing here
converts units.

MATLAB: a signal is one numeric field of a struct, addressed by its dotted path
(``rec.act_pos_mot_deg``), in a v5 file (``scipy.io.loadmat(squeeze_me=True, struct_as_record=False)``)
or a v7.3 file (HDF5, read with h5py; MATLAB stores arrays transposed there, which the
orientation rule below absorbs). A joint signal is a matrix with the samples along one axis and
the joints along the other: the samples axis is the one as long as the time vector (when there
is one), else the joints axis is the one with as many entries as joints are expected (6, or the
number of link-side joints); a shape that fits both ways, or neither, is refused.

ROS 2: the ``sensor_msgs/msg/JointState`` messages of one topic of a bag (rosbag2, SQLite or
MCAP), read with the ``rosbags`` library: time from each message's ``header.stamp`` (the bag's
receive time when every stamp is zero), relative to the first message [s]; ``position`` [rad],
``velocity`` [rad/s], ``effort`` [N·m], as ROS defines them, mapped to joints 1..6 by name
(``--joint-names``, else the names ending in 1..6 in that order), each message by its own names.

Bad input is one :class:`~rx90.errors.Rx90Error` naming the file and the field (or the topic and
the message).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rx90.errors import Rx90Error

JOINT_STATE = "sensor_msgs/msg/JointState"
_TRAILING_NUMBER = re.compile(r"(\d+)$")


# --------------------------------------------------------------------------------------------
# MATLAB .mat
# --------------------------------------------------------------------------------------------


def _shape_text(shape: Sequence[int]) -> str:
    return " × ".join(str(s) for s in shape) if len(shape) else "a scalar"


def _v5_fields(node: Any) -> list[str] | None:
    """The field names of a v5 struct (or the variables of the file), else None."""
    from scipy.io.matlab import mat_struct

    if isinstance(node, dict):
        return [k for k in node if not k.startswith("__")]
    if isinstance(node, mat_struct):
        return list(node._fieldnames)
    return None


def _describe_v5(node: Any) -> str:
    from scipy.io.matlab import mat_struct

    if isinstance(node, np.ndarray) and node.dtype == object and node.size and isinstance(node.flat[0], mat_struct):
        return f"a struct array of {node.size} elements"
    if isinstance(node, np.ndarray):
        return f"an array of shape {_shape_text(node.shape)}"
    if isinstance(node, str):
        return "text"
    return f"a {type(node).__name__}"


def _numeric(values: Any, path: Path, name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.dtype.kind not in "iuf":
        what = "text" if array.dtype.kind in "US" else "logical" if array.dtype.kind == "b" else \
            "complex" if array.dtype.kind == "c" else "a cell array or struct"
        raise Rx90Error(f"holds {what}, expected numbers", file=path, field=name)
    return array.astype(float)


def _load_v5(path: Path, cache: dict) -> dict:
    key = ("v5", path.resolve())
    if key not in cache:
        from scipy.io import loadmat

        try:
            cache[key] = loadmat(path, squeeze_me=True, struct_as_record=False)
        except (ValueError, TypeError, OSError, NotImplementedError, EOFError) as exc:
            raise Rx90Error(f"not a readable MATLAB file ({' '.join(str(exc).split()) or type(exc).__name__})", file=path) from None
    return cache[key]


def mat_variables(path: Path, cache: dict) -> list[str]:
    """The top-level variable names of a .mat file (v5 or v7.3)."""
    import h5py

    if h5py.is_hdf5(path):
        with h5py.File(path, "r") as handle:
            return [k for k in handle.keys() if not k.startswith("#")]
    return _v5_fields(_load_v5(path, cache)) or []


def read_mat_values(path: str | Path, name: str, cache: dict) -> np.ndarray:
    """The numeric array at the dotted struct path ``name`` of a .mat file (v5 or v7.3), as floats.

    ``cache`` (a dict, one per import) keeps a v5 file's contents between fields. A missing field
    is an error listing the fields that exist at that level; a struct, text or cell is refused.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise Rx90Error("file not found" if not path.exists() else "is not a file", file=path)
    parts = name.split(".")
    if not all(parts):
        raise Rx90Error("empty name in the struct path (expected e.g. rec.act_pos_mot_deg)", file=path, field=name)
    if h5py.is_hdf5(path):  # MATLAB v7.3
        try:
            with h5py.File(path, "r") as handle:
                node: Any = handle
                for depth, part in enumerate(parts):
                    where = ".".join(parts[:depth])
                    if not isinstance(node, h5py.Group):
                        raise Rx90Error(f"{where} is an array of shape {_shape_text(node.shape)}, not a struct: it has no field "
                                        f"{part!r}", file=path, field=name)
                    names = [k for k in node.keys() if not k.startswith("#")]
                    if part not in names:
                        raise Rx90Error(f"no field {part!r} in {where or 'the file'}; {'it' if where else 'the file'} has "
                                        f"{', '.join(names) or 'none'}", file=path, field=name)
                    node = node[part]
                if isinstance(node, h5py.Group):
                    raise Rx90Error(f"is a struct (fields {', '.join(k for k in node.keys() if not k.startswith('#'))}), not an "
                                    "array of numbers: name one of its fields", file=path, field=name)
                matlab_class = node.attrs.get("MATLAB_class", b"")
                matlab_class = matlab_class.decode() if isinstance(matlab_class, bytes) else str(matlab_class)
                if matlab_class in ("char", "cell", "struct", "logical", "function_handle"):
                    raise Rx90Error(f"holds a MATLAB {matlab_class}, expected numbers", file=path, field=name)
                values = node[()]
        except OSError as exc:
            raise Rx90Error(f"not a readable MATLAB v7.3 (HDF5) file ({exc})", file=path) from None
        return _numeric(values, path, name)
    node = _load_v5(path, cache)
    for depth, part in enumerate(parts):
        where = ".".join(parts[:depth])
        names = _v5_fields(node)
        if names is None:
            raise Rx90Error(f"{where} is {_describe_v5(node)}, not a struct: it has no field {part!r}", file=path, field=name)
        if part not in names:
            raise Rx90Error(f"no field {part!r} in {where or 'the file'}; {'it' if where else 'the file'} has "
                            f"{', '.join(names) or 'none'}", file=path, field=name)
        node = node[part] if isinstance(node, dict) else getattr(node, part)
    fields = _v5_fields(node)
    if fields is not None:
        raise Rx90Error(f"is a struct (fields {', '.join(fields)}), not an array of numbers: name one of its fields",
                        file=path, field=name)
    if isinstance(node, np.ndarray) and node.dtype == object:
        raise Rx90Error(f"is {_describe_v5(node)}, expected an array of numbers", file=path, field=name)
    return _numeric(node, path, name)


def time_vector(values: np.ndarray, path: Path, name: str) -> np.ndarray:
    """A time field as a vector (a 1 × n or n × 1 matrix is one)."""
    vector = np.squeeze(values)
    if vector.ndim != 1 or vector.size < 2:
        raise Rx90Error(f"has shape {_shape_text(values.shape)}, expected a vector of sample times [s]", file=path, field=name)
    return vector


def samples_by_joints(values: np.ndarray, path: Path, name: str, *, n_samples: int | None,
                      joint_counts: Sequence[int], time_name: str | None = None) -> np.ndarray:
    """A joint signal (samples, joints), whichever way the file holds it (see the module docstring).

    ``n_samples``: the length of the time vector (None without one); ``joint_counts``: the
    numbers of joints the signal may have (6, or 6 and the number of link-side joints).
    """
    shape = values.shape
    expected = " or ".join(str(k) for k in sorted(set(joint_counts)))
    if values.ndim != 2:
        raise Rx90Error(f"has shape {_shape_text(shape)}, expected a matrix of {expected} joints × samples (either way round)",
                        file=path, field=name)
    if n_samples is not None:
        sample_axes = [axis for axis in (0, 1) if shape[axis] == n_samples]
        if len(sample_axes) == 2:
            raise Rx90Error(f"has shape {_shape_text(shape)}: both axes are as long as the time vector {time_name} "
                            f"({n_samples} samples), so joints and samples cannot be told apart", file=path, field=name)
        if not sample_axes:
            raise Rx90Error(f"has shape {_shape_text(shape)}, but the time vector {time_name} has {n_samples} samples: no axis "
                            "matches it (the signals must hold the same samples)", file=path, field=name)
        joint_axis = 1 - sample_axes[0]
    else:
        joint_axes = [axis for axis in (0, 1) if shape[axis] in joint_counts]
        if len(joint_axes) == 2:
            raise Rx90Error(f"has shape {_shape_text(shape)}: either axis could be the joints; give the time vector (--time "
                            "FILE.mat:FIELD) so the samples axis is known", file=path, field=name)
        if not joint_axes:
            raise Rx90Error(f"has shape {_shape_text(shape)}: neither axis has {expected} joints", file=path, field=name)
        joint_axis = joint_axes[0]
    if shape[joint_axis] not in joint_counts:
        samples = f" (the time vector {time_name} has {n_samples} samples)" if n_samples is not None else ""
        raise Rx90Error(f"has shape {_shape_text(shape)}: {shape[joint_axis]} joints{samples}, expected {expected}", file=path,
                        field=name)
    return values if joint_axis == 1 else values.T


# --------------------------------------------------------------------------------------------
# ROS 2 bags
# --------------------------------------------------------------------------------------------


@dataclass
class JointStateLog:
    """The JointState messages of one topic, joints in the order 1..6.

    ``t`` [s] from the first message; ``position`` [rad], ``velocity`` [rad/s] and ``effort``
    [N·m] (messages, 6) as ROS defines them, ``velocity``/``effort`` None when the messages carry
    none; ``notes``: where the times came from, the names mapped to each joint.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray | None
    effort: np.ndarray | None
    notes: dict = field(default_factory=dict)


def joint_order(names: Sequence[str], joint_names: Sequence[str] | None, *, where: str) -> list[int]:
    """Indices into ``names`` of joints 1..6: ``joint_names`` (joint 1 first), else the names ending in 1..6."""
    names = list(names)
    if len(set(names)) != len(names):
        raise Rx90Error(f"{where}: repeated joint names {names}", field="--joint-names")
    if joint_names is not None:
        missing = [n for n in joint_names if n not in names]
        if missing:
            raise Rx90Error(f"{where}: no joint {missing[0]!r}; the messages name {', '.join(names)}", field="--joint-names")
        return [names.index(n) for n in joint_names]
    by_number: dict[int, str] = {}
    for name in names:
        match = _TRAILING_NUMBER.search(name)
        if match is None or not 1 <= int(match.group(1)) <= 6 or int(match.group(1)) in by_number:
            by_number = {}
            break
        by_number[int(match.group(1))] = name
    if sorted(by_number) != list(range(1, 7)):
        raise Rx90Error(f"{where}: cannot tell joints 1..6 from the names {', '.join(names)} (expected six names ending in 1..6); "
                        "give --joint-names with six names, joint 1 first", field="--joint-names")
    return [names.index(by_number[j]) for j in range(1, 7)]


def read_joint_states(path: str | Path, topic: str, joint_names: Sequence[str] | None = None) -> JointStateLog:
    """The ``sensor_msgs/msg/JointState`` messages of ``topic`` in the ROS 2 bag folder ``path``."""
    from rosbags.rosbag2 import Reader, ReaderError
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise Rx90Error("not found (expected a ROS 2 bag folder with metadata.yaml)", file=path, field="--rosbag")
    label = f"topic {topic}"
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError, ValueError, KeyError) as exc:
        raise Rx90Error(f"not a readable ROS 2 bag ({' '.join(str(exc).split()) or type(exc).__name__})", file=path,
                        field="--rosbag") from None
    try:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:
            topics = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            raise Rx90Error(f"no topic {topic!r}; the bag has {', '.join(topics) or 'no topics'}", file=path, field="--topic")
        wrong = [c.msgtype for c in connections if c.msgtype != JOINT_STATE]
        if wrong:
            raise Rx90Error(f"{label} carries {wrong[0]}, expected {JOINT_STATE}", file=path, field="--topic")
        typestore = get_typestore(Stores.ROS2_HUMBLE)  # JointState is the same message in every ROS 2 release
        stamps, received, rows_q, rows_qd, rows_tau = [], [], [], [], []
        orders: dict[tuple[str, ...], list[int]] = {}
        first_names: tuple[str, ...] | None = None
        has_velocity = has_effort = None
        try:
            for k, (connection, timestamp, raw) in enumerate(reader.messages(connections=connections)):
                msg = typestore.deserialize_cdr(raw, connection.msgtype)
                where = f"{label}, message {k}"
                names = tuple(msg.name)
                if names not in orders:
                    orders[names] = joint_order(names, joint_names, where=where)
                order = orders[names]
                first_names = names if first_names is None else first_names
                n = len(names)
                if len(msg.position) != n:
                    raise Rx90Error(f"{where}: {len(msg.position)} positions for {n} joint names", file=path, field="--topic")
                if has_velocity is None:
                    has_velocity, has_effort = len(msg.velocity) > 0, len(msg.effort) > 0
                for values, has, what in ((msg.velocity, has_velocity, "velocities"), (msg.effort, has_effort, "efforts")):
                    if len(values) != (n if has else 0):
                        raise Rx90Error(f"{where}: {len(values)} {what} for {n} joint names (message 0 has "
                                        f"{n if has else 0})", file=path, field="--topic")
                stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
                received.append(int(timestamp))
                rows_q.append(np.asarray(msg.position, float)[order])
                if has_velocity:
                    rows_qd.append(np.asarray(msg.velocity, float)[order])
                if has_effort:
                    rows_tau.append(np.asarray(msg.effort, float)[order])
        except (ReaderError, ValueError, KeyError, AssertionError) as exc:  # a truncated or corrupt message
            raise Rx90Error(f"cannot read the messages of {label} ({' '.join(str(exc).split()) or type(exc).__name__})",
                            file=path, field="--topic") from None
    finally:
        reader.close()
    if len(stamps) < 2:
        raise Rx90Error(f"{label} has {len(stamps)} message(s), expected a log", file=path, field="--topic")
    use_stamps = any(stamps)
    ns = np.asarray(stamps if use_stamps else received, dtype=np.int64)
    t = (ns - ns[0]).astype(float) * 1e-9
    order = orders[first_names]
    notes = {
        "topic": topic,
        "time": "header.stamp" if use_stamps else "the bag's receive time (every header.stamp is zero)",
        "time_origin_ns": int(ns[0]),
        "joint_names": [first_names[i] for i in order],
        "messages": len(stamps),
    }
    return JointStateLog(t, np.vstack(rows_q), np.vstack(rows_qd) if has_velocity else None,
                         np.vstack(rows_tau) if has_effort else None, notes)
