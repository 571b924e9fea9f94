"""Versioned artefacts: Parquet tables, HDF5 arrays, JSON documents and figures, with provenance.

Every artefact records who made it and from what (see ``shared/DESIGN.md``, section "Artefacts"):

=================  ======================================================================
key                content
=================  ======================================================================
``rx90.schema``    ``name/major`` (e.g. ``measurement/1``); readers refuse another name or
                   another major version
``rx90.version``   the rx90 version that wrote the file
``rx90.code``      SHA-256 (hex) over the rx90 package's own ``*.py`` sources that wrote the
                   file (:func:`code_digest`; absent in older files = unknown code)
``rx90.command``   the producing command (e.g. ``rx90 fit-friction``)
``rx90.arguments`` JSON object: the command's arguments
``rx90.inputs``    JSON object: input file -> SHA-256 (hex)
``rx90.config``    JSON object: config file -> SHA-256 (hex), or ``null``
``rx90.created``   creation time, ISO-8601 UTC
``rx90.extra``     JSON object: free metadata (robot, experiment, sample_rate_hz, ...)
``rx90.figures``   JSON object: figure file (same folder) -> SHA-256 (hex), for the figures
                   this run wrote there before this artefact (optional; absent = none)
=================  ======================================================================

Where the keys live depends on the format, chosen by the file suffix:

* ``.parquet`` / ``.pq``: Parquet key-value metadata (values are strings; the JSON ones are JSON);
* ``.h5`` / ``.hdf5`` / ``.hdf``: attributes of the HDF5 root group (same strings);
* ``.json``: top-level keys of the JSON object, with the JSON values inlined;
* anything else (figures): a JSON sidecar ``<name>.rx90.json`` next to the file.

All writes are atomic (:func:`atomic_write`): the file is written under a hidden temporary name in
the target folder, flushed to disk, then renamed onto the final name, so an interrupted run never
leaves a half-written artefact there. :func:`is_up_to_date` gives make-style skipping based on the
recorded content hashes, the code's among them: the package version stays the same through
editable-install development, so an artefact made by other rx90 code is never taken as up to date.
Nothing in this module knows any physics.

Figures belong to their artefact: :func:`save_figure` remembers (in this process) the hash of each
figure it writes, and every artefact written afterwards with a provenance into the same folder
records those hashes under ``rx90.figures``. :func:`is_up_to_date` then refuses to skip when a
recorded figure is missing or differs (e.g. an interrupted run replaced some figures before it could
replace the artefact), so a rerun recomputes instead of reporting "up to date" beside figures from
another input. When it does skip, it touches the output (make-style: the target becomes newer than
its prerequisites, so ``make`` stops re-running an up-to-date stage).

JSON here is Python's JSON: non-finite floats are written as ``NaN``/``Infinity`` so that they
round-trip exactly.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import secrets
import sys
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

import rx90
from rx90 import __version__
from rx90.errors import ArtefactError
from rx90.schemas import ALL as ALL_SCHEMAS

__all__ = [
    "SCHEMAS",
    "Provenance",
    "atomic_write",
    "code_digest",
    "describe",
    "is_up_to_date",
    "load_hdf5",
    "load_hdf5_attrs",
    "load_json",
    "load_table",
    "parse_schema",
    "read_provenance",
    "save_figure",
    "save_hdf5",
    "save_json",
    "save_sidecar",
    "save_table",
    "sha256_file",
    "sidecar_path",
    "to_jsonable",
]

#: Artefact schema registry: schema name -> the major version this rx90 reads and writes, derived
#: from the declarations in :mod:`rx90.schemas`.
SCHEMAS: dict[str, int] = {schema.name: schema.major for schema in ALL_SCHEMAS}

PathLike = str | os.PathLike[str]
#: Files given either as a list of paths (recorded under their normalised path) or as a mapping
#: name -> path (recorded under the name).
FileSet = Sequence[PathLike] | Mapping[str, PathLike]

PARQUET_SUFFIXES = (".parquet", ".pq")
HDF5_SUFFIXES = (".h5", ".hdf5", ".hdf")
JSON_SUFFIXES = (".json",)
SIDECAR_SUFFIX = ".rx90.json"

_PREFIX = "rx90."
KEY_SCHEMA = "rx90.schema"
KEY_VERSION = "rx90.version"
KEY_CODE = "rx90.code"
KEY_COMMAND = "rx90.command"
KEY_ARGUMENTS = "rx90.arguments"
KEY_INPUTS = "rx90.inputs"
KEY_CONFIG = "rx90.config"
KEY_CREATED = "rx90.created"
KEY_EXTRA = "rx90.extra"
KEY_FIGURES = "rx90.figures"
_JSON_KEYS = (KEY_ARGUMENTS, KEY_INPUTS, KEY_CONFIG, KEY_EXTRA, KEY_FIGURES)
_OPTIONAL_JSON_KEYS = (KEY_EXTRA, KEY_FIGURES)  # older files lack them: read as {}
_TEXT_KEYS = (KEY_SCHEMA, KEY_VERSION, KEY_CODE, KEY_COMMAND, KEY_CREATED)
_OPTIONAL_TEXT_KEYS = (KEY_CODE,)  # older files lack it: read as ""

_HASH_CHUNK = 1 << 20  # bytes read at a time when hashing
_COMPRESS_MIN_ELEMENTS = 256  # HDF5 datasets at least this large are gzip-compressed


# --------------------------------------------------------------------------------------------
# JSON helpers and hashing
# --------------------------------------------------------------------------------------------


def to_jsonable(value: Any) -> Any:
    """Return a copy of ``value`` made of plain JSON types (dict, list, str, int, float, bool, None).

    numpy arrays become (nested) lists, numpy scalars Python scalars, tuples lists, paths strings,
    datetimes ISO-8601 strings. Mapping keys must be strings.

    Raises
    ------
    TypeError
        For anything without an obvious JSON form (complex numbers, arbitrary objects, non-text
        mapping keys).
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, (int, float)):
        return value
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise TypeError(f"JSON object keys must be text, got {key!r} ({type(key).__name__})")
            out[str(key)] = to_jsonable(item)
        return out
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (list, tuple)):
        return [to_jsonable(item) for item in value]
    if isinstance(value, os.PathLike):
        return Path(value).as_posix()
    if isinstance(value, datetime):
        return value.isoformat()
    raise TypeError(f"value {value!r} of type {type(value).__name__} is not JSON-serialisable")


