"""Every artefact schema in one place: name, major version, columns or datasets, metadata keys.

See ``shared/DESIGN.md`` ("Artefacts"). Each artefact an rx90 stage writes or reads is declared
here once, as a frozen :class:`Schema`; stages and readers use the constants (``MEASUREMENT.id`` is
``"measurement/1"``) instead of spelling the strings, and :data:`rx90.artefacts.SCHEMAS` (the
registry readers check majors against) is derived from :data:`ALL`.

``required``/``optional`` are the columns of a table (Parquet), the datasets of an HDF5 file or
the top-level keys of a JSON document; ``metadata`` the keys of the provenance ``extra`` that rx90
itself reads back (writers may record more, free metadata such as summaries of the run). params/1's
metadata is declared completely and written with :meth:`Schema.extra` and read with
:meth:`Schema.meta`, which refuse an undeclared key, so a misspelt key is a programming error, not
a silently missing value. Declaring a key does not make it mandatory: older files that lack one
still read (``meta`` returns the default). Nothing here does I/O or physics.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ALL",
    "DIAGNOSIS",
    "FLEXIBILITY",
    "FRICTION",
    "KINEMATICS",
    "LTV",
    "MEASUREMENT",
    "PARAMS",
    "PROGRAM",
    "SIMULATION",
    "STRIBECK",
    "SVD",
    "SWEEP",
    "TRACKING",
    "TRAJECTORY",
    "TRUTH",
    "VALIDATION",
    "Schema",
    "by_name",
]

_JOINTS = range(1, 7)
_Q = tuple(f"q{j}" for j in _JOINTS)
_QD = tuple(f"qd{j}" for j in _JOINTS)
_QDD = tuple(f"qdd{j}" for j in _JOINTS)
_TAU = tuple(f"tau{j}" for j in _JOINTS)
_CURRENT = tuple(f"i{j}" for j in _JOINTS)
_TEMPERATURE = tuple(f"temperature{j}" for j in _JOINTS)
_QR = tuple(f"qr{j}" for j in _JOINTS)
_Q_LINK = tuple(f"q_link{j}" for j in _JOINTS)
_POSITION_ERROR = tuple(f"e{j}" for j in _JOINTS)


@dataclass(frozen=True)
class Schema:
    """One artefact schema: ``name/major``, its file kind, columns/datasets/keys and metadata keys.

    ``kind`` is ``"table"`` (Parquet), ``"hdf5"`` or ``"json"``.
    """

    name: str
    major: int
    kind: str
    required: tuple[str, ...] = ()
    optional: tuple[str, ...] = ()
    metadata: tuple[str, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("table", "hdf5", "json"):
            raise ValueError(f"schema {self.name}: kind must be table, hdf5 or json, got {self.kind!r}")
        if "/" in self.name or not self.name or self.major < 1:
            raise ValueError(f"schema name must be a bare word and major >= 1, got {self.name!r}/{self.major}")

    @property
    def id(self) -> str:
        """``"name/major"``, what files record under ``rx90.schema`` and readers expect."""
        return f"{self.name}/{self.major}"

    def __str__(self) -> str:
        return self.id

    def _check_key(self, key: str) -> None:
        if key not in self.metadata:
            raise KeyError(f"{self.id} declares no metadata key {key!r}; declared: {', '.join(self.metadata)}")

    def extra(self, **values: Any) -> dict[str, Any]:
        """Metadata for a new artefact's provenance ``extra``: only declared keys, else KeyError."""
        for key in values:
            self._check_key(key)
        return dict(values)

    def meta(self, extra: Mapping[str, Any], key: str, default: Any = None) -> Any:
        """Read the declared metadata key ``key`` of a provenance ``extra`` (``default`` if absent)."""
        self._check_key(key)
        value = extra.get(key)
        return default if value is None else value


