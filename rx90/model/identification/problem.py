"""The identification problem of a set of records, in bounded memory (thesis 4.29-4.35, issue #15).

A *record* is one contiguous, uniformly sampled stretch of motion with its measured torque: one
averaged period of a periodic excitation, a point-to-point log, or one ``--window`` of a log. For
each record and each candidate friction model at reversals (``modes``: "switching" 3.68,
"arctan" 3.69, "lugre" 3.70 with a bristle-stiffness factor), :func:`build_problem`

1. integrates the pre-sliding state along the whole record (:meth:`Robot.presliding_factor`),
2. builds the regressor (4.29) block by block (overlapping blocks, :func:`filter_blocks`),
3. passes the torque and every regressor column through the same zero-phase low-pass and
   decimation (:class:`~rx90.model.identification.parallel_filter.ParallelFilter`, Gautier's parallel filtering),
4. scales the rows per joint (4.67: by 1/T_max, or 1/rms of its measured torque, :func:`row_scaling_of`) and accumulates them, per *time block* of the
   record, into running QR factors (:class:`~rx90.model.identification.solvers.RunningLeastSquares`),
5. keeps per-joint Gram statistics of the filtered rows, so that per-joint residuals of any
   parameter vector follow without the samples, and a thinned copy of the filtered rows for the
   figures. The raw-rate residual of one parameter vector is a second, cheap pass
   (:func:`raw_residuals`).

Memory: one block of regressor rows (``block_samples`` x 6 x n_parameters, filtered a few columns
at a time) plus per time block an n x n factor; time: linear in the number of samples.

Public API: ``Record``, ``build_problem``, ``raw_residuals``, ``Problem`` (``modes``, ``blocks``,
``combined``, ``add_measured_values``, ``joint_residuals``, ``figure``), ``JointStatistics``, ``mode_label``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.identification.solvers import RunningLeastSquares, TruncatedSVDIdentifier
from rx90.model.identification.parallel_filter import ParallelFilter, filter_blocks

N = 6
#: Regressor rows built at once (samples; x 6 x n_parameters x 8 bytes: 40 MB for the RX90B).
BLOCK_SAMPLES = 10_000
#: Filtered, decimated samples kept for the figures, per record at most.
FIGURE_SAMPLES = 4_000


@dataclass
class Record:
    """One contiguous record: joint motion [rad, rad/s, rad/s²], joint-side torque [N·m], its filter.

    ``noise_std`` (6,) [N·m]: the standard deviation of the torque noise per sample at the raw
    rate when known (repeats), else None; ``segment``: a label for figures.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    sample_rate_hz: float
    periodic: bool
    filter: ParallelFilter
    noise_std: np.ndarray | None = None
    label: str = ""
    #: (samples, 6) [rad] the controller's reference at the record's instants (averaged like q for a
    #: periodic record), when the measurement logs it (``qr1..6``): the closed-loop instruments'
    #: input (:mod:`rx90.model.identification.instrumental`)
    q_ref: np.ndarray | None = None

    def __len__(self) -> int:
        return self.t.shape[0]


def mode_label(mode: tuple[str, float]) -> str:
    """ "lugre x0.3", "arctan", "switching"."""
    name, factor = mode
    return f"{name} x{factor:g}" if name == "lugre" else name