def _dumps(value: Any, *, pretty: bool = False) -> str:
    """JSON text of ``value`` (after :func:`to_jsonable`); compact unless ``pretty``."""
    if pretty:
        return json.dumps(to_jsonable(value), indent=2) + "\n"
    return json.dumps(to_jsonable(value), separators=(",", ":"))


def sha256_file(path: PathLike) -> str:
    """SHA-256 of the file's bytes, as 64 lowercase hex digits.

    Raises
    ------
    ArtefactError
        When the file does not exist or cannot be read.
    """
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            while chunk := handle.read(_HASH_CHUNK):
                digest.update(chunk)
    except FileNotFoundError:
        raise ArtefactError("file does not exist", file=path) from None
    except IsADirectoryError:
        raise ArtefactError("is a directory, expected a file", file=path) from None
    except OSError as exc:
        raise ArtefactError(f"cannot read file ({exc.strerror or exc})", file=path) from None
    return digest.hexdigest()


def _package_digest(package_dir: PathLike) -> str:
    """SHA-256 over every ``*.py`` under ``package_dir`` (``__pycache__`` left out), as 64 hex digits.

    The files are taken in the order of their POSIX paths relative to ``package_dir``; each one
    contributes its relative path and the SHA-256 of its bytes, so a changed, added, removed or
    renamed source file changes the digest, and the package's location does not.
    """
    root = Path(package_dir)
    sources = sorted(
        (path.relative_to(root).as_posix(), path)
        for path in root.rglob("*.py")
        if "__pycache__" not in path.relative_to(root).parts and path.is_file()
    )
    digest = hashlib.sha256()
    for relative, path in sources:
        digest.update(f"{relative}\0{sha256_file(path)}\n".encode())
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 of the code of this rx90 (its package's ``*.py`` sources), computed once per process.

    Recorded as ``rx90.code`` in every artefact's provenance; :func:`is_up_to_date` refuses an
    artefact made by other code.
    """
    return _package_digest(Path(rx90.__file__).parent)


def _file_key(path: PathLike) -> str:
    """The key under which a file given by path is recorded: its normalised path, as given."""
    return Path(os.path.normpath(os.fspath(path))).as_posix()


def _hash_files(files: FileSet | None) -> dict[str, str]:
    """Map each file (key: name, or normalised path) to its SHA-256."""
    if not files:
        return {}
    if isinstance(files, Mapping):
        return {str(name): sha256_file(path) for name, path in files.items()}
    if isinstance(files, (str, os.PathLike)):
        files = [files]
    return {_file_key(path): sha256_file(path) for path in files}


# --------------------------------------------------------------------------------------------
# Schemas and provenance
# --------------------------------------------------------------------------------------------


class _NoProvenanceError(ArtefactError):
    """A readable file that carries no rx90 provenance (describe() still summarises it)."""


def parse_schema(schema: str) -> tuple[str, int]:
    """Split ``"name/major"`` (or ``"name/major.minor"``) into ``(name, major)``.

    A bare registered name (``"friction"``) stands for its current major in :data:`SCHEMAS`.

    Raises
    ------
    ValueError
        For a malformed string or an unregistered bare name.
    """
    if not isinstance(schema, str) or not schema.strip():
        raise ValueError(f"schema must be a non-empty string like 'friction/1', got {schema!r}")
    name, sep, version = schema.strip().partition("/")
    if not sep:
        if name not in SCHEMAS:
            raise ValueError(f"unknown schema {name!r}; known: {', '.join(sorted(SCHEMAS))}")
        return name, SCHEMAS[name]
    major_text = version.split(".", 1)[0]
    if not name or not major_text.isdigit():
        raise ValueError(f"schema must look like 'name/major', got {schema!r}")
    return name, int(major_text)


def _utc_now_iso() -> str:
    """Current time as ISO-8601 UTC (honours ``SOURCE_DATE_EPOCH`` for reproducible files)."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch and epoch.strip().isdigit():
        moment = datetime.fromtimestamp(int(epoch), tz=timezone.utc)
    else:
        moment = datetime.now(timezone.utc)
    return moment.isoformat(timespec="seconds").replace("+00:00", "Z")


@dataclass
class Provenance:
    """Who made an artefact, from what, and when; plus free metadata.

    Attributes
    ----------
    schema:
        ``name/major``, e.g. ``"measurement/1"``.
    rx90_version:
        Version of rx90 that wrote the file.
    code_sha256:
        :func:`code_digest` of the rx90 that wrote the file; ``""`` when unknown (older files).
    command:
        The producing command, e.g. ``"rx90 fit-friction"``.
    arguments:
        The command's arguments (JSON-serialisable).
    inputs:
        Input file (normalised path, or name) -> SHA-256 hex.
    config_sha256:
        Config file (normalised path, or name) -> SHA-256 hex, or ``None`` when no config was used.
    created:
        Creation time, ISO-8601 UTC.
    extra:
        Free metadata (robot, experiment, sample_rate_hz, Fourier coefficients, ...). numpy arrays
        are stored as (nested) lists.
    figures:
        Figure file name (in the artefact's folder) -> SHA-256 hex: the figures written with this
        artefact. Filled in when the artefact is saved (see the module docstring).

    All dict fields are normalised with :func:`to_jsonable` on construction, so a provenance
    compares equal to itself after a write/read round trip.
    """

    schema: str
    rx90_version: str
    command: str
    arguments: dict[str, Any] = field(default_factory=dict)
    inputs: dict[str, str] = field(default_factory=dict)
    config_sha256: dict[str, str] | None = None
    created: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    figures: dict[str, str] = field(default_factory=dict)
    code_sha256: str = ""

    def __post_init__(self) -> None:
        parse_schema(self.schema)  # fail early on a malformed schema
        self.arguments = to_jsonable(dict(self.arguments or {}))
        self.inputs = to_jsonable(dict(self.inputs or {}))
        self.config_sha256 = (
            None if self.config_sha256 is None else to_jsonable(dict(self.config_sha256))
        )
        self.extra = to_jsonable(dict(self.extra or {}))
        self.figures = to_jsonable(dict(self.figures or {}))

    @classmethod
    def new(
        cls,
        schema: str,
        command: str,
        arguments: Mapping[str, Any] | None = None,
        *,
        inputs: FileSet = (),
        configs: FileSet = (),
        extra: Mapping[str, Any] | None = None,
    ) -> Provenance:
        """Provenance for an artefact about to be written now, hashing its input and config files.

        Parameters
        ----------
        schema:
            ``"name/major"``, or a bare registered name (its current major is used).
        command:
            The producing command.
        arguments:
            The command's arguments (JSON-serialisable; paths become strings).
        inputs, configs:
            Paths (recorded under their normalised path) or a mapping name -> path.
        extra:
            Free metadata (JSON-serialisable; numpy arrays become lists).

        Raises
        ------
        ArtefactError
            When an input or config file does not exist or cannot be read.
        """
        name, major = parse_schema(schema)
        config_hashes = _hash_files(configs)
        return cls(
            schema=f"{name}/{major}",
            rx90_version=__version__,
            code_sha256=code_digest(),
            command=command,
            arguments=dict(arguments or {}),
            inputs=_hash_files(inputs),
            config_sha256=config_hashes or None,
            created=_utc_now_iso(),
            extra=dict(extra or {}),
        )

    @property
    def schema_name(self) -> str:
        """The schema's name, e.g. ``"measurement"``."""
        return parse_schema(self.schema)[0]

    @property
    def schema_major(self) -> int:
        """The schema's major version."""
        return parse_schema(self.schema)[1]

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-serialisable dict (field names as keys)."""
        return asdict(self)

    def to_metadata(self) -> dict[str, str]:
        """The ``rx90.*`` keys with string values (JSON for the structured ones)."""
        return {
            KEY_SCHEMA: self.schema,
            KEY_VERSION: self.rx90_version,
            KEY_CODE: self.code_sha256,
            KEY_COMMAND: self.command,
            KEY_ARGUMENTS: _dumps(self.arguments),
            KEY_INPUTS: _dumps(self.inputs),
            KEY_CONFIG: _dumps(self.config_sha256),
            KEY_CREATED: self.created,
            KEY_EXTRA: _dumps(self.extra),
            **({KEY_FIGURES: _dumps(self.figures)} if self.figures else {}),
        }

    def to_json_keys(self) -> dict[str, Any]:
        """The ``rx90.*`` keys with JSON values inlined (for JSON documents and sidecars)."""
        return {
            KEY_SCHEMA: self.schema,
            KEY_VERSION: self.rx90_version,
            KEY_CODE: self.code_sha256,
            KEY_COMMAND: self.command,
            KEY_ARGUMENTS: self.arguments,
            KEY_INPUTS: self.inputs,
            KEY_CONFIG: self.config_sha256,
            KEY_CREATED: self.created,
            KEY_EXTRA: self.extra,
            **({KEY_FIGURES: self.figures} if self.figures else {}),
        }

    @classmethod
    def from_metadata(
        cls, metadata: Mapping[str, Any], *, file: PathLike | None = None, json_encoded: bool = True
    ) -> Provenance:
        """Rebuild a provenance from ``rx90.*`` keys.

        Parameters
        ----------
        metadata:
            Key -> value. With ``json_encoded`` (Parquet, HDF5) the structured values are JSON
            strings; without it (JSON documents) they are already decoded.
        file:
            The file they came from, for error messages.

        Raises
        ------
        ArtefactError
            When a key is missing or a value is malformed; the message names the key.
        """
        if KEY_SCHEMA not in metadata:
            raise _NoProvenanceError(
                "has no rx90.schema metadata: not an rx90 artefact", file=file, field=KEY_SCHEMA
            )
        values: dict[str, Any] = {}
        for key in _TEXT_KEYS:
            if key not in metadata:
                if key in _OPTIONAL_TEXT_KEYS:
                    values[key] = ""
                    continue
                raise ArtefactError("missing provenance metadata", file=file, field=key)
            value = metadata[key]
            if not isinstance(value, str):
                raise ArtefactError(
                    f"provenance value must be text, got {type(value).__name__}", file=file, field=key
                )
            values[key] = value
        for key in _JSON_KEYS:
            if key not in metadata:
                if key in _OPTIONAL_JSON_KEYS:
                    values[key] = {}
                    continue
                raise ArtefactError("missing provenance metadata", file=file, field=key)
            value = metadata[key]
            if json_encoded:
                try:
                    value = json.loads(value)
                except (TypeError, ValueError) as exc:
                    raise ArtefactError(
                        f"provenance value is not valid JSON ({exc})", file=file, field=key
                    ) from None
            allowed_null = key == KEY_CONFIG
            if not (isinstance(value, dict) or (allowed_null and value is None)):
                expected = "a JSON object or null" if allowed_null else "a JSON object"
                raise ArtefactError(
                    f"provenance value must be {expected}, got {type(value).__name__}",
                    file=file,
                    field=key,
                )
            values[key] = value
        for key in (KEY_INPUTS, KEY_CONFIG, KEY_FIGURES):
            hashes = values[key] or {}
            if not all(isinstance(v, str) for v in hashes.values()):
                raise ArtefactError("file hashes must be hex strings", file=file, field=key)
        try:
            parse_schema(values[KEY_SCHEMA])
            if "/" not in values[KEY_SCHEMA]:
                raise ValueError("no major version")
        except ValueError:
            raise ArtefactError(
                f"malformed schema {values[KEY_SCHEMA]!r}, expected 'name/major'",
                file=file,
                field=KEY_SCHEMA,
            ) from None
        return cls(
            schema=values[KEY_SCHEMA],
            rx90_version=values[KEY_VERSION],
            code_sha256=values[KEY_CODE],
            command=values[KEY_COMMAND],
            arguments=values[KEY_ARGUMENTS],
            inputs=values[KEY_INPUTS],
            config_sha256=values[KEY_CONFIG],
            created=values[KEY_CREATED],
            extra=values[KEY_EXTRA],
            figures=values[KEY_FIGURES],
        )


#: Figures written by :func:`save_figure` in this process: folder -> {file name: SHA-256}.
_FIGURES_WRITTEN: dict[Path, dict[str, str]] = {}


def _folder_key(path: Path) -> Path:
    return Path(os.path.abspath(path.parent))


def _with_figures(provenance: Provenance, final: Path) -> Provenance:
    """``provenance`` plus the figures this process wrote into ``final``'s folder (a copy; the
    caller's object is left as it is)."""
    written = _FIGURES_WRITTEN.get(_folder_key(final))
    if not written or final.name.endswith(SIDECAR_SUFFIX):  # a sidecar is its own file's provenance
        return provenance
    merged = {**provenance.figures, **{name: sha for name, sha in written.items() if name != final.name}}
    return Provenance(**{**provenance.to_dict(), "figures": merged})


def _check_schema(provenance: Provenance, expected: str, file: PathLike) -> None:
    """Refuse an artefact whose schema name or major version differs from ``expected``."""
    want_name, want_major = parse_schema(expected)
    got_name, got_major = parse_schema(provenance.schema)
    if got_name != want_name:
        raise ArtefactError(
            f"is a {got_name} artefact (schema {provenance.schema}), "
            f"expected {want_name} (schema {want_name}/{want_major})",
            file=file,
            field=KEY_SCHEMA,
        )
    if got_major > want_major:
        raise ArtefactError(
            f"written by a newer rx90: schema {got_name}/{got_major}, "
            f"this reader supports {want_name}/{want_major}; upgrade rx90",
            file=file,
            field=KEY_SCHEMA,
        )
    if got_major < want_major:
        raise ArtefactError(
            f"written by an older rx90: schema {got_name}/{got_major}, "
            f"this reader supports {want_name}/{want_major}; re-run the command that made it",
            file=file,
            field=KEY_SCHEMA,
        )


def _check_file(path: Path) -> None:
    """Refuse a path that does not exist or is not a regular file."""
    if not path.exists():
        raise ArtefactError("artefact does not exist", file=path)
    if not path.is_file():
        raise ArtefactError("is not a file", file=path)


# --------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------


def _fsync_path(path: Path, *, directory: bool = False) -> None:
    """Flush a file (or, best effort, a directory entry) to disk."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        if directory:
            return  # e.g. Windows cannot open directories; the rename is still atomic
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


@contextmanager
def atomic_write(path: PathLike) -> Iterator[Path]:
    """Context manager yielding a temporary path to write; on success it becomes ``path``.

    The temporary file ``.<name>.tmp-<pid>-<random><suffix>`` lives in the target folder (created
    if needed), so the final ``os.replace`` is an atomic rename on the same file system; it keeps
    the final suffix so writers that infer the format from it still work. On success the file is
    fsync'ed and renamed onto ``path``. On any exception (including KeyboardInterrupt) the
    temporary file is removed and ``path`` is left exactly as it was (absent, or the older file).

    Raises
    ------
    ArtefactError
        When the folder cannot be created, the body wrote no file, or the rename fails.
    """
    final = Path(path)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArtefactError(
            f"cannot create the output folder ({exc.strerror or exc})", file=final.parent
        ) from None
    temporary = final.parent / f".{final.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}{final.suffix}"
    try:
        yield temporary
        if not temporary.is_file():
            raise ArtefactError("the writer produced no file", file=final)
        _fsync_path(temporary)
        try:
            os.replace(temporary, final)
        except OSError as exc:
            raise ArtefactError(f"cannot write ({exc.strerror or exc})", file=final) from None
    except BaseException:
        try:
            temporary.unlink(missing_ok=True)
        except OSError:
            pass  # nothing more we can do; the original error matters more
        raise
    _fsync_path(final.parent, directory=True)


# --------------------------------------------------------------------------------------------
# Parquet tables
# --------------------------------------------------------------------------------------------


def save_table(path: PathLike, df: pd.DataFrame, provenance: Provenance) -> Path:
    """Write ``df`` as a Parquet file (zstd) with the provenance as key-value metadata, atomically.

    Returns the final path.
    """
    if not isinstance(df, pd.DataFrame):
        raise TypeError(f"save_table expects a pandas DataFrame, got {type(df).__name__}")
    if not isinstance(provenance, Provenance):
        raise TypeError(f"save_table expects a Provenance, got {type(provenance).__name__}")
    final = Path(path)
    provenance = _with_figures(provenance, final)
    table = pa.Table.from_pandas(df)
    metadata = dict(table.schema.metadata or {})
    metadata.update({k.encode(): v.encode() for k, v in provenance.to_metadata().items()})
    table = table.replace_schema_metadata(metadata)
    with atomic_write(final) as temporary:
        pq.write_table(table, temporary, compression="zstd")
    return final


def _read_parquet_metadata(path: Path) -> dict[str, str]:
    """The ``rx90.*`` key-value metadata of a Parquet file (values decoded as UTF-8 text)."""
    try:
        schema = pq.read_schema(path)
    except (pa.ArrowException, OSError, ValueError):
        raise ArtefactError("not a readable Parquet file (truncated or corrupt?)", file=path) from None
    raw = schema.metadata or {}
    out: dict[str, str] = {}
    for key, value in raw.items():
        text_key = key.decode("utf-8", errors="replace")
        if text_key.startswith(_PREFIX):
            try:
                out[text_key] = value.decode("utf-8")
            except UnicodeDecodeError:
                raise ArtefactError("metadata is not UTF-8 text", file=path, field=text_key) from None
    return out


def _first_bad_row(values: np.ndarray) -> tuple[int, int] | None:
    """(position of the first non-finite entry, how many there are), or None."""
    bad = ~np.isfinite(values)
    if not bad.any():
        return None
    return int(np.flatnonzero(bad)[0]), int(bad.sum())


def _check_numeric_column(df: pd.DataFrame, column: str, path: Path) -> None:
    """Refuse a column that is not numeric or has NaN/inf, naming the first bad row."""
    series = df[column]
    if isinstance(series, pd.DataFrame):
        raise ArtefactError("column name is duplicated", file=path, field=column)
    dtype = series.dtype
    if pd.api.types.is_bool_dtype(dtype) or not pd.api.types.is_numeric_dtype(dtype):
        raise ArtefactError(f"column must be numeric, got dtype {dtype}", file=path, field=column)
    if pd.api.types.is_complex_dtype(dtype):
        values = series.to_numpy()
    else:
        values = series.to_numpy(dtype=np.float64, na_value=np.nan)
    found = _first_bad_row(values)
    if found is not None:
        row, count = found
        shown = "missing" if pd.isna(series.iloc[row]) else repr(values[row])
        raise ArtefactError(
            f"non-finite value ({shown}) at row {row} (0-based); {count} bad row(s) in total",
            file=path,
            field=column,
        )


def load_table(
    path: PathLike,
    schema: str,
    required_columns: Sequence[str] = (),
    numeric_columns: Sequence[str] = (),
) -> tuple[pd.DataFrame, Provenance]:
    """Read a Parquet artefact, checking its schema, columns and numeric content.

    Parameters
    ----------
    path:
        The Parquet file.
    schema:
        The schema this reader supports, ``"friction/1"`` or a bare registered name.
    required_columns:
        Columns that must be present (all missing ones are named).
    numeric_columns:
        Columns that must be numeric and finite where present (list them in ``required_columns``
        too to require them); the first NaN/inf is named with its row.

    Returns
    -------
    (DataFrame, Provenance)

    Raises
    ------
    ArtefactError
        Missing, unreadable (truncated/corrupt), of another schema or major version, lacking
        columns, or with non-numeric or non-finite values.
    """
    file = Path(path)
    provenance = _table_provenance(file, schema)
    try:
        df = pq.read_table(file).to_pandas()
    except (pa.ArrowException, OSError, ValueError):
        raise ArtefactError("not a readable Parquet file (truncated or corrupt?)", file=file) from None
    columns = [str(c) for c in df.columns]
    _check_required_columns(columns, required_columns, provenance, file)
    for column in numeric_columns:
        if column in columns:
            _check_numeric_column(df, column, file)
    return df, provenance


def _table_provenance(file: Path, schema: str) -> Provenance:
    """The provenance of a Parquet artefact, its file and schema checked."""
    _check_file(file)
    provenance = Provenance.from_metadata(_read_parquet_metadata(file), file=file)
    _check_schema(provenance, schema, file)
    return provenance


def _check_required_columns(columns: Sequence[str], required: Sequence[str], provenance: Provenance, file: Path) -> None:
    missing = [c for c in required if c not in columns]
    if missing:
        raise ArtefactError(
            f"missing required column(s) {', '.join(missing)} for a {provenance.schema} table",
            file=file,
            field=", ".join(missing),
        )


def table_columns(path: PathLike, schema: str, required_columns: Sequence[str] = ()) -> tuple[list[str], Provenance]:
    """The column names and provenance of a Parquet artefact, checked as :func:`load_table` checks
    them, without reading its data (read the columns needed with :func:`read_columns`)."""
    file = Path(path)
    provenance = _table_provenance(file, schema)
    try:
        columns = [str(c) for c in pq.read_schema(file).names if not str(c).startswith("__index_level_")]
    except (pa.ArrowException, OSError, ValueError):
        raise ArtefactError("not a readable Parquet file (truncated or corrupt?)", file=file) from None
    _check_required_columns(columns, required_columns, provenance, file)
    return columns, provenance


def read_columns(path: PathLike, columns: Sequence[str]) -> np.ndarray:
    """(rows, len(columns)) float64 of some columns of a Parquet table, read one column at a time (a
    long log is never held whole, nor as a DataFrame); a non-numeric value reads as NaN."""
    file = Path(path)
    try:
        handle = pq.ParquetFile(file)
        out = np.empty((handle.metadata.num_rows, len(columns)))
        for k, name in enumerate(columns):
            values = handle.read(columns=[name]).column(0).to_numpy(zero_copy_only=False)
            if values.dtype == object:
                values = pd.to_numeric(pd.Series(values), errors="coerce").to_numpy(float)
            elif values.dtype.kind not in "biuf":
                values = np.full(out.shape[0], np.nan)
            out[:, k] = values
            del values
    except (pa.ArrowException, OSError, ValueError):
        raise ArtefactError("not a readable Parquet file (truncated or corrupt?)", file=file) from None
    return out


# --------------------------------------------------------------------------------------------
# HDF5 arrays
# --------------------------------------------------------------------------------------------


def _check_hdf5_name(name: Any, where: str) -> str:
    """A dataset/group name: non-empty text without '/'."""
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"invalid HDF5 name {name!r} in {where or '/'}: use non-empty text without '/'")
    return name


def _write_hdf5_tree(group: h5py.Group, arrays: Mapping[str, Any], where: str) -> None:
    """Write nested mappings as groups and everything else as datasets."""
    for name, value in arrays.items():
        _check_hdf5_name(name, where)
        location = f"{where}/{name}" if where else name
        if isinstance(value, Mapping):
            _write_hdf5_tree(group.create_group(name, track_order=True), value, location)
            continue
        array = np.asarray(value)
        if array.dtype.kind == "U":
            group.create_dataset(name, data=array.astype(object), dtype=h5py.string_dtype())
            continue
        if array.dtype.kind not in "biufcS":
            raise TypeError(
                f"HDF5 dataset {location!r}: cannot store dtype {array.dtype} "
                "(use numbers, booleans or text)"
            )
        options: dict[str, Any] = {}
        if array.ndim > 0 and array.size >= _COMPRESS_MIN_ELEMENTS and array.dtype.kind in "biufc":
            options = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
        group.create_dataset(name, data=array, **options)


def _attr_value(value: Any, location: str, key: str) -> Any:
    """An attribute value HDF5 can store (text, numbers, arrays of them)."""
    if isinstance(value, str):
        return value
    array = np.asarray(value)
    if array.dtype.kind == "U":
        return array.astype(object) if array.ndim else str(array)
    if array.dtype.kind not in "biufcS":
        raise TypeError(f"HDF5 attribute {key!r} of {location!r}: cannot store {type(value).__name__}")
    return array if array.ndim else array[()]


def _write_hdf5_attrs(root: h5py.File, attrs: Mapping[str, Any]) -> None:
    """Root attributes (plain values) and per-object attributes (mapping values keyed by path)."""
    for key, value in attrs.items():
        if isinstance(value, Mapping):
            location = key.strip("/")
            target = root if not location else root.get(location)
            if target is None:
                raise ValueError(f"HDF5 attrs for {key!r}: no such dataset or group")
            items = value.items()
        else:
            location, target, items = "", root, [(key, value)]
        for attr_key, attr_value in items:
            if not isinstance(attr_key, str) or (target is root and attr_key.startswith(_PREFIX)):
                raise ValueError(f"HDF5 attribute name {attr_key!r} is invalid or reserved")
            target.attrs[attr_key] = _attr_value(attr_value, location or "/", attr_key)


def save_hdf5(
    path: PathLike,
    arrays: Mapping[str, Any],
    provenance: Provenance,
    attrs: Mapping[str, Any] | None = None,
) -> Path:
    """Write arrays to an HDF5 file with the provenance as root attributes, atomically.

    Parameters
    ----------
    path:
        Target file (``.h5``).
    arrays:
        Name -> array (anything ``np.asarray`` takes: numbers, booleans, text) or a nested mapping
        (an HDF5 group). Datasets of at least 256 elements are gzip-compressed.
    provenance:
        Written to the root attributes under the ``rx90.*`` keys.
    attrs:
        Extra attributes: a plain value is a root attribute (``{"method": "ltv"}``); a mapping value
        gives the attributes of the dataset or group at that path (``{"ltv/A": {"units": "1/s"}}``).
        Read them back with :func:`load_hdf5_attrs`.

    Returns the final path.
    """
    if not isinstance(provenance, Provenance):
        raise TypeError(f"save_hdf5 expects a Provenance, got {type(provenance).__name__}")
    if not isinstance(arrays, Mapping):
        raise TypeError(f"save_hdf5 expects a mapping of arrays, got {type(arrays).__name__}")
    final = Path(path)
    provenance = _with_figures(provenance, final)
    with atomic_write(final) as temporary:
        with h5py.File(temporary, "w", track_order=True) as handle:
            for key, value in provenance.to_metadata().items():
                handle.attrs[key] = value
            _write_hdf5_tree(handle, arrays, "")
            if attrs:
                _write_hdf5_attrs(handle, attrs)
    return final


def _decode_attr(value: Any) -> Any:
    """An HDF5 attribute as a plain Python/numpy value (bytes decoded to text)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray) and value.dtype.kind == "O":
        return np.array([_decode_attr(v) for v in value.ravel()]).reshape(value.shape)
    return value


