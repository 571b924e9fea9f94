"""The ``excite`` stage: design an excitation trajectory and write it as ``trajectory/1``.

Reads a robot config; computes with :func:`rx90.model.identification.excitation.design_excitation` (thesis
4.4.1: finite Fourier series, criterion 1/sigma_r of the scaled regressor (4.74), joint and
Cartesian constraints); writes into ``out_dir``:

``trajectory.parquet`` (``trajectory/1``)
    One row per set-point at 250 Hz (the controller's rate, thesis 4.4.1) over the whole measured
    trajectory, 4 periods with fade-in and fade-out, end point included: ``t`` [s], ``q1..q6``
    [rad], ``qd1..qd6`` [rad/s], ``qdd1..qdd6`` [rad/s²]. Provenance extra metadata: ``robot``,
    ``sample_rate_hz``, ``fourier`` (``offset`` q0 [rad], ``sine`` a and ``cosine`` b [rad/s],
    per joint and harmonic, in the velocity-amplitude form of the model module), ``omega0``
    [rad/s], ``harmonics``, ``period`` [s], ``n_periods``, ``fade`` (the window and which periods
    are pure periodic), ``constraints``, ``summary`` (the figures of merit), the singular values
    of the chosen trajectory and the random baseline's sigma_r values.
``trajectory.png``
    Joint positions, velocities and accelerations over the 4 periods.
``singular_values.png``
    Singular values of the optimised trajectory against those of the feasible random ones
    (log scale; cf. thesis fig. 4.4).

Make-style: when the parquet file's provenance records the same robot-config hash and the same
arguments, and both figures exist, nothing is recomputed (unless ``force``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, is_up_to_date, load_table, read_provenance, save_figure, save_table
from rx90.errors import ArtefactError, Rx90Error
from rx90.model.identification.excitation import (
    HARMONICS_DEFAULT,
    N_PERIODS_MEASURED,
    OMEGA0_DEFAULT,
    ExcitationConstraints,
    ExcitationDesign,
    ExcitationProgress,
    FadedTrajectory,
    FourierTrajectory,
    KeepOutBox,
    design_excitation,
)
from rx90.model.arm.robot import load_robot
from rx90.schemas import TRAJECTORY

COMMAND = "rx90 excite"
TRAJECTORY_FILE = "trajectory.parquet"
TRAJECTORY_FIGURE = "trajectory.png"
SINGULAR_VALUES_FIGURE = "singular_values.png"
#: Set-point rate of the written trajectory [Hz] (the RX90B controller's, thesis 2.3, 4.4.1).
SETPOINT_RATE_HZ = 250.0
#: Default number of optimiser starts and SLSQP iterations per start (the default run stays
#: well inside 5 minutes on 2 cores; see benchmarks/bench_excite.py).
STARTS_DEFAULT = 4
MAX_ITERATIONS_DEFAULT = 80
RANDOM_COUNT_DEFAULT = 100

JOINT_COLUMNS = (
    [f"q{j}" for j in range(1, 7)] + [f"qd{j}" for j in range(1, 7)] + [f"qdd{j}" for j in range(1, 7)]
)
COLUMNS = ["t", *JOINT_COLUMNS]

ProgressOption = bool | Callable[[ExcitationProgress], None] | None


@dataclass(frozen=True)
class ExciteResult:
    """What :func:`run_excite` produced.

    ``trajectory_path`` the ``trajectory/1`` table; ``figure_paths`` the joint-trajectory and
    singular-value figures; ``summary`` the figures of merit (``sigma_min``,
    ``random_sigma_min_median``, ``random_sigma_min_best``, ``condition_number``, ``log_det``,
    ``rank``, ratios, per-start values, time); ``skipped`` True when the outputs were up to date;
    ``design`` the full design result (None when skipped).
    """

    trajectory_path: Path
    figure_paths: tuple[Path, Path]
    summary: dict[str, Any]
    skipped: bool
    design: ExcitationDesign | None = field(default=None, repr=False)

    def to_json(self) -> dict[str, Any]:
        """The summary plus the output paths and whether the run was skipped (for ``--json``)."""
        return {
            **self.summary,
            "skipped": self.skipped,
            "trajectory": self.trajectory_path.as_posix(),
            "figures": [p.as_posix() for p in self.figure_paths],
        }


def parse_keep_out_boxes(boxes: Sequence[Any] | None) -> tuple[KeepOutBox, ...] | None:
    """Keep-out boxes from plain data: each a KeepOutBox, a mapping {lower, upper, name}, 6 numbers
    x_min, y_min, z_min, x_max, y_max, z_max [m] or a string of them separated by commas.

    ``None`` means the default (the robot's base column); an empty sequence means no boxes.
    Raises Rx90Error naming the bad box.
    """
    if boxes is None:
        return None
    out = []
    for index, box in enumerate(boxes):
        if isinstance(box, KeepOutBox):
            out.append(box)
            continue
        if isinstance(box, dict):
            try:
                out.append(KeepOutBox(lower=box["lower"], upper=box["upper"], name=str(box.get("name", f"box {index + 1}"))))
            except KeyError as missing:
                raise Rx90Error(
                    f"keep-out box {index + 1}: missing {missing.args[0]!r}", field=f"keep_out_boxes[{index}]"
                ) from None
            continue
        try:
            if isinstance(box, str):  # the CLI's form: "x_min,y_min,z_min,x_max,y_max,z_max"
                box = [float(v) for v in box.replace(" ", "").split(",")]
            values = np.asarray(box, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise Rx90Error(
                f"keep-out box {index + 1}: expected 6 numbers x_min, y_min, z_min, x_max, y_max, z_max [m], got {box!r}",
                field=f"keep_out_boxes[{index}]",
            ) from None
        if values.shape != (6,):
            raise Rx90Error(
                f"keep-out box {index + 1}: expected 6 numbers x_min, y_min, z_min, x_max, y_max, z_max [m], "
                f"got {values.size}",
                field=f"keep_out_boxes[{index}]",
            )
        out.append(KeepOutBox(lower=values[:3], upper=values[3:], name=f"box {index + 1}"))
    return tuple(out)


def run_excite(
    *,
    robot_path: str | Path,
    out_dir: str | Path,
    seed: int = 0,
    starts: int = STARTS_DEFAULT,
    harmonics: int = HARMONICS_DEFAULT,
    omega0: float = OMEGA0_DEFAULT,
    random_count: int = RANDOM_COUNT_DEFAULT,
    max_iterations: int = MAX_ITERATIONS_DEFAULT,
    floor_z: float = 0.05,
    keep_out_boxes: Sequence[Any] | None = None,
    force: bool = False,
    progress: ProgressOption = None,
) -> ExciteResult:
    """Design the excitation trajectory for the robot at ``robot_path`` and write it to ``out_dir``.

    Parameters
    ----------
    robot_path:
        Robot config (its joint limits, T_max and parameter priors are used).
    out_dir:
        Folder for ``trajectory.parquet``, ``trajectory.png``, ``singular_values.png``.
    seed:
        Seed of the random trajectories (same seed, same trajectory).
    starts:
        Optimiser starts (from the best random trajectories); 0 keeps the best random one.
    harmonics, omega0:
        Number of harmonics h and basic pulsation w0 [rad/s] of the Fourier series (4.75).
    random_count:
        Feasible random trajectories: the baseline and the pool the starts come from.
    max_iterations:
        SLSQP iterations per start.
    floor_z:
        Height [m] (world frame) the TCP and the wrist centre must stay above.
    keep_out_boxes:
        Boxes the TCP and the wrist centre must stay out of (see :func:`parse_keep_out_boxes`);
        None: the robot's base column.
    force:
        Recompute even when the outputs are up to date.
    progress:
        True for a progress bar on stderr, or a callable receiving ExcitationProgress reports.

    Raises
    ------
    Rx90Error
        Bad robot config or settings, or a constraint set no trajectory satisfies (the message
        names the binding constraint).
    """
    robot_path = Path(robot_path)
    out_dir = Path(out_dir)
    trajectory_path = out_dir / TRAJECTORY_FILE
    figure_paths = (out_dir / TRAJECTORY_FIGURE, out_dir / SINGULAR_VALUES_FIGURE)
    boxes = parse_keep_out_boxes(keep_out_boxes)
    arguments = {
        "robot": robot_path.as_posix(),
        "seed": int(seed),
        "starts": int(starts),
        "harmonics": int(harmonics),
        "omega0": float(omega0),
        "random_count": int(random_count),
        "max_iterations": int(max_iterations),
        "floor_z": float(floor_z),
        "keep_out_boxes": None if boxes is None else [_box_dict(b) for b in boxes],
    }
    configs = [robot_path]
    if not force and all(p.is_file() for p in figure_paths) and is_up_to_date(trajectory_path, [], configs, arguments):
        summary = read_provenance(trajectory_path).extra.get("summary", {})
        return ExciteResult(trajectory_path, figure_paths, dict(summary), skipped=True)

    robot = load_robot(robot_path)
    constraints = ExcitationConstraints.from_robot(robot, floor_z=floor_z, keep_out_boxes=boxes)
    with _progress_callback(progress) as callback:
        design = design_excitation(
            robot,
            constraints=constraints,
            seed=seed,
            starts=starts,
            random_count=random_count,
            harmonics=harmonics,
            omega0=omega0,
            n_periods=N_PERIODS_MEASURED,
            max_iterations=max_iterations,
            progress=callback,
        )
    summary = design.summary()
    table = trajectory_table(design.trajectory, SETPOINT_RATE_HZ)
    fourier = design.trajectory.fourier
    extra = {
        "robot": robot.name,
        "sample_rate_hz": SETPOINT_RATE_HZ,
        "fourier": {
            "offset": fourier.offset,
            "sine": fourier.sine,
            "cosine": fourier.cosine,
            "form": "q = q0 + sum_l sine/(omega0 l) sin(omega0 l t) - cosine/(omega0 l) cos(omega0 l t)",
        },
        "omega0": fourier.omega0,
        "harmonics": fourier.harmonics,
        "period": fourier.period,
        "n_periods": design.trajectory.n_periods,
        "duration": design.trajectory.duration,
        "fade": {
            "window": "septic smoothstep 35x^4 - 84x^5 + 70x^6 - 20x^7 on the deviation from q0",
            "fade_in_period": 1,
            "fade_out_period": design.trajectory.n_periods,
            "periodic_periods": list(range(2, design.trajectory.n_periods)),
        },
        "constraints": constraints.to_dict(),
        "summary": summary,
        "singular_values": design.quality.singular_values,
        "random_sigma_min": [q.sigma_min for q in design.random_qualities],
        "settings": design.settings,
    }
    provenance = Provenance.new(TRAJECTORY.id, COMMAND, arguments, configs=configs, extra=extra)
    out_dir.mkdir(parents=True, exist_ok=True)
    # figures first, the table last: the table's provenance is what marks the outputs complete
    save_figure(figure_paths[0], trajectory_figure(design.trajectory, constraints))
    save_figure(figure_paths[1], singular_value_figure(design))
    save_table(trajectory_path, table, provenance)
    return ExciteResult(trajectory_path, figure_paths, summary, skipped=False, design=design)


def _box_dict(box: KeepOutBox) -> dict[str, Any]:
    return {"name": box.name, "lower": list(box.lower), "upper": list(box.upper)}


def trajectory_table(trajectory: FadedTrajectory, rate_hz: float = SETPOINT_RATE_HZ) -> pd.DataFrame:
    """The ``trajectory/1`` rows: t, q1..q6, qd1..qd6, qdd1..qdd6 at ``rate_hz``, end point included."""
    n = int(round(trajectory.duration * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    q, qd, qdd = trajectory.evaluate(t)
    return pd.DataFrame(np.column_stack([t, q, qd, qdd]), columns=COLUMNS)


def load_excitation_trajectory(path: str | Path) -> tuple[pd.DataFrame, FadedTrajectory]:
    """Read a ``trajectory/1`` artefact: its table and the faded Fourier trajectory it samples.

    Raises ArtefactError (an Rx90Error) for a missing file, another schema, missing columns or
    missing Fourier metadata.
    """
    table, provenance = load_table(path, TRAJECTORY.id, required_columns=COLUMNS, numeric_columns=COLUMNS)
    extra = provenance.extra
    try:
        fourier = FourierTrajectory(
            offset=np.asarray(extra["fourier"]["offset"], float),
            sine=np.asarray(extra["fourier"]["sine"], float),
            cosine=np.asarray(extra["fourier"]["cosine"], float),
            omega0=float(extra["omega0"]),
        )
        n_periods = int(extra["n_periods"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtefactError(
            f"trajectory metadata lacks the Fourier coefficients ({exc})", file=path, field="rx90.extra"
        ) from None
    return table, FadedTrajectory(fourier, n_periods)


# --------------------------------------------------------------------------------------------
# figures


def trajectory_figure(trajectory: FadedTrajectory, constraints: ExcitationConstraints):
    """Joint positions [rad], velocities [rad/s] and accelerations [rad/s²] over all periods."""
    from matplotlib.figure import Figure

    t = np.linspace(0.0, trajectory.duration, int(trajectory.duration * 100) + 1)
    signals = trajectory.evaluate(t)
    fig = Figure(figsize=(10, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    labels = ("q [rad]", "qd [rad/s]", "qdd [rad/s²]")
    for ax, values, label in zip(axes, signals, labels):
        for j in range(values.shape[1]):
            ax.plot(t, values[:, j], linewidth=0.9, label=f"joint {j + 1}")
        for k in range(1, trajectory.n_periods):
            ax.axvline(k * trajectory.period, color="0.6", linestyle=":", linewidth=0.8)
        ax.set_ylabel(label)
        ax.grid(True, linewidth=0.3)
    axes[0].legend(ncol=6, fontsize="small", loc="upper center", bbox_to_anchor=(0.5, 1.25))
    axes[-1].set_xlabel("t [s]  (fade-in | periodic | periodic | fade-out)")
    usage = [
        np.max(np.abs(signals[1]) / constraints.qd_max),
        np.max(np.abs(signals[2]) / constraints.qdd_max),
    ]
    fig.suptitle(
        f"Excitation trajectory: {trajectory.fourier.harmonics} harmonics, period {trajectory.period:.3g} s; "
        f"peak speed {100 * usage[0]:.0f}% and acceleration {100 * usage[1]:.0f}% of the limits",
        fontsize="medium",
    )
    return fig


def singular_value_figure(design: ExcitationDesign):
    """Singular values of the optimised trajectory versus the random ones (log scale, thesis fig. 4.4)."""
    from matplotlib.figure import Figure

    rank = design.rank
    optimised = design.quality.singular_values[:rank]
    random_values = np.array([q.singular_values[:rank] for q in design.random_qualities])
    random_sigma = random_values[:, -1]
    median_index = int(np.argsort(random_sigma)[len(random_sigma) // 2])
    best_index = int(np.argmax(random_sigma))
    index = np.arange(1, rank + 1)
    fig = Figure(figsize=(9, 5.5), layout="constrained")
    ax = fig.subplots()
    low, high = np.percentile(random_values, [10, 90], axis=0)
    ax.fill_between(index, low, high, color="0.85", label="random: 10-90 % band")
    ax.semilogy(index, random_values[median_index], ".", color="0.35", label="random: median sigma_r")
    ax.semilogy(index, random_values[best_index], "x", color="tab:blue", markersize=4, label="random: best sigma_r")
    ax.semilogy(index, optimised, "+", color="tab:red", markersize=7, label="optimised")
    n_zero = design.quality.singular_values.size - rank
    ax.text(
        0.99, 0.98, f"structural rank r = {rank}; the other {n_zero} singular values are zero",
        transform=ax.transAxes, ha="right", va="top", fontsize="small",
    )
    summary = design.summary()
    ax.set_xlabel("index i")
    ax.set_ylabel("sigma_i of the scaled regressor L Phi H")
    ax.set_title(
        f"sigma_r optimised {summary['sigma_min']:.3g}; random median {summary['random_sigma_min_median']:.3g}, "
        f"best {summary['random_sigma_min_best']:.3g} (of {summary['random_count']}); "
        f"{summary['evaluation_samples_per_period']} samples per period",
        fontsize="medium",
    )
    ax.grid(True, which="both", linewidth=0.3)
    ax.legend(fontsize="small", loc="lower left")
    return fig


# --------------------------------------------------------------------------------------------
# progress display


@contextmanager
def _progress_callback(progress: ProgressOption) -> Iterator[Callable[[ExcitationProgress], None] | None]:
    if progress is None or progress is False:
        yield None
        return
    if callable(progress):
        yield progress
        return
    with rich_progress() as callback:
        yield callback


@contextmanager
def rich_progress() -> Iterator[Callable[[ExcitationProgress], None]]:
    """A rich progress bar on stderr (one bar per phase, with the best sigma_r so far)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    display = Progress(
        TextColumn("{task.description:<30}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("best sigma_r {task.fields[best]}"),
        TextColumn("{task.fields[note]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,  # the summary line follows; no stale bars in logs
    )
    tasks: dict[str, Any] = {}
    titles = {
        "random": "feasible random trajectories",
        "score": "sigma_r of the random ones",
        "optimise": "optimising (SLSQP)",
        "report": "checking at 1 kHz",
    }

    def callback(event: ExcitationProgress) -> None:
        best = "-" if math.isnan(event.best_sigma_min) else f"{event.best_sigma_min:.3g}"
        if event.phase not in tasks:
            title = titles.get(event.phase, event.phase)
            tasks[event.phase] = display.add_task(title, total=event.total, best=best, note="")
        note = event.message if event.phase == "optimise" else ""
        display.update(tasks[event.phase], completed=event.completed, total=event.total, best=best, note=note)

    with display:
        yield callback