@dataclass
class JointStatistics:
    """Per joint: Gram matrix A_j^T A_j, A_j^T b_j, b_j^T b_j and the sample count (unscaled rows)."""

    gram: np.ndarray
    cross: np.ndarray
    energy: np.ndarray
    count: int = 0

    @classmethod
    def empty(cls, n: int) -> "JointStatistics":
        return cls(np.zeros((N, n, n)), np.zeros((N, n)), np.zeros(N), 0)

    def add(self, A: np.ndarray, b: np.ndarray) -> None:
        """A (samples, 6, n), b (samples, 6)."""
        for j in range(N):  # one 2-D BLAS product per joint (a batched matmul of strided stacks is not BLAS)
            Aj = np.ascontiguousarray(A[:, j, :])
            self.gram[j] += Aj.T @ Aj
            self.cross[j] += Aj.T @ b[:, j]
        self.energy += np.einsum("kj,kj->j", b, b)
        self.count += A.shape[0]

    def residual_rms(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rms residual, rms measured) per joint [N·m] for parameters p."""
        sq = np.einsum("p,jpq,q->j", p, self.gram, p) - 2.0 * self.cross @ p + self.energy
        count = max(self.count, 1)
        return np.sqrt(np.maximum(sq, 0.0) / count), np.sqrt(self.energy / count)


@dataclass
class Problem:
    """The accumulated problem: per mode, per time block a running QR of the row-scaled, filtered rows."""

    names: list[str]
    modes: list[tuple[str, float]]
    blocks: dict[tuple[str, float], list[RunningLeastSquares]]
    reversal_blocks: list[bool]
    filtered_stats: dict[tuple[str, float], JointStatistics]
    figure: dict = field(default_factory=dict)
    noise_variance_scaled: float | None = None  # expected ||noise||² of the scaled, filtered rows
    n_samples: int = 0
    #: per mode, measured parameter values as weighted equations (:meth:`add_measured_values`): in
    #: every solve and every cross-validation fold, never held out
    measured: dict = field(default_factory=dict)
    #: (6,) the row scale per joint [1/N·m] (:func:`row_scaling_of`)
    row_scale: np.ndarray | None = None

    def combined(self, mode, *, measured: bool = True) -> RunningLeastSquares:
        """The whole problem of ``mode``: its time blocks (and the measured values unless ``measured=False``)."""
        out = RunningLeastSquares(len(self.names))
        for block in self.blocks[mode]:
            out = out.merge(block)
        if measured and mode in self.measured:
            out = out.merge(self.measured[mode])
        return out

    def add_measured_values(self, index, values, std, *, prior: np.ndarray, zero_scale) -> dict:
        """Parameters measured by another experiment enter as weighted equations (Gautier's global identification).

        Parameter ``index[i]`` was measured as ``values[i]`` with standard error ``std[i]`` (e.g. a
        friction magnitude fitted on the steady-state Stribeck curve, ``rx90 fit-friction``). Each
        becomes one row (s_e / std_i)(p_i - values_i) = 0, s_e the residual standard deviation of the
        mode's full-rank estimate without them (4.65): the sum of squares is then that of the torque
        rows plus sum_i ((p_i - values_i) / std_i)², the Gaussian combination of both experiments in
        the torque rows' own scale. The parameters' other directions are left to the torques.
        Returns per mode s_e (row-scaled).
        """
        index = np.asarray(index, int)
        values = np.asarray(values, float)
        std = np.asarray(std, float)
        if not (index.shape == values.shape == std.shape) or np.any(~np.isfinite(values)) or np.any(~(std > 0)):
            raise Rx90Error("measured parameter values need a finite value and a positive standard error each",
                            field="std")
        out = {}
        n = len(self.names)
        for mode in self.modes:
            full = TruncatedSVDIdentifier(n_singular=1).fit_problem(self.combined(mode, measured=False), prior=prior,
                                                                    zero_scale=zero_scale)
            s_e = float(full.residual_std_full_rank_)
            rows = np.zeros((index.size, n))
            rows[np.arange(index.size), index] = s_e / std
            self.measured[mode] = RunningLeastSquares(n).add(rows, s_e / std * values)
            out[mode] = s_e
        return out

    def joint_residuals(self, mode, p: np.ndarray) -> list[dict]:
        """Per joint rms and relative rms residual of the filtered, decimated torques for parameters p."""
        rms, ref = self.filtered_stats[mode].residual_rms(np.asarray(p, float))
        return [{"joint": j + 1, "rms_residual": float(rms[j]), "relative_rms": float(rms[j] / ref[j]) if ref[j] > 0 else float("nan")}
                for j in range(N)]


def _reverses(qd: np.ndarray, threshold: float) -> bool:
    for j in range(qd.shape[1]):
        moving = qd[:, j][np.abs(qd[:, j]) > threshold]
        if moving.size and np.any(np.diff(np.sign(moving)) != 0):
            return True
    return False


ROW_SCALINGS = ("measured", "max_joint_torque")


def row_scaling_of(robot, records: list[Record], row_scaling: str = "max_joint_torque") -> np.ndarray:
    """(6,) the row scale L of (4.67)-(4.68), per joint [1/N·m].

    The thesis balances the six joints' signals by their maximum torques (4.68). "max_joint_torque"
    (default): the config's drive limits ``robot.max_joint_torque``, as the thesis. "measured": the
    rms of each joint's measured torque over the records, so that every joint enters with its
    *relative* residual, the figure of merit per joint. The two agree where the drives are sized
    to the torques the excitation reaches; they do not on an arm whose drives share one limit while
    its torques differ tenfold (the KR 300: 12 kN·m on every axis, rms 2.2 kN·m on joint 2,
    0.17 kN·m on joint 4, whose rows the limits would weight 13 times too little). A joint that
    never carries torque keeps the drive limit.
    """
    if not isinstance(row_scaling, str):  # an explicit scale per joint (weighted least squares)
        scale = np.asarray(row_scaling, float)
        if scale.shape != (N,) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise Rx90Error(f"an explicit row scale needs six positive values, got {scale}", field="--row-scaling")
        return scale
    if row_scaling not in ROW_SCALINGS:
        raise Rx90Error(f"row scaling must be one of {list(ROW_SCALINGS)}, got {row_scaling!r}", field="--row-scaling")
    limits = np.asarray(robot.max_joint_torque, float)
    if row_scaling == "max_joint_torque":
        return 1.0 / limits
    energy = sum(np.sum(np.asarray(r.tau, float) ** 2, axis=0) for r in records)
    rms = np.sqrt(energy / max(sum(len(r) for r in records), 1))
    return 1.0 / np.where(rms > 1e-9 * limits, rms, limits)


def time_block_edges(records: list[Record], n_time_blocks: int = 8) -> list[np.ndarray]:
    """Per record, the edges of its time blocks on its decimated rows (the cross-validation's blocks:
    contiguous, none straddling two records, about ``n_time_blocks`` in all, each a few rows at least)."""
    kept = [r.filter.keep_rows(len(r)).size for r in records]
    per_block = max(int(sum(kept)) // max(int(n_time_blocks), 1), 1)
    out = []
    for n_kept in kept:
        n_blocks_here = max(int(round(n_kept / per_block)), 1) if len(records) > 1 else max(int(n_time_blocks), 1)
        n_blocks_here = min(n_blocks_here, max(n_kept // 4, 1))
        out.append(np.linspace(0, n_kept, n_blocks_here + 1).round().astype(int))
    return out


def build_problem(robot, records: list[Record], modes: list[tuple[str, float]], *, n_time_blocks: int = 8,
                  block_samples: int = BLOCK_SAMPLES, progress=None, row_scaling: str = "max_joint_torque") -> Problem:
    """Accumulate the filtered, decimated, row-scaled problem of ``records`` for each friction ``mode``.

    Rows are scaled per joint by :func:`row_scaling_of` (``row_scaling``, thesis 4.67).

    ``robot``: a :class:`~rx90.model.arm.robot.Robot` (its regressor and pre-sliding factor). The decimated rows of all records are split into
    ``n_time_blocks`` contiguous time blocks (none straddles two records) for the cross-validation.
    """
    if not records:
        raise Rx90Error("no records to identify from", field="--data")
    n_rigid = robot.n_parameters - len(robot.friction.linear_names)
    kept = [r.filter.keep_rows(len(r)).size for r in records]
    all_edges = time_block_edges(records, n_time_blocks)
    row_scale = row_scaling_of(robot, records, row_scaling)
    n = robot.n_parameters
    blocks = {m: [] for m in modes}
    reversal_blocks: list[bool] = []
    filtered_stats = {m: JointStatistics.empty(n) for m in modes}
    fig_t, fig_b, fig_A = [], [], {m: [] for m in modes}
    noise_scaled = 0.0
    noise_known = True
    offset_t = 0.0
    threshold = 1e-3 * max(float(np.max(np.abs(r.qd))) for r in records)
    for index, rec in enumerate(records):
        if progress:
            progress(f"record {index + 1}/{len(records)}: {len(rec)} samples, {rec.filter.describe()}")
        factors = {mode: _presliding(robot, rec, mode) for mode in modes}
        n_kept = kept[index]
        edges = all_edges[index]
        n_blocks_here = edges.size - 1
        first_block = len(reversal_blocks)
        for m in modes:
            blocks[m] += [RunningLeastSquares(n) for _ in range(n_blocks_here)]
        keep_all = rec.filter.keep_rows(len(rec))
        for k in range(n_blocks_here):
            rows = keep_all[edges[k] : edges[k + 1]]
            reversal_blocks.append(bool(rows.size and _reverses(rec.qd[rows[0] : rows[-1] + 1], threshold)))
        thin = max(n_kept // FIGURE_SAMPLES, 1)
        kept_so_far = 0
        block = max(int(block_samples), 3 * rec.filter.margin_samples)
        for load_start, load_stop, keep_start, keep_stop in filter_blocks(len(rec), rec.filter, block):
            sl = slice(load_start, load_stop)
            # one block of raw rows; each mode overwrites its friction columns in place
            A_raw = robot.regressor(rec.q[sl], rec.qd[sl], rec.qdd[sl]).reshape(-1, N, n)
            local_keep = rec.filter.keep_rows(keep_stop - keep_start, keep_start)
            kept_rows = keep_start - load_start + local_keep  # rows of the loaded block that decimation keeps
            b = rec.filter.lowpass_rows(rec.tau[sl], kept_rows)
            global_rows = np.arange(kept_so_far, kept_so_far + local_keep.size)
            kept_so_far += local_keep.size
            for mode in modes:
                phi = factors[mode]
                A_raw[:, :, n_rigid:] = robot.friction.linear_columns(rec.qd[sl], None if phi is None else phi[sl])
                A_f = rec.filter.lowpass_rows(A_raw.reshape(A_raw.shape[0], -1), kept_rows).reshape(-1, N, n)
                filtered_stats[mode].add(A_f, b)
                for k in range(n_blocks_here):
                    sel = (global_rows >= edges[k]) & (global_rows < edges[k + 1])
                    if np.any(sel):
                        rows_A = (A_f[sel] * row_scale[None, :, None]).reshape(-1, n)
                        rows_b = (b[sel] * row_scale[None, :]).reshape(-1)
                        blocks[mode][first_block + k].add(rows_A, rows_b)
                thin_sel = (global_rows % thin) == 0
                fig_A[mode].append(A_f[thin_sel])
            fig_b.append(b[thin_sel])
            fig_t.append(rec.t[keep_start:keep_stop][local_keep][thin_sel] - rec.t[0] + offset_t)
        offset_t += float(rec.t[-1] - rec.t[0]) + 1.0 / rec.sample_rate_hz
        if rec.noise_std is None:
            noise_known = False
        else:
            # white noise through the filter keeps 2 f_c / f_s of its variance; the kept rows count it
            band_share = min(2.0 * rec.filter.cutoff_hz / rec.sample_rate_hz, 1.0)
            noise_scaled += float(n_kept * np.sum((np.asarray(rec.noise_std) * row_scale) ** 2) * band_share)
    figure = {"t": np.concatenate(fig_t), "b": np.concatenate(fig_b), "A": {m: np.concatenate(v) for m, v in fig_A.items()}}
    return Problem(list(robot.parameter_names), list(modes), blocks, reversal_blocks, filtered_stats, figure,
                   noise_scaled if noise_known else None, int(sum(len(r) for r in records)), row_scale=row_scale)


def _presliding(robot, rec: Record, mode):
    """The record's pre-sliding factor for ``mode`` (None for the switching model), along the whole record."""
    name, factor = mode
    if name == "switching":
        return None
    return robot.presliding_factor(rec.q, rec.qd, rec.qdd, rec.sample_rate_hz, periodic=rec.periodic, mode=name,
                                   stiffness_factor=factor)


def raw_residuals(robot, records: list[Record], mode, p: np.ndarray, *, block_samples: int = BLOCK_SAMPLES) -> list[dict]:
    """Per joint rms and relative rms of measured minus model torque at the raw rate (every sample, no
    filter), for parameters ``p`` and friction ``mode``: one regressor pass in blocks, A p per sample."""
    p = np.asarray(p, float)
    residual_sq, energy, count = np.zeros(N), np.zeros(N), 0
    for rec in records:
        phi = _presliding(robot, rec, mode)
        for start in range(0, len(rec), int(block_samples)):
            sl = slice(start, min(start + int(block_samples), len(rec)))
            A = robot.regressor(rec.q[sl], rec.qd[sl], rec.qdd[sl], presliding=None if phi is None else phi[sl])
            d = rec.tau[sl] - (A @ p).reshape(-1, N)
            residual_sq += np.sum(d * d, axis=0)
            energy += np.sum(rec.tau[sl] ** 2, axis=0)
            count += d.shape[0]
    rms, ref = np.sqrt(residual_sq / max(count, 1)), np.sqrt(energy / max(count, 1))
    return [{"joint": j + 1, "rms_residual": float(rms[j]), "relative_rms": float(rms[j] / ref[j]) if ref[j] > 0 else float("nan")}
            for j in range(N)]