def _open_hdf5(path: Path) -> h5py.File:
    """Open an HDF5 file for reading, turning h5py's errors into one clear ArtefactError."""
    try:
        return h5py.File(path, "r")
    except (OSError, ValueError, RuntimeError):
        raise ArtefactError("not a readable HDF5 file (truncated or corrupt?)", file=path) from None


def _read_hdf5_provenance(handle: h5py.File, path: Path) -> Provenance:
    """The provenance stored in the root attributes."""
    try:
        metadata = {
            key: _decode_attr(handle.attrs[key]) for key in handle.attrs if key.startswith(_PREFIX)
        }
    except (OSError, KeyError, RuntimeError, ValueError):
        raise ArtefactError("not a readable HDF5 file (truncated or corrupt?)", file=path) from None
    return Provenance.from_metadata(metadata, file=path)


def _read_hdf5_tree(group: h5py.Group) -> dict[str, Any]:
    """Groups as nested dicts, datasets as numpy arrays (text as ``str`` arrays)."""
    out: dict[str, Any] = {}
    for name, item in group.items():
        if isinstance(item, h5py.Group):
            out[name] = _read_hdf5_tree(item)
        elif isinstance(item, h5py.Dataset):
            if h5py.check_string_dtype(item.dtype) is not None:
                out[name] = np.asarray(item.asstr()[()], dtype=str)
            else:
                out[name] = np.asarray(item[()])
    return out