MEASUREMENT = Schema(
    "measurement", 1, "table",
    required=("t", *_Q),
    optional=(*_TAU, *_CURRENT, *_QD, *_QDD, *_QR, *_Q_LINK, *_POSITION_ERROR, *_TEMPERATURE, "period", "repeat",
              "tcp_x", "tcp_y", "tcp_z", "path_error_x", "path_error_y", "path_error_z"),
    metadata=("robot", "experiment", "sample_rate_hz", "seam", "link_joints", "resampled"),
    description="joint log: t [s], q1..q6 [rad], tau1..tau6 [N m] or currents i1..i6 [A]; optional references "
                "qr1..qr6 [rad], link-side angles q_link<j> [rad] on the joints of link_joints only, the "
                "controller's position error e1..e6 [rad]; resampled: how a jittered time base was made uniform",
)
STRIBECK = Schema(
    "stribeck", 1, "table",
    required=("joint", "qd", "tau"),
    optional=("qd5", "qd6", "repeat", "tau_std", "temperature"),
    metadata=("robot", "experiment"),
    description="constant-velocity friction plateaus (thesis 3.6): joint, qd [rad/s], tau [N m]",
)
FRICTION = Schema(
    "friction", 1, "table",
    required=("model", "kind", "T_aBL", "qd_s", "delta_a"),
    optional=("c_v", "delta_v", "T_vl", "qd_l"),
    metadata=("source",),
    description="tribological friction fits (thesis 3.6), one row per sliding model",
)
#: params/1 columns, in this order (DESIGN.md "params/1").
PARAMS_COLUMNS = ("index", "name", "group", "value", "prior", "std", "identifiable")
PARAMS = Schema(
    "params", 1, "table",
    required=PARAMS_COLUMNS,
    metadata=("robot", "method", "rank", "n_singular", "residual_std_scaled", "joints", "payload_mass_kg",
              "presliding", "presliding_stiffness_factor", "filter", "friction_models", "effects",
              "model_version", "diagnosis", "presliding_model_factors", "controller_overrides", "tracking_fit",
              "presliding_law"),
    description="identified parameter vector (thesis 4.20-4.30) with its identification metadata",
)
TRAJECTORY = Schema(
    "trajectory", 1, "table",
    required=("t", *_Q, *_QD, *_QDD),
    metadata=("robot", "sample_rate_hz", "fourier", "summary"),
    description="optimised excitation trajectory (thesis 4.4.1): t [s], q/qd/qdd per joint",
)
SVD = Schema(
    "svd", 1, "hdf5",
    required=("singular_values", "g", "residual_norm_sq", "V", "column_scale", "parameters",
              "parameters_essential", "prior", "parameter_names", "covariance", "cv_errors"),
    metadata=("robot",),
    description="identification SVD and parameter covariance (thesis 4.66)",
)
#: Datasets every ltv/2 file must have (ltv/2 = ltv/1 plus the per-parameter tensors).
LTV_DATASETS = ("grid/t", "nominal/q0", "nominal/qd0", "nominal/qdd0", "nominal/qddd0", "nominal/T0",
                "nominal/T0_rate", "nominal/T_world_tcp", "nominal/tip_twist", "matrices/M0", "matrices/C0",
                "matrices/K0", "matrices/rotor_inertia", "output/DF", "output/D2F", "reference/t_ref",
                "reference/q_ref", "reference/qd_ref", "tensors/M0", "tensors/C0", "tensors/K0", "tensors/T0",
                "tensors/rotor_inertia", "tensors/parameter_names")
LTV = Schema(
    "ltv", 2, "hdf5",
    required=LTV_DATASETS,
    metadata=("robot", "seam", "nominal_sha256", "model_sha256", "kinematics_sha256", "summary"),
    description="LTV model along a seam's nominal trajectory (thesis 5.3) with per-parameter tensors",
)
SIMULATION = Schema(
    "simulation", 1, "table",
    metadata=("seam", "robot", "speed", "model"),
    description="closed-loop seam run (thesis 5.4-5.5); also its JSON summary and max-speed results",
)
PROGRAM = Schema(
    "program", 1, "table",
    required=("t", *_Q, *_QD),
    optional=tuple(f"q_seam{j}" for j in _JOINTS),
    metadata=("robot", "seam", "speed_m_per_s", "radius_m", "summary"),
    description="a seam's joint program as the controller runs it (250 Hz set-points q [rad], qd [rad/s]), "
                "e.g. compensated by rx90 compensate; q_seam: the seam's own joint path",
)
DIAGNOSIS = Schema("diagnosis", 1, "json", metadata=("robot",), description="diagnose summary")
VALIDATION = Schema("validation", 1, "json", metadata=("robot",), description="validation on another trajectory")
FLEXIBILITY = Schema(
    "flexibility", 1, "json",
    required=("stiffness_Nm_per_rad", "damping_Nm_s_per_rad"),
    optional=("static",),
    metadata=("robot",),
    description="fitted joint stiffness [N m/rad] and damping [N m s/rad]; 'static': a static load test's "
                "per-transmission estimates (rx90 fit-flexibility --static)",
)
KINEMATICS = Schema(
    "kinematics", 1, "json",
    required=("geometry", "parameters", "summary"),
    optional=("dropped", "singular_values", "tracker", "link_angles"),
    metadata=("robot",),
    description="calibrated kinematics (rx90 fit-kinematics): modified-DH table and focal point ('geometry': alpha, "
                "a, d, theta_offset [rad, m], tool_xyz [m]), per-parameter estimate and std, residuals before/after",
)
TRACKING = Schema(
    "tracking", 1, "json",
    required=("models", "factors", "stiffness_Nm_per_rad", "controller"),
    metadata=("robot",),
    description="the closed loop fitted on a log's tracking error: the cabinet's timing and interpolation, "
                "its per-joint gains ('gains'), the pre-sliding stiffness c0 per friction model",
)
SWEEP = Schema("sweep", 1, "table", metadata=("robot", "seam"), description="cell-planning sweep table and summary")
TRUTH = Schema(
    "truth", 1, "json",
    required=("effects", "seed", "measurement", "summary"),
    optional=("experiment",),
    metadata=("robot", "measurement"),
    description="the virtual robot's hidden truth beside a measurement (tests and scoring only)",
)

#: Every schema rx90 reads and writes.
ALL: tuple[Schema, ...] = (MEASUREMENT, STRIBECK, FRICTION, PARAMS, TRAJECTORY, SVD, LTV, SIMULATION, DIAGNOSIS,
                           VALIDATION, FLEXIBILITY, TRACKING, SWEEP, TRUTH, PROGRAM, KINEMATICS)


def by_name(name: str) -> Schema:
    """The declared schema called ``name`` (bare name, no major); KeyError if there is none."""
    for schema in ALL:
        if schema.name == name:
            return schema
    raise KeyError(f"unknown schema {name!r}; known: {', '.join(s.name for s in ALL)}")