def load_hdf5(
    path: PathLike, schema: str, required: Sequence[str] = ()
) -> tuple[dict[str, Any], Provenance]:
    """Read an HDF5 artefact, checking its schema and required datasets.

    Parameters
    ----------
    path:
        The HDF5 file.
    schema:
        The schema this reader supports, ``"ltv/1"`` or a bare registered name.
    required:
        Dataset (or group) paths that must exist, e.g. ``"A"`` or ``"ltv/A"``.

    Returns
    -------
    (nested dict of numpy arrays, Provenance)

    Raises
    ------
    ArtefactError
        Missing, unreadable (truncated/corrupt), of another schema or major version, or lacking a
        required dataset.
    """
    file = Path(path)
    _check_file(file)
    handle = _open_hdf5(file)
    with handle:
        provenance = _read_hdf5_provenance(handle, file)
        _check_schema(provenance, schema, file)
        missing = [name for name in required if name.strip("/") not in handle]
        if missing:
            raise ArtefactError(
                f"missing required dataset(s) {', '.join(missing)} for a {provenance.schema} file",
                file=file,
                field=", ".join(missing),
            )
        try:
            arrays = _read_hdf5_tree(handle)
        except (OSError, KeyError, RuntimeError, ValueError):
            raise ArtefactError(
                "not a readable HDF5 file (truncated or corrupt?)", file=file
            ) from None
    return arrays, provenance


def load_hdf5_attrs(path: PathLike) -> dict[str, dict[str, Any]]:
    """Non-provenance attributes of every object: ``{"/": root attrs, "ltv/A": {...}, ...}``.

    Objects without attributes are left out.
    """
    file = Path(path)
    _check_file(file)
    out: dict[str, dict[str, Any]] = {}
    with _open_hdf5(file) as handle:
        try:
            root = {k: _decode_attr(v) for k, v in handle.attrs.items() if not k.startswith(_PREFIX)}
            if root:
                out["/"] = root

            def visit(name: str, item: Any) -> None:
                if item.attrs:
                    out[name] = {k: _decode_attr(v) for k, v in item.attrs.items()}

            handle.visititems(visit)
        except (OSError, KeyError, RuntimeError, ValueError):
            raise ArtefactError("not a readable HDF5 file (truncated or corrupt?)", file=file) from None
    return out


# --------------------------------------------------------------------------------------------
# JSON documents, sidecars and figures
# --------------------------------------------------------------------------------------------


def save_json(path: PathLike, obj: Any, provenance: Provenance | None = None) -> Path:
    """Write ``obj`` as indented JSON, atomically (``*.truth.json``, summaries).

    With a ``provenance``, ``obj`` must be a mapping; the ``rx90.*`` keys are added at its top
    level (the names ``rx90.*`` are then reserved). numpy values are converted as in
    :func:`to_jsonable`. Returns the final path.
    """
    document = to_jsonable(obj)
    final = Path(path)
    if provenance is not None:
        provenance = _with_figures(provenance, final)
        if not isinstance(document, dict):
            raise TypeError("save_json with a provenance needs a mapping at the top level")
        reserved = [k for k in document if k.startswith(_PREFIX)]
        if reserved:
            raise ValueError(f"keys {reserved} are reserved for provenance")
        document = {**provenance.to_json_keys(), **document}
    text = _dumps(document, pretty=True)
    with atomic_write(final) as temporary:
        temporary.write_text(text, encoding="utf-8")
    return final


def _read_json_document(path: Path) -> Any:
    """Parse a JSON file, turning I/O and syntax errors into ArtefactError."""
    _check_file(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ArtefactError("not a readable JSON file (not UTF-8 text)", file=path) from None
    except OSError as exc:
        raise ArtefactError(f"cannot read file ({exc.strerror or exc})", file=path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ArtefactError(
            f"not a readable JSON file (truncated or corrupt?): {exc.msg} at line {exc.lineno} "
            f"column {exc.colno}",
            file=path,
        ) from None


def _json_provenance(document: Any, path: Path) -> Provenance:
    """Provenance embedded in a JSON document's top-level ``rx90.*`` keys."""
    if not isinstance(document, dict):
        raise _NoProvenanceError(
            "has no rx90.schema metadata: not an rx90 artefact", file=path, field=KEY_SCHEMA
        )
    metadata = {k: v for k, v in document.items() if k.startswith(_PREFIX)}
    return Provenance.from_metadata(metadata, file=path, json_encoded=False)


def load_json(path: PathLike, schema: str | None = None) -> Any:
    """Read a JSON document written by :func:`save_json`.

    The ``rx90.*`` provenance keys, if any, are removed from the returned object (read them with
    :func:`read_provenance`). With ``schema``, the document must carry provenance of that schema.

    Raises
    ------
    ArtefactError
        Missing, not valid JSON, or (with ``schema``) without or of another schema.
    """
    file = Path(path)
    document = _read_json_document(file)
    if schema is not None:
        try:
            provenance = _json_provenance(document, file)
        except _NoProvenanceError:
            raise ArtefactError(f"has no rx90.schema metadata: not an rx90 artefact (expected a {schema} file)",
                                file=file, field=KEY_SCHEMA) from None
        _check_schema(provenance, schema, file)
    if isinstance(document, dict):
        document = {k: v for k, v in document.items() if not k.startswith(_PREFIX)}
    return document


def sidecar_path(path: PathLike) -> Path:
    """The JSON sidecar that carries the provenance of a file without its own metadata."""
    final = Path(path)
    return final.with_name(final.name + SIDECAR_SUFFIX)


def save_sidecar(path: PathLike, provenance: Provenance) -> Path:
    """Write the provenance of ``path`` to its sidecar (:func:`sidecar_path`), atomically."""
    return save_json(sidecar_path(path), {}, provenance)


def save_figure(
    path: PathLike, fig: Any, provenance: Provenance | None = None, **savefig_kwargs: Any
) -> Path:
    """Save a matplotlib figure atomically (format from the suffix), with an optional sidecar.

    matplotlib is imported here, and the headless Agg backend selected unless pyplot is already
    in use. Any stale sidecar is removed before the figure is replaced, so a figure is never
    paired with another run's provenance. The figure's hash is remembered, so the artefacts
    written after it into the same folder record it (``rx90.figures``, module docstring).
    Returns the final path.
    """
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    final = Path(path)
    savefig_kwargs.setdefault("format", final.suffix.lstrip(".").lower() or "png")
    sidecar = sidecar_path(final)
    if provenance is not None:
        sidecar.unlink(missing_ok=True)
    with atomic_write(final) as temporary:
        fig.savefig(temporary, **savefig_kwargs)
    _FIGURES_WRITTEN.setdefault(_folder_key(final), {})[final.name] = sha256_file(final)
    if provenance is not None:
        save_sidecar(final, provenance)
    return final


# --------------------------------------------------------------------------------------------
# Provenance of any artefact, up-to-date checks, description
# --------------------------------------------------------------------------------------------


def _kind(path: Path) -> str:
    """``parquet``, ``hdf5``, ``json`` or ``other``, from the suffix."""
    suffix = path.suffix.lower()
    if suffix in PARQUET_SUFFIXES:
        return "parquet"
    if suffix in HDF5_SUFFIXES:
        return "hdf5"
    if suffix in JSON_SUFFIXES:
        return "json"
    return "other"


def read_provenance(path: PathLike) -> Provenance:
    """The provenance of any artefact, by suffix (Parquet, HDF5, JSON, or else its sidecar).

    Raises
    ------
    ArtefactError
        Missing, unreadable, or without provenance.
    """
    file = Path(path)
    kind = _kind(file)
    _check_file(file)
    if kind == "parquet":
        return Provenance.from_metadata(_read_parquet_metadata(file), file=file)
    if kind == "hdf5":
        with _open_hdf5(file) as handle:
            return _read_hdf5_provenance(handle, file)
    if kind == "json":
        return _json_provenance(_read_json_document(file), file)
    sidecar = sidecar_path(file)
    if not sidecar.is_file():
        raise _NoProvenanceError(f"has no provenance sidecar {sidecar.name}", file=file)
    return _json_provenance(_read_json_document(sidecar), sidecar)


def is_up_to_date(
    output_path: PathLike,
    inputs: FileSet,
    configs: FileSet = (),
    arguments: Mapping[str, Any] | None = None,
    *,
    touch: bool = True,
) -> bool:
    """Make-style check: may the stage that writes ``output_path`` be skipped?

    True when the output exists and its provenance is readable, its schema major is the current
    one (:data:`SCHEMAS`), it was written by this rx90 code (its ``rx90.code`` equals
    :func:`code_digest`; an artefact without the key is not up to date, as rx90's version does not
    change with its code in an editable install), the recorded input and config hashes equal those
    of the current files (same keys: normalised paths as given, or the mapping's names), — when
    ``arguments`` is given — the recorded arguments equal it, and every figure recorded with it
    (``rx90.figures``) is still there with the recorded hash. A missing input gives False (the
    stage then reports it).

    With ``touch`` (the default), an output found up to date gets its modification time set to
    now, as ``make`` expects of a target that is current: a prerequisite touched without a change
    of content then re-runs the stage once (which skips), not at every later ``make``.
    """
    try:
        provenance = read_provenance(output_path)
        name, major = parse_schema(provenance.schema)
        if name in SCHEMAS and SCHEMAS[name] != major:
            return False
        if provenance.code_sha256 != code_digest():
            return False
        if provenance.inputs != _hash_files(inputs):
            return False
        if (provenance.config_sha256 or {}) != _hash_files(configs):
            return False
        if arguments is not None and provenance.arguments != json.loads(_dumps(dict(arguments))):
            return False
        folder = Path(output_path).parent
        for name, digest in provenance.figures.items():
            figure = folder / name
            if not figure.is_file() or sha256_file(figure) != digest:
                return False
    except (ArtefactError, ValueError):
        return False
    if touch:
        try:
            os.utime(output_path, None)
        except OSError:
            pass  # a read-only output is still up to date; make may then re-run the stage once more
    return True


def _finite_or_none(value: Any) -> float | None:
    """A float statistic, or None when it is NaN/inf (keeps describe() strict JSON)."""
    number = float(value)
    return number if np.isfinite(number) else None


def _describe_table(path: Path) -> dict[str, Any]:
    """Rows and per-column dtype, null count and (numeric columns) min/max/mean."""
    try:
        df = pq.read_table(path).to_pandas()
    except (pa.ArrowException, OSError, ValueError):
        raise ArtefactError("not a readable Parquet file (truncated or corrupt?)", file=path) from None
    columns = []
    for name in df.columns:
        series = df[name]
        entry: dict[str, Any] = {"name": str(name), "dtype": str(series.dtype)}
        entry["nulls"] = int(series.isna().sum())
        dtype = series.dtype
        if (
            pd.api.types.is_numeric_dtype(dtype)
            and not pd.api.types.is_bool_dtype(dtype)
            and not pd.api.types.is_complex_dtype(dtype)
        ):
            values = series.to_numpy(dtype=np.float64, na_value=np.nan)
            finite = values[np.isfinite(values)]
            entry["non_finite"] = int(values.size - finite.size)
            if finite.size:
                entry.update(
                    min=_finite_or_none(finite.min()),
                    max=_finite_or_none(finite.max()),
                    mean=_finite_or_none(finite.mean()),
                )
            else:
                entry.update(min=None, max=None, mean=None)
        columns.append(entry)
    return {"rows": int(len(df)), "columns": columns}


def _describe_hdf5(handle: h5py.File) -> dict[str, Any]:
    """Dataset paths with shapes and dtypes, and group paths."""
    datasets: list[dict[str, Any]] = []
    groups: list[str] = []

    def visit(name: str, item: Any) -> None:
        if isinstance(item, h5py.Dataset):
            kind = "str" if h5py.check_string_dtype(item.dtype) is not None else str(item.dtype)
            datasets.append({"name": name, "shape": list(item.shape), "dtype": kind})
        elif isinstance(item, h5py.Group):
            groups.append(name)

    handle.visititems(visit)
    return {"datasets": datasets, "groups": groups}


def describe(path: PathLike) -> dict[str, Any]:
    """JSON-serialisable description of an artefact, for ``rx90 artefacts show``.

    Keys: ``path``, ``format`` (parquet | hdf5 | json | other), ``size_bytes``, ``schema`` and
    ``provenance`` (None for a file without rx90 metadata), and ``contents``: Parquet — rows and
    columns (dtype, nulls, min/max/mean of numeric columns); HDF5 — datasets (name, shape, dtype)
    and groups; JSON — top-level keys.

    Raises
    ------
    ArtefactError
        Missing or unreadable (truncated/corrupt) file.
    """
    file = Path(path)
    _check_file(file)
    kind = _kind(file)
    try:
        provenance: Provenance | None = read_provenance(file)
    except _NoProvenanceError:
        provenance = None
    contents: dict[str, Any]
    if kind == "parquet":
        contents = _describe_table(file)
    elif kind == "hdf5":
        with _open_hdf5(file) as handle:
            contents = _describe_hdf5(handle)
    elif kind == "json":
        document = load_json(file)
        contents = (
            {"keys": list(document)} if isinstance(document, dict) else {"type": type(document).__name__}
        )
    else:
        contents = {}
    description = {
        "path": file.as_posix(),
        "format": kind,
        "size_bytes": file.stat().st_size,
        "schema": None if provenance is None else provenance.schema,
        "provenance": None if provenance is None else provenance.to_dict(),
        "contents": contents,
    }
    return json.loads(json.dumps(description))
