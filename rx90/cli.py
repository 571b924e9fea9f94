"""The ``rx90`` command line: one command per stage, no physics here.

Each command parses its options, calls one stage or library function, prints a short human
summary (or ``--json``), and turns the project's own :class:`~rx90.errors.Rx90Error` into one
line on stderr and exit status 2 (:func:`handles_errors`, which also checks ``--out`` before any
work and turns Ctrl-C into "interrupted" and exit status 130).

Conventions every command follows (checked by ``tests/test_help.py``):

* ``--robot`` defaults to the shipped ``configs/robots/rx90b.yaml`` (relative to the current
  folder) in every command that models the robot (:data:`RobotOption`); ``fit-friction`` only
  takes the friction model kinds from it and states its own default (none: the kinds follow
  the data), so Stribeck plateaus of a few joints or of another robot fit without one;
* ``--out`` states its default (a folder under ``artefacts/``, or "not written");
* help text may write units in brackets, ``[mm/s]``: :class:`Rx90Command` escapes them, so Rich
  does not take them for markup; flags show no ``<bool>``; long float defaults are rounded;
* long commands report progress through :func:`stage_progress`: a Rich bar on a terminal, one line
  per step on stderr otherwise.

Commands import their stage (and with it numpy, scipy, matplotlib, Pinocchio) inside the command
body, so ``rx90 --help`` and ``rx90 CMD --help`` cost only Typer and Rich.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from typer.core import TyperCommand, TyperGroup

from rx90 import __version__
from rx90.errors import Rx90Error


def _plain_help(command: Any) -> None:
    """Make a command's help render as written (see :class:`Rx90Command`)."""
    if command.help:
        command.help = escape(command.help)
    if command.short_help:
        command.short_help = escape(command.short_help)
    for param in command.params:
        _plain_param(param)


def _plain_param(param: Any) -> Any:
    if getattr(param, "help", None) and not getattr(param, "_rx90_escaped", False):
        param.help = escape(param.help)
        param._rx90_escaped = True
    if getattr(param, "is_flag", False) and param.metavar is None:
        param.metavar = ""
    elif param.metavar is None and getattr(param, "multiple", False):
        listed = re.fullmatch(r"list\[(.+)\]", param.bare_type())
        param.metavar = f"<{(listed.group(1) if listed else 'value').lower()}>, repeatable"
    default = getattr(param, "default", None)
    if isinstance(default, float) and getattr(param, "show_default", None) in (None, True) and len(repr(default)) > 8:
        param.show_default = f"{default:.6g}"
    return param


class _PlainHelpMixin:
    """Help rendered as written, for a command or a group (see :class:`Rx90Command`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _plain_help(self)

    def get_help_option(self, ctx: Any) -> Any:
        option = super().get_help_option(ctx)
        return None if option is None else _plain_param(option)


class Rx90Command(_PlainHelpMixin, TyperCommand):
    """A Typer command whose help renders as written (see the module docstring).

    Rich takes a lowercase ``[unit]`` for a markup tag and drops it; every help text is escaped
    here once, for all commands. Flags get an empty type column instead of ``<bool>``, repeatable
    options ``<type>, repeatable`` instead of ``<list[type]>`` (``<str>...`` read as several values after one flag), and float defaults with a long
    representation (``0.7853981633974483``) show rounded unless the option states its own.
    Old spellings of renamed options (:data:`rx90.options.DEPRECATED`) are rewritten to the new
    ones, with one warning line each, before the arguments are parsed.
    """

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        from rx90.options import rewrite_deprecated

        return super().parse_args(ctx, rewrite_deprecated(self.name, args, warn=lambda line: err_console.print(
            line, markup=False, highlight=False)))


class Rx90Group(_PlainHelpMixin, TyperGroup):
    """The same for a group's own options (``rx90 --version``, ``rx90 measure --list-effects``)."""


class Rx90Typer(typer.Typer):
    """typer.Typer whose groups are :class:`Rx90Group` and commands :class:`Rx90Command`, unless
    they name other classes (new commands get the help conventions without doing anything)."""

    def __init__(self, *args: Any, cls: Any = None, **kwargs: Any) -> None:
        super().__init__(*args, cls=cls or Rx90Group, **kwargs)

    def command(self, *args: Any, cls: Any = None, **kwargs: Any) -> Callable:
        return super().command(*args, cls=cls or Rx90Command, **kwargs)


app = Rx90Typer(
    name="rx90",
    help="Dynamic modelling, identification and closed-loop simulation of industrial robots "
    "(Staubli RX90B laser welding).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
config_app = Rx90Typer(help="Validate and summarise config files.", no_args_is_help=True)
artefacts_app = Rx90Typer(help="Inspect artefacts (schema, provenance, contents).", no_args_is_help=True)
measure_app = Rx90Typer(help="Measure on the virtual RX90B (this robot drawn around its data sheet, a MuJoCo plant, hidden effects, sensors).",
                          invoke_without_command=True)
app.add_typer(config_app, name="config")
app.add_typer(measure_app, name="measure")
app.add_typer(artefacts_app, name="artefacts")

console = Console(highlight=False, soft_wrap=True)
err_console = Console(stderr=True, highlight=False, soft_wrap=True)

JsonOption = typer.Option(False, "--json", help="Print a machine-readable summary on stdout.")
OutOption = typer.Option(None, "--out", help="Folder for the artefacts this command writes.", show_default="not written")
ForceOption = typer.Option(False, "--force", help="Recompute even when the outputs are up to date.")
#: The robot config every command defaults to: the shipped RX90B, relative to the current folder.
DEFAULT_ROBOT = Path("configs/robots/rx90b.yaml")


def RobotOption(help: str = "Robot config.") -> Any:  # noqa: N802  (an option factory, used like typer.Option)
    """``--robot`` with the one default every command shares (:data:`DEFAULT_ROBOT`)."""
    return typer.Option(DEFAULT_ROBOT, "--robot", help=help)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"rx90 {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """rx90: will the laser's focal point stay within tolerance of the seam at this speed?"""


def check_output_folder(out: Optional[Path], option: str = "--out") -> None:
    """Refuse an output folder that cannot be created or written, before any work is done.

    Checks without creating anything: ``out`` itself, or its nearest existing ancestor, must be a
    folder this process may write into; a file anywhere on the way is named.

    Raises
    ------
    Rx90Error
        Naming the folder (or the file in the way) and the option.
    """
    if out is None:
        return
    target = Path(out)
    probe = target
    while not probe.exists():
        if probe.is_symlink():
            raise Rx90Error(f"{probe} is a broken symbolic link; cannot create the output folder there", file=target, field=option)
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        where = "is a file, not a folder" if probe == target else f"cannot be created: {probe} is a file, not a folder"
        raise Rx90Error(where, file=target, field=option)
    if not os.access(probe, os.W_OK | os.X_OK):
        where = "is not writable" if probe == target else f"cannot be created: {probe} is not writable"
        raise Rx90Error(f"{where} (permission denied)", file=target, field=option)


def robot_config_path(robot: Path) -> Path:
    """The ``--robot`` file: as given; the default (:data:`DEFAULT_ROBOT`, relative to the current folder)
    from this checkout when the current folder has none; a missing file is refused naming ``--robot``."""
    robot = Path(robot)
    if robot == DEFAULT_ROBOT and not robot.exists():
        shipped = Path(__file__).resolve().parents[1] / DEFAULT_ROBOT
        if shipped.is_file():
            return shipped
        raise Rx90Error(f"the default robot config is not in the current folder ({Path.cwd()}); give --robot PATH "
                        "(e.g. configs/robots/rx90b.yaml of an rx90 checkout)", file=robot, field="--robot")
    if not robot.is_file():
        raise Rx90Error("file not found (the robot config, YAML)" if not robot.exists() else "is not a file (the robot config, YAML)",
                        file=robot, field="--robot")
    return robot


def handles_errors(command: Callable) -> Callable:
    """The shared error handling of every command.

    * ``--out`` (the ``out`` argument) is checked before the command runs (:func:`check_output_folder`);
    * :class:`Rx90Error` becomes one line on stderr and exit status 2 (never a traceback);
    * an operating-system error that escapes a stage (disk full, permission lost mid-run) becomes
      one line naming the file, exit status 2;
    * Ctrl-C prints "interrupted" and exits with status 130 (the shell's 128 + SIGINT); artefact
      writes are atomic, so no half-written file is left under a final name.
    """

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            check_output_folder(kwargs.get("out"))
            if isinstance(kwargs.get("robot"), Path):
                kwargs["robot"] = robot_config_path(kwargs["robot"])
            return command(*args, **kwargs)
        except Rx90Error as exc:
            err_console.print(f"error: {exc.one_line()}", markup=False, highlight=False, emoji=False, soft_wrap=True)
            raise typer.Exit(code=2) from None
        except KeyboardInterrupt:
            err_console.print("interrupted", markup=False, highlight=False)
            raise typer.Exit(code=130) from None
        except OSError as exc:
            where = exc.filename or ""
            line = Rx90Error(f"cannot read or write ({exc.strerror or exc})", file=where or None).one_line()
            err_console.print(f"error: {line}", markup=False, highlight=False, emoji=False, soft_wrap=True)
            raise typer.Exit(code=2) from None

    return wrapper


#: A number in a progress note (a count, a speed), not one inside a name (joint1, q5).
_NUMBER = re.compile(r"(?<![A-Za-z_])[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def progress_mode() -> str:
    """``bar`` (a terminal), ``lines`` (a log) or ``off``: ``RX90_PROGRESS``, else by the terminal."""
    mode = os.environ.get("RX90_PROGRESS", "auto").strip().lower()
    if mode not in ("auto", "bar", "lines", "off"):
        raise Rx90Error(f"must be auto, bar, lines or off, got {mode!r}", field="RX90_PROGRESS")
    if mode == "auto":
        mode = "bar" if err_console.is_terminal else "lines"
    return mode


@contextmanager
def stage_progress(title: str, *, quiet: bool = False, every_s: float = 30.0) -> Iterator[Callable[[Any], None]]:
    """A progress callback for a stage: ``note(text)`` describes the current step.

    On a terminal: a transient Rich bar (spinner, step, elapsed time) on stderr. Otherwise (a log,
    a pipe, ``make``): one line ``title: step`` on stderr per new kind of step (the text with its
    numbers blanked out changes), and the current step again at most every ``every_s`` seconds,
    so a long run is never silent and a log is never flooded. ``quiet`` (``--json``): nothing.
    The environment variable ``RX90_PROGRESS`` overrides the choice: ``bar``, ``lines`` or ``off``
    (the test suite sets ``off``; ``auto``, the default, chooses by the terminal).
    """
    mode = progress_mode()
    if quiet or mode == "off":
        yield lambda note: None
        return
    if mode == "bar":
        from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=err_console,
                      transient=True) as bar:
            task = bar.add_task(title, total=None)
            yield lambda note: bar.update(task, description=f"{title}: {note}")
        return
    state = {"kind": None, "printed": time.monotonic()}

    def note(text: Any) -> None:
        text = str(text)
        kind, now = _NUMBER.sub("#", text), time.monotonic()
        if kind != state["kind"] or now - state["printed"] >= every_s:
            err_console.print(f"{title}: {text}", markup=False, highlight=False)
            state.update(kind=kind, printed=now)

    err_console.print(f"{title} ...", markup=False, highlight=False)
    yield note


def emit_json(summary: Any) -> None:
    """Print a JSON summary on stdout (plain, no colour codes)."""
    sys.stdout.write(json.dumps(summary, indent=2, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    try:
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_summary(out: Optional[Path], name: str, summary: dict) -> Optional[Path]:
    """Write the summary JSON next to the command's artefacts, atomically."""
    if out is None:
        return None
    from rx90.artefacts import save_json

    path = Path(out) / name
    save_json(path, summary)
    return path


# --------------------------------------------------------------------------------------------
# rx90 config check
# --------------------------------------------------------------------------------------------


@config_app.command("check")
@handles_errors
def config_check(
    file: Path = typer.Argument(..., help="Robot, seam or experiment config (YAML)."),
    as_json: bool = JsonOption,
    out: Optional[Path] = OutOption,
    force: bool = ForceOption,
) -> None:
    """Validate a config file and print its summary (robot: limits, parameters, what identify would refuse)."""
    from rx90.config import RobotConfig, load_config, summarise_config

    cfg = load_config(file)
    summary = {"file": str(file), **summarise_config(cfg)}
    if isinstance(cfg, RobotConfig):
        from rx90.config import inertia_warnings
        from rx90.model.arm.robot import config_report

        summary.update(config_report(cfg))
        summary["warnings"] = inertia_warnings(cfg) + summary.get("warnings", [])
    write_summary(out, f"{summary['name']}.config-check.json", summary)
    if as_json:
        emit_json(summary)
        return
    warned = f" ({len(summary['warnings'])} warning{'s' if len(summary['warnings']) > 1 else ''}, below)" if summary.get("warnings") else ""
    console.print(f"[bold]{file}[/bold]: valid {summary['kind']} config [cyan]{summary['name']}[/cyan]{warned}")
    if summary["kind"] == "robot":
        table = Table("joint", escape("q_min [deg]"), escape("q_max [deg]"), escape("qd_max [deg/s]"), box=None)
        for j, ((lo, hi), vmax) in enumerate(zip(summary["limits_deg"], summary["qd_max_deg_s"]), start=1):
            table.add_row(str(j), f"{lo:g}", f"{hi:g}", f"{vmax:g}")
        console.print(table)
        kinematics = f"URDF {cfg.kinematics.urdf}" if summary["kinematics"] == "urdf" else f"{summary['kinematics']} DH"
        console.print(
            f"kinematics {kinematics}, payload {summary['payload_kg']:g} kg, "
            f"friction {summary['friction']}, spring {'yes' if summary['spring'] else 'no'}, "
            f"closed-form IK {'yes' if summary['closed_form_ik'] else 'no'}",
            markup=False,
        )
        console.print(f"{summary['parameter_count']} parameters: {' '.join(summary['parameter_names'])}", markup=False)
        for warning in summary["warnings"]:
            console.print(f"[yellow]warning[/yellow]: {escape(warning)}")


# --------------------------------------------------------------------------------------------
# rx90 artefacts show
# --------------------------------------------------------------------------------------------


@artefacts_app.command("show")
@handles_errors
def artefacts_show(
    file: Path = typer.Argument(..., help="A Parquet, HDF5 or JSON artefact written by rx90."),
    as_json: bool = JsonOption,
    out: Optional[Path] = OutOption,
    force: bool = ForceOption,
) -> None:
    """Show an artefact's schema, provenance and a summary of its contents."""
    from rx90.artefacts import describe

    info = describe(file)
    write_summary(out, f"{Path(file).name}.describe.json", info)
    if as_json:
        emit_json(info)
        return
    console.print(f"[bold]{file}[/bold]  schema [cyan]{info.get('schema')}[/cyan]")
    for key, value in info.items():
        if key in {"schema", "contents"}:
            continue
        console.print(f"  {key}: {value}", markup=False, highlight=False)
    contents = info.get("contents")
    if contents:
        console.print("  contents:")
        console.print(json.dumps(contents, indent=2, default=_json_default), markup=False, highlight=False)


# --------------------------------------------------------------------------------------------
# rx90 import
# --------------------------------------------------------------------------------------------


@app.command("import")
@handles_errors
def import_log(
    robot: Path = RobotOption("Robot config: its gear matrix and motor constants convert motor-side logs."),
    positions: Optional[Path] = typer.Option(None, "--positions", help="Log with the joint (or motor, --side motor) positions: CSV, Parquet or FILE.mat:STRUCT.FIELD (e.g. run_A.mat:rec.act_pos_mot_deg)."),
    torques: Optional[Path] = typer.Option(None, "--torques", help="Log with the motor torques [N·m] (joint or motor side, --torque-side); may be the positions file."),
    currents: Optional[Path] = typer.Option(None, "--currents", help="Log with the motor currents [A] instead of torques (thesis 2.6); may be the positions file."),
    velocities: Optional[Path] = typer.Option(None, "--velocities", help="Log with the joint (or motor) velocities (--velocity-unit), optional."),
    link_positions: Optional[Path] = typer.Option(None, "--link-positions", help="Link-side joint angles (secondary encoders, joint side), optional; e.g. run_A.mat:rec.act_pos_se_deg."),
    link_joints: Optional[str] = typer.Option(None, "--link-joints", help="The joints that have link-side encoders, e.g. 1,2,3 (default: all six); the other joints' rows are not written."),
    references: Optional[Path] = typer.Option(None, "--references", help="The controller's reference angles (written as qr1..qr6), optional; e.g. run_A.mat:rec.ref_pos_deg."),
    position_errors: Optional[Path] = typer.Option(None, "--position-errors", help="The controller's position error as logged (written as e1..e6, no offset), optional."),
    rosbag: Optional[Path] = typer.Option(None, "--rosbag", help="A ROS 2 bag folder instead of --positions: sensor_msgs/JointState position, velocity, effort (rad, rad/s, N·m)."),
    topic: str = typer.Option("/joint_states", "--topic", help="The bag's JointState topic."),
    joint_names: Optional[str] = typer.Option(None, "--joint-names", help="The bag's names of joints 1..6, comma-separated (default: the names ending in 1..6)."),
    columns: Optional[list[str]] = typer.Option(None, "--columns",
                                                help="[SIGNAL=]COLS: six names, 0-based indices or ranges A-B (e.g. Joint_1,...,Joint_6 or "
                                                     "torques=7-12); repeat per signal. Default: q1..q6/tau1..tau6/i1..i6/qd1..qd6, "
                                                     "else the first six numeric columns."),
    time_column: Optional[str] = typer.Option(None, "--time-column", help="Time column [s] (name or 0-based index)."),
    time_field: Optional[Path] = typer.Option(None, "--time", help="Time vector [s] of .mat logs, FILE.mat:STRUCT.FIELD (e.g. run_A.mat:rec.time_cont); it also tells samples from joints."),
    sample_rate: Optional[str] = typer.Option(None, "--sample-rate", help="Sample rate when there is no time column, e.g. 5000 or '5 kHz' (with --resample: the grid's rate; with a time column: checked against it)."),
    time_unit: str = typer.Option("s", "--time-unit", help="Unit of the time column or field: s, ms, us or ns."),
    resample: str = typer.Option("none", "--resample", help="Jittered time stamps onto a uniform grid at the median step: linear or cubic interpolation; none refuses them."),
    max_gap: float = typer.Option(3.0, "--max-gap", help="With --resample: refuse a time step longer than this many nominal steps."),
    side: str = typer.Option("joint", "--side", help="motor: positions, velocities, references and torques are motor side (q = T^-1 phi, tau = T^T tau_m, thesis 2.3); joint: joint side."),
    torque_side: Optional[str] = typer.Option(None, "--torque-side", help="The torques' side alone, motor or joint (default: as --side); motor: tau = T^T tau_m with the config's gear ratios."),
    position_unit: str = typer.Option("rad", "--position-unit", help="Unit of positions, link-side angles, references, position errors and bare --joint-offsets: rad or deg."),
    velocity_unit: str = typer.Option("rad/s", "--velocity-unit", help="Unit of velocities: rad/s or deg/s."),
    joint_offsets: Optional[str] = typer.Option(None, "--joint-offsets", "--joint-offset", help="Model angle at the controller's zero, per joint, in --position-unit or with units, e.g. 0,-90,90,0,0,0 (q = q_log + offset)."),
    experiment: Optional[str] = typer.Option(None, "--experiment", help="Experiment name (metadata and file name; default: the file's metadata, else the positions file's stem)."),
    out: Path = typer.Option(Path("artefacts/import"), "--out", help="Folder for <experiment>.parquet (measurement/1), its figure and summary."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Convert a robot controller's logs (CSV, Parquet, MATLAB .mat fields or a ROS 2 bag) into measurement/1."""
    from rx90.pipeline.import_log import run_import

    result = run_import(robot_path=robot, positions=positions, torques=torques, currents=currents, velocities=velocities,
                        link_positions=link_positions, link_joints=link_joints, references=references,
                        position_errors=position_errors, rosbag=rosbag, topic=topic, joint_names=joint_names,
                        columns=columns or (), time_column=time_column, time=time_field, sample_rate=sample_rate, time_unit=time_unit, resample=resample,
                        max_gap=max_gap, side=side, torque_side=torque_side, position_unit=position_unit,
                        velocity_unit=velocity_unit, joint_offsets=joint_offsets, experiment=experiment, out=out, force=force)
    s = result.summary
    if as_json:
        emit_json({**s, "skipped": result.skipped})
        return
    console.print(f"{s['experiment']} measurement -> {result.measurement_path}" + (" (up to date, not recomputed)" if result.skipped else ""),
                  markup=False)
    console.print(f"{s['samples']} samples at {s['sample_rate_hz']:g} Hz ({s['duration_s']:.6g} s; time from {s['time']}), "
                  f"{s['side']} side, torque from {s['torque_from']}"
                  + (f" ({s['torque_side']} side)" if s.get("torque_side") not in (None, s["side"]) else ""), markup=False)
    if s.get("resampled"):
        r = s["resampled"]
        steps = r["from_steps_ms"]
        console.print(f"resampled ({r['method']}) onto a {r['step_ms']:.6g} ms grid from steps of {steps['min']:.6g}/"
                      f"{steps['median']:.6g}/{steps['max']:.6g} ms (min/median/max)", markup=False)
    for signal, names in s["columns"].items():
        console.print(f"  {signal}: {', '.join(map(str, names))}", markup=False)
    table = Table("joint", escape("q range [deg]"), escape("tau rms [N·m]"), box=None)
    for j in range(6):
        lo, hi = (v * 180.0 / 3.141592653589793 for v in s["q_range_rad"][j])
        table.add_row(str(j + 1), f"{lo:.2f} .. {hi:.2f}", f"{s['tau_rms_Nm'][j]:.4g}")
    console.print(table)
    console.print(f"figures: {', '.join(Path(p).name for p in result.figures)}")


# --------------------------------------------------------------------------------------------
# rx90 fit-friction
# --------------------------------------------------------------------------------------------


@app.command("fit-friction")
@handles_errors
def fit_friction(
    data: Path = typer.Option(..., "--data", help="Stribeck plateaus (stribeck/1 Parquet)."),
    robot: Optional[Path] = typer.Option(
        None, "--robot", help="Robot config: which tribological model (gear or bearing) each friction model gets.",
        show_default="none: gear models, the bearing model for wrist model b (thesis 3.50b)"),
    out: Path = typer.Option(Path("artefacts/friction"), "--out", help="Folder for friction.parquet and figures."),
    fast_velocity: float = typer.Option(0.5, "--fast-velocity", help="Plateaus at least this fast [rad/s] fix the viscous part (thesis 3.54)."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Fit the tribological friction models (thesis 3.48/3.50) and the classic model on Stribeck curves."""
    from rx90.pipeline.fit_friction import run_fit_friction

    with stage_progress("fit-friction", quiet=as_json) as note:
        result = run_fit_friction(
            data=data, out=out, robot=robot, fast_velocity=fast_velocity, force=force,
            progress=lambda key: note(f"fitting model {key}"),
        )
    if as_json:
        emit_json({"models": result.summary["models"], "friction": str(result.friction_path), "skipped": result.skipped})
        return
    state = " (up to date, not recomputed)" if result.skipped else ""
    console.print(f"friction models -> {result.friction_path}{state}")
    table = Table("model", "kind", "T_aBL [N·m]", "qd_s [rad/s]", "delta_a", escape("c_v | T_vl"), escape("delta_v | qd_l"),
                  "rms log err", "classic", box=None)
    for key, m in result.summary["models"].items():
        viscous = m.get("c_v", m.get("T_vl"))
        power = m.get("delta_v", m.get("qd_l"))
        table.add_row(key, m["kind"], f"{m['T_aBL']:.4g}", f"{m['qd_s']:.4g}", f"{m['delta_a']:.3g}", f"{viscous:.4g}",
                      f"{power:.4g}", f"{m['rms_log_error']:.4f}", f"{m['classic_rms_log_error']:.4f}")
    console.print(table)
    for key, m in result.summary["models"].items():
        if "beta_K" in m:
            console.print(f"model {key}: c_v ∝ exp(β/T) with β = {m['beta_K']:.0f} ± {m['beta_std_K']:.0f} K")
    console.print(f"figures: {', '.join(Path(p).name for p in result.figures)}")


# --------------------------------------------------------------------------------------------
# rx90 identify, rx90 validate
# --------------------------------------------------------------------------------------------


def _residual_table(joints: list[dict]) -> Table:
    """Per-joint rms and relative rms residual (identify, validate)."""
    table = Table("joint", escape("rms residual [N·m]"), "relative rms", box=None)
    for row in joints:
        table.add_row(str(row["joint"]), f"{row['rms_residual']:.4g}", f"{row['relative_rms']:.4f}")
    return table


#: What to do when identified link parameters are not physically realisable (thesis 4.3: the data
#: leave some combinations unconstrained; the SVD estimate is then free to leave the feasible set).
NOT_REALISABLE_ADVICE = (
    "  what to do: identify with --method consistent (per-link pseudo-inertia >= 0, pulled toward the priors "
    "where the data are blind); or excite more (rx90 excite, more --repeats in rx90 measure excitation, or "
    "several --data files); or check the payload prior (tool.payload in the robot config) and --friction; "
    "fewer --singular-values keeps the priors where the data are weak"
)


@app.command("identify")
@handles_errors
def identify(
    robot: Path = RobotOption("Robot config (priors, drives, friction models)."),
    data: list[Path] = typer.Option(..., "--data", help="measurement/1 file(s); repeat the option for several."),
    friction: Optional[Path] = typer.Option(None, "--friction", help="friction/1 from rx90 fit-friction (fixed nonlinear friction parameters)."),
    friction_magnitudes: str = typer.Option("combined", "--friction-magnitudes",
                                            help="With --friction: combined (its magnitudes and standard errors join the torques as measured values) "
                                                 "or free (the torques alone decide them, thesis 4.28)."),
    shape_toward: Optional[Path] = typer.Option(None, "--shape-toward", help="params/1 model to shape the null space toward (default: the priors)."),
    method: str = typer.Option("consistent", "--method", help="consistent (every link physically realisable, signs enforced, "
                                                             "pulled toward the priors where the data are blind), svd (the thesis's scaled truncated SVD), "
                                                             "wls (rows weighted by 1/sigma of each joint's residual), iv (IDIM-IV: instruments "
                                                             "from the closed loop simulated on the logged reference qr1..6), didim (the closed loop's torque output error, "
                                                             "Gauss-Newton from least squares) or auto (the least "
                                                             "held-out residual of the time blocks; every candidate's figure is listed)."),
    n_singular: Optional[int] = typer.Option(None, "--singular-values", help="Number of singular values (default: by time-block cross-validation)."),
    threshold: float = typer.Option(10.0, "--threshold", help="The thesis's rule sigma >= this x noise std, reported beside the cross-validation (thesis: 10)."),
    presliding: str = typer.Option("auto", "--presliding",
                                   help="Friction at reversals in the regressor: auto (switching, arctan and LuGre compared by the "
                                        "held-out residual), config (its friction.presliding), lugre, arctan, or switching (thesis 3.68)."),
    bandwidth: Optional[float] = typer.Option(None, "--bandwidth", help="Band limit (Hz) of the derived q̇, q̈ (default: the excitation's highest harmonic; non-periodic: twice the default cut-off, whatever --cutoff)."),
    cutoff: Optional[str] = typer.Option(None, "--cutoff", help="Cut-off of the parallel low-pass on torques and regressor [Hz], e.g. 20 or '20 Hz' (default: 5 x the motion's band)."),
    decimate: Optional[int] = typer.Option(None, "--decimate", help="Decimation after the parallel filter (default: as far as the cut-off allows)."),
    window: list[str] = typer.Option([], "--window", help="START:END [s], e.g. 12.5:40 or '20 s:50 s'; repeat for several, disjoint. Each window is a record of its own."),
    row_scaling: Optional[str] = typer.Option(None, "--row-scaling", help="Row balance of the joints (thesis 4.67): max_joint_torque (the config's "
                                                                        "drive limits, thesis 4.68) or measured (1/rms of each joint's measured torque); "
                                                                        "default: the config's drive.identification_row_scaling."),
    cabinet: Optional[Path] = typer.Option(None, "--cabinet", help="With --method iv/auto: a fitted cabinet.json (rx90 simulate --trajectory "
                                                                 "--fit-cabinet-on) whose controller simulates IV's instruments (default: the config's)."),
    out: Path = typer.Option(Path("artefacts/identify"), "--out", help="Folder for params.parquet, svd.h5 and figures."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Identify the robot's parameters (links, motor inertias, spring, friction magnitudes; rx90 config check lists
    them): parallel-filtered regressor, rank by cross-validation, physically consistent (thesis 4.3)."""
    from rx90 import options
    from rx90.pipeline.identify import run_identify

    windows = options.windows(window)
    cutoff = options.frequency(cutoff, "--cutoff")
    with stage_progress("identify", quiet=as_json) as note:
        result = run_identify(robot_path=robot, data=data, out=out, friction=friction, shape_toward=shape_toward,
                              n_singular=n_singular, threshold=threshold, presliding=presliding, bandwidth_hz=bandwidth,
                              cutoff_hz=cutoff, decimation=decimate, windows=windows, method=method,
                              friction_magnitudes=friction_magnitudes, row_scaling=row_scaling, cabinet=cabinet, force=force,
                              progress=note)
    s = result.summary
    if as_json:
        emit_json({k: v for k, v in s.items() if k != "figures"} | {"skipped": result.skipped})
        return
    console.print(f"identified {s['n_parameters']} parameters of {s['robot']} -> {result.params_path}"
                  + (" (up to date, not recomputed)" if result.skipped else ""))
    for warning in s.get("warnings", []):
        console.print(f"[yellow]warning[/yellow]: {escape(warning)}")
    rule = "" if s.get("n_singular_noise_rule") is None else f"; the {threshold:g} x noise rule: {s['n_singular_noise_rule']}"
    console.print(f"numerical rank {s['rank']}, singular values used {s['n_singular']} ({s.get('rank_selection', '')}{rule}), "
                  f"condition number {s['condition_number']:.3g}, {s['presliding']} friction at reversals"
                  + (f" (bristle stiffness x{s.get('presliding_stiffness_factor', 1.0):g})" if s["presliding"] == "lugre" else ""))
    for f in s.get("filter", []):
        console.print(f"parallel filter: {escape(f['description'])}")
    if s.get("friction_farthest"):
        far = s["friction_farthest"]
        console.print(f"friction magnitudes: friction/1's {len(s['friction_measured'])} combined with the torques as "
                      f"measured values; the farthest moved {far['name']} {far['shift_std']:+.1f} standard errors")
    elif s.get("friction_magnitudes") == "free":
        console.print("friction magnitudes: from the torques alone (--friction-magnitudes free)")
    for c in s.get("estimators") or []:  # --method wls / iv / auto: each estimator's held-out residual
        figure = "skipped: " + c["skipped"] if c.get("held_out_relative") is None else f"held-out residual {c['held_out_relative']:.4g}"
        iters = "" if not c.get("iterations") else \
            f", {len(c['iterations']) - 1} iterations ({'converged' if c.get('converged') else 'not converged'})"
        console.print(f"estimator {c['method']}: {figure}{iters}" + (" <- chosen" if c.get("chosen") else ""))
    console.print("residual of the filtered, decimated torques:")
    console.print(_residual_table(s["joints"]))
    if s.get("payload_mass_kg") is not None:
        from rx90.model.identification import PAYLOAD_NOT_IDENTIFIABLE

        seen = "" if s.get("payload_mass_identifiable", True) else f"; {PAYLOAD_NOT_IDENTIFIABLE}"
        pl = s.get("payload") or {}
        std = "" if pl.get("mass_std_kg") is None else f" ± {pl['mass_std_kg']:.3g}"
        console.print(f"payload mass {s['payload_mass_kg']:.3f}{std} kg (prior {s['payload_mass_prior_kg']:.3f} kg{seen})")
        if pl.get("com_m") and None not in pl["com_m"]:
            com = ", ".join(f"{c * 1e3:.1f}" + ("" if e is None else f" ± {e * 1e3:.2g}") for c, e in zip(pl["com_m"], pl["com_std_m"]))
            prior = ", ".join(f"{c * 1e3:.1f}" for c in pl["com_prior_m"])
            console.print(f"payload centre of mass [mm, link-6 frame] {com} (prior {prior})")
    for name, e in (s.get("spring") or {}).items():
        std = "" if e.get("std") is None else f" ± {e['std']:.3g}"
        console.print(f"spring {name} {e['value']:.4g}{std} (prior {e['prior']:.4g})")
    for link, reason in s["not_realisable"].items():
        console.print(f"[yellow]link {link} is not physically realisable: {escape(reason)}[/yellow]")
    if s["not_realisable"]:
        console.print(NOT_REALISABLE_ADVICE, markup=False)
    if s.get("uncertainty"):
        u = s["uncertainty"]
        loose = sorted(((n, e["relative_std_percent"]) for n, e in u["parameters"].items() if e["relative_std_percent"] is not None),
                       key=lambda x: -x[1])[:5]
        console.print(f"{len(u['parameters'])} identifiable parameters; the least certain: "
                      + ", ".join(f"{n} ±{v:.3g} %" for n, v in loose), markup=False)
        console.print(f"essential (held at the prior, a joint's rms residual rises > {100 * u['essential_threshold']:g} %): "
                      + (", ".join(u["essential"]) or "none"), markup=False)
    if s.get("consistency"):
        c = s["consistency"]
        console.print(f"consistent estimate ({c['status']}, {c['solve_time_s']:.2f} s): active constraints "
                      + (escape(", ".join(c["active_constraints"])) or "none")
                      + f"; {len(c['prior_decided'])} parameters decided by the priors")


@app.command("validate")
@handles_errors
def validate(
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); without it the robot config's priors are evaluated (how good is the CAD model?)."),
    data: Path = typer.Option(..., "--data", help="Another measurement (measurement/1)."),
    bandwidth: Optional[float] = typer.Option(None, "--bandwidth", help="Band limit (Hz) of the derived q̇, q̈ (default: the excitation's highest harmonic; non-periodic: twice the default cut-off, whatever --cutoff)."),
    lowpass: Optional[str] = typer.Option(None, "--cutoff", help="Cut-off of the parallel low-pass on torques and regressor for the filtered residual [Hz], e.g. 20 or '20 Hz' (default: identify's rule; --lowpass is its old name)."),
    decimate: Optional[int] = typer.Option(None, "--decimate", help="Decimation after that low-pass (default: as far as the cut-off allows)."),
    window: list[str] = typer.Option([], "--window", help="START:END [s], e.g. 12.5:40 or '20 s:50 s'; repeat for several, disjoint. Each window is a record of its own."),
    verdict: bool = typer.Option(False, "--verdict", help="Pass/fail per joint with the reason: residual against the noise floor, "
                                                          "bias over time blocks, parameters at the consistent estimator's bounds."),
    out: Optional[Path] = OutOption,
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Predicted versus measured torques of an identified model on another measurement, raw and filtered."""
    from rx90 import options
    from rx90.pipeline.identify import run_validate

    windows = options.windows(window)
    lowpass = options.frequency(lowpass, "--cutoff")
    result = run_validate(robot_path=robot, params=params, data=data, out=out, bandwidth_hz=bandwidth, lowpass_hz=lowpass,
                          decimation=decimate, windows=windows, verdict=verdict)
    s = result.summary
    if as_json:
        emit_json({k: s[k] for k in ("model", "joints", "joints_filtered", "joints_decimated", "validation", "filter",
                                     "decimated_filter", "presliding", "verdict") if k in s})
        return
    console.print(f"validation of {params if params is not None else 'the config priors'} on {data}")
    console.print("raw rate:")
    console.print(_residual_table(s["joints"]))
    for f in s["filter"]:
        console.print(f"filtered ({escape(f['description'])}):")
    console.print(_residual_table(s["joints_filtered"]))
    console.print(f"decimated ({escape(s['decimated_filter']['description'])}):")
    console.print(_residual_table(s["joints_decimated"]))
    if "priors" in s["validation"] and "identified" in s["validation"]:
        v = s["validation"]
        table = Table("joint", "priors raw", "identified raw", "priors / identified", "priors dec.", "identified dec.",
                      "priors / identified", box=None)
        for j in range(len(v["identified"]["raw"])):
            table.add_row(str(j + 1), *(f"{x:.4f}" for x in (v["priors"]["raw"][j], v["identified"]["raw"][j])),
                          f"{v['improvement']['raw'][j]:.2f}",
                          *(f"{x:.4f}" for x in (v["priors"]["decimated"][j], v["identified"]["decimated"][j])),
                          f"{v['improvement']['decimated'][j]:.2f}")
        console.print("relative rms, the config's priors against the identified model:")
        console.print(table)
    if "verdict" in s:
        v = s["verdict"]
        table = Table("joint", "verdict", "reason", box=None)
        for row in v["joints"]:
            table.add_row(str(row["joint"]), "pass" if row["pass"] else "fail", escape("; ".join(row["reasons"])))
        console.print(f"verdict: {'pass' if v['pass'] else 'fail'}"
                      + ("" if v["noise_assessed"] else " (noise floor unknown: not assessed)")
                      + ("" if v["constraints_assessed"] else " (no consistent estimate: bounds not assessed)"))
        console.print(table)
    if out is not None:
        console.print(f"report: {result.report_path}")


@app.command("export")
@handles_errors
def export(
    robot: Path = RobotOption("Robot config (DH; frames, limits, drives)."),
    urdf: Path = typer.Option(..., "--urdf", help="The URDF file to write."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); without it the config's priors."),
    out: Optional[Path] = OutOption,
    as_json: bool = JsonOption,
) -> None:
    """Write the identified, physically consistent model as URDF: inertial parameters per link (payload in link 6),
    rotor inertias and friction in the rx90 extension elements, <dynamics> for Pinocchio and MuJoCo."""
    from rx90.pipeline.export import run_export

    result = run_export(robot_path=robot, params=params, urdf=urdf)
    summary = {"urdf": str(result.urdf_path), "robot": result.robot, "params": None if params is None else str(params),
               "links": result.links}
    write_summary(out, "export.summary.json", summary)
    if as_json:
        emit_json(summary)
        return
    console.print(f"URDF of {result.robot} ({params if params is not None else 'the config priors'}) -> {result.urdf_path}",
                  markup=False)


# --------------------------------------------------------------------------------------------
# rx90 simulate
# --------------------------------------------------------------------------------------------


def _simulate_trajectory(trajectory, fit_on, duration, robot, params, out, as_json, cabinet=None) -> None:
    from rx90.pipeline.simulate_trajectory import run_fit_cabinet, run_simulate_trajectory

    if fit_on is not None:
        summary = run_fit_cabinet(fit_on=fit_on, predict=[trajectory], robot_path=robot, out=out, params=params,
                                  duration_s=duration)
        shown = summary["predicted"][0]
    else:
        shown = summary = run_simulate_trajectory(trajectory=trajectory, robot_path=robot, out=out, params=params,
                                                  duration_s=duration, cabinet=cabinet).summary
    if as_json:
        emit_json(summary)
        return
    if fit_on is not None:
        c = summary["controller"]
        console.print(f"cabinet fitted on {fit_on}: set-point delay {c['setpoint_delay']}, k_tff "
                      + " ".join(f"{k:.3f}" for k in c["k_tff"]))
    fmt = lambda xs: " ".join(f"{x:.2f}" for x in xs)  # noqa: E731
    console.print(f"{trajectory}: following-error ratio per joint {fmt(shown['following_error_ratio'])}")
    if "torque_ratio" in shown:
        console.print(f"  torque ratio {fmt(shown['torque_ratio'])}")
    b = shown["baselines"]
    console.print(f"  baselines: kinematic lag {fmt(b['kinematic_lag'])} ({b['kinematic_lag_fitted_on']}); "
                  f"K_pos lag {fmt(b['position_gain_lag'])}")


@app.command("simulate")
@handles_errors
def simulate_seam(
    seam: Optional[Path] = typer.Option(None, "--seam", help="Seam file (configs/seams/*.yaml)."),
    trajectory: Optional[Path] = typer.Option(None, "--trajectory", help="A logged joint reference (measurement/1 with "
                                              "qr1..6, e.g. from rx90 import): predict its following error and torques."),
    fit_cabinet_on: Optional[Path] = typer.Option(None, "--fit-cabinet-on", help="With --trajectory: first fit the KUKA-like "
                                                  "cabinet (delay, torque feed-forward gains) on this log, then predict."),
    cabinet: Optional[Path] = typer.Option(None, "--cabinet", help="With --trajectory: a fitted cabinet.json "
                                           "(from --fit-cabinet-on) to run the loop with."),
    duration: Optional[float] = typer.Option(None, "--duration", help="With --trajectory: the first this many seconds [s]."),
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); default: the config's priors."),
    method: str = typer.Option("nonlinear", "--method", help="Arm model: nonlinear, or ltv (perturbation method, thesis 5.3)."),
    ltv: Optional[Path] = typer.Option(None, "--ltv", help="ltv/2 file from rx90 preprocess (with --method ltv; default: linearise now)."),
    check: bool = typer.Option(False, "--check", help="With --method ltv: also run the nonlinear model and report the differences."),
    compare: Optional[Path] = typer.Option(None, "--compare", help="A measured run of this seam (rx90 measure seam) to compare the prediction with."),
    flexible: bool = typer.Option(False, "--flexible", help="Elastic joints from the robot config's 'flexibility' section; "
                                  "the path error is then the link-side focal point's, the static sag reported apart."),
    flexibility: Optional[Path] = typer.Option(None, "--flexibility", help="Elastic joints identified by rx90 fit-flexibility "
                                               "(flexibility/1); implies --flexible."),
    speed: Optional[str] = typer.Option(None, "--speed", help="Path speed(s) [mm/s]: V1,V2,... or START:STOP:STEP, e.g. 100,200,300, 100:500:100 or '0.2 m/s' (default: the seam's)."),
    radius: Optional[str] = typer.Option(None, "--radius", help="Corner radius (radii) [mm]: R1,R2,... or START:STOP:STEP, e.g. 100,50,25 or '25 mm' (default: the seam's)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the sensor noise."),
    out: Path = typer.Option(Path("artefacts/simulate"), "--out", help="Folder for simulation/1 files and figures."),
    bands: bool = typer.Option(False, "--bands", help="±2σ path-error band and probability of leaving the tolerance "
                               "from the identification covariance (needs --params with svd.h5 beside it)."),
    program: Optional[Path] = typer.Option(None, "--program", help="With --seam: a program for this seam and speed "
                                           "(program/1, e.g. from rx90 compensate) run instead of the seam's joint path."),
    taught: bool = typer.Option(False, "--taught", help="A taught program's view: the static sag left out of the path "
                                "error (default: an off-line program's, everything on the seam less the start-point offset)."),
    kinematics: Optional[Path] = typer.Option(None, "--kinematics", help="Calibrated kinematics (kinematics/1 from rx90 "
                                              "fit-kinematics): the model's DH table and focal point."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Predict the focal point's path error along a seam against the tolerance (thesis 5.4-5.5), or a logged
    reference's following error and motor torques (--trajectory)."""
    from rx90.pipeline.simulate import run_simulate

    if trajectory is not None:
        if cabinet is not None and fit_cabinet_on is not None:
            raise Rx90Error("give --cabinet or --fit-cabinet-on, not both", field="--cabinet")
        _simulate_trajectory(trajectory, fit_cabinet_on, duration, robot, params, out, as_json, cabinet)
        return
    if seam is None:
        raise Rx90Error("give --seam or --trajectory", field="--seam")

    from rx90 import options

    speeds = None if speed is None else options.quantity_list(speed, "speed", "--speed", unit="mm/s")
    radii = None if radius is None else options.quantity_list(radius, "length", "--radius", unit="mm")
    with stage_progress("simulate", quiet=as_json) as note:
        result = run_simulate(seam_path_file=seam, robot_path=robot, out=out, params=params, method=method,
                              speeds_mm_s=speeds, radii_mm=radii, seed=seed, ltv_file=ltv, check=check, compare=compare, force=force,
                              flexible=flexible, flexibility=flexibility, bands=bands, program=program, taught=taught,
                              kinematics=kinematics, progress=note)
    if as_json:
        emit_json(result.summary)
        return
    for run in result.runs:
        s = run.summary
        head = f"{s['seam']} at {s['speed_mm_s']:.0f} mm/s" + (f", r = {s['radius_mm']:g} mm" if s["radius_mm"] else "")
        verdict = "[green]within tolerance[/green]" if s["within_tolerance"] else "[red]OUT OF TOLERANCE[/red]"
        console.print(f"{head}: {verdict}; peak |y| {s['max_abs_error_y_mm']:.4f} mm, |z| {s['max_abs_error_z_mm']:.4f} mm "
                      f"(tolerance ±{s['tolerance_mm'][0]:g}/±{s['tolerance_mm'][1]:g} mm)")
        if s.get("view"):
            console.print(f"  {s['view']}{', compensated program' if s.get('compensated') else ''}: static part peak "
                          f"|y| {s['static_max_abs_y_mm']:.4f} mm, |z| {s['static_max_abs_z_mm']:.4f} mm; dynamic part "
                          f"|y| {s['dynamic_max_abs_y_mm']:.4f} mm, |z| {s['dynamic_max_abs_z_mm']:.4f} mm; start-point "
                          f"offset taken out y {s['located_offset_mm'][1]:.4f} mm, z {s['located_offset_mm'][2]:.4f} mm")
        if s.get("flexible"):
            sag = s["static_sag"]
            counted = "not counted in the path error (--taught)" if s.get("view", "").startswith("taught") else \
                "its variation along the seam counted in the path error"
            console.print(f"  elastic joints: resolver-side peak |y| {s['max_abs_resolver_error_y_mm']:.4f} mm, "
                          f"|z| {s['max_abs_resolver_error_z_mm']:.4f} mm; static sag up to {sag['max_abs_y_mm']:.3f} / "
                          f"{sag['max_abs_z_mm']:.3f} mm (y/z), spread along the seam {sag['spread_y_mm']:.3f} / "
                          f"{sag['spread_z_mm']:.3f} mm, {counted}")
        if s["emergency_stop"]:
            e = s["emergency_stop"]
            console.print(f"  [red]emergency stop[/red]: joint {e['joint']} following-error limit at t = {e['t']:.3f} s, {e['distance_mm']:.1f} mm along the seam")
        if s.get("current_limit"):
            spans = "; ".join(f"joint {c['joint']} at {c['i_max_A']:g} A for {c['duration_ms']:.0f} ms, {c['from_mm']:.1f}-"
                              f"{c['to_mm']:.1f} mm" for c in s["current_limit"])
            console.print(f"  [red]amplifier at its current limit[/red] ({spans}): the program asks more than the drive "
                          "gives, the deviation there is the saturated servo's"
                          + ("; the arc blend's curvature steps to 1/r where it meets the lines, a curvature-continuous "
                             "blend (blend: g2) has no step" if s.get("curvature_step") else ""))
        if s.get("comparison"):
            c = s["comparison"]
            console.print(f"  predicted vs measured: max difference y {c['max_abs_difference_mm'][0] * 1e3:.1f} um, "
                          f"z {c['max_abs_difference_mm'][1] * 1e3:.1f} um (rms {c['rms_difference_mm'][0] * 1e3:.1f}, "
                          f"{c['rms_difference_mm'][1] * 1e3:.1f} um)")
            if "true_max_abs_difference_mm" in c:
                console.print(f"  true focal point (tracker, located): measured peak |y| {c['true_max_abs_measured_mm'][0]:.4f} mm, "
                              f"|z| {c['true_max_abs_measured_mm'][1]:.4f} mm; predicted minus measured max "
                              f"{c['true_max_abs_difference_mm'][0] * 1e3:.1f} / {c['true_max_abs_difference_mm'][1] * 1e3:.1f} um (y/z)")
        for warning in s.get("linearisation_warnings", []):
            console.print(f"  [yellow]warning[/yellow]: {escape(warning)}")
        if s.get("band"):
            b = s["band"]
            console.print(f"  ±{b['sigmas']:g}σ band (identification covariance, {b['directions']} directions): "
                          f"σ up to {b['max_sigma_y_mm'] * 1e3:.3f} / {b['max_sigma_z_mm'] * 1e3:.3f} um (y/z), band peak "
                          f"|y| {b['max_abs_band_y_mm']:.4f} mm, |z| {b['max_abs_band_z_mm']:.4f} mm; probability of leaving "
                          f"the tolerance {b['probability_outside_tolerance']:.3g}")
        if s.get("check"):
            c = s["check"]
            console.print(f"  check against the nonlinear model: path-error difference max {c['path_error_difference_max_um']:.3f} um, "
                          f"median {c['path_error_difference_median_um']:.3f} um; torque difference p95 "
                          f"{max(c['torque_difference_p95_percent_of_max']):.3f} % of T_max; speed-up {c['speed_up']:.1f}x")
        for st in s["stretches"]:
            why = []
            if st["reversing_joints"]:
                why.append("joints " + ", ".join(map(str, st["reversing_joints"])) + " reverse velocity")
            if st["joints_at_limit"]:
                why.append("joints " + ", ".join(map(str, st["joints_at_limit"])) + " at a limit")
            if st.get("joints_at_current_limit"):
                at = st["joints_at_current_limit"]
                why.append(f"joint{'s' if len(at) > 1 else ''} " + ", ".join(map(str, at)) + " at the current limit")
            console.print(f"  out of tolerance {st['from_mm']:.1f}-{st['to_mm']:.1f} mm: peak y {st['peak_y_mm']:.3f} mm, "
                          f"z {st['peak_z_mm']:.3f} mm" + (f" ({'; '.join(why)})" if why else ""))
    if result.skipped:
        console.print("(up to date, not recomputed)")
    console.print(f"figures: {', '.join(p.name for p in result.figures)}")


# --------------------------------------------------------------------------------------------
# rx90 excite
# --------------------------------------------------------------------------------------------


@app.command("excite")
@handles_errors
def excite(
    robot: Path = RobotOption("Robot config (limits, T_max, priors)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the random trajectories (same seed, same trajectory)."),
    starts: int = typer.Option(4, "--starts", help="Optimiser starts (the best feasible random trajectories)."),
    harmonics: int = typer.Option(10, "--harmonics", help="Fourier harmonics per joint (thesis 4.75)."),
    omega0: float = typer.Option(math.pi / 4, "--omega0", help="Base angular frequency [rad/s] (pi/4: 8 s period).",
                                 show_default="pi/4 = 0.7854"),
    random_count: int = typer.Option(100, "--random-count", help="Feasible random trajectories to compare against."),
    max_iterations: int = typer.Option(80, "--max-iterations", help="SLSQP iterations per start."),
    floor_z: float = typer.Option(0.05, "--floor-z", help="TCP and wrist stay above this height [m]."),
    keep_out: Optional[list[str]] = typer.Option(None, "--keep-out", help="Keep-out box 'xmin,ymin,zmin,xmax,ymax,zmax' [m], repeatable."),
    out: Path = typer.Option(Path("artefacts/excite"), "--out", help="Folder for trajectory.parquet and figures."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Design an excitation trajectory maximising the smallest scaled singular value (thesis 4.74)."""
    from rx90.pipeline.excite import parse_keep_out_boxes, run_excite

    bars = progress_mode() == "bar"
    with stage_progress("excite", quiet=as_json or bars) as note:
        # on a terminal the stage draws its own bars (one per phase); in a log one line per phase
        report = (not as_json) if bars else (lambda e: note(f"{e.phase} {e.completed}/{e.total} {e.message}"))
        result = run_excite(robot_path=robot, out_dir=out, seed=seed, starts=starts, harmonics=harmonics, omega0=omega0,
                            random_count=random_count, max_iterations=max_iterations, floor_z=floor_z,
                            keep_out_boxes=parse_keep_out_boxes(keep_out) if keep_out else None, force=force,
                            progress=report)
    if as_json:
        emit_json(result.to_json())
        return
    s = result.summary
    console.print(f"excitation trajectory -> {result.trajectory_path}" + (" (up to date, not recomputed)" if result.skipped else ""))
    console.print(f"sigma_r {s['sigma_min']:.4g} (random: median {s['random_sigma_min_median']:.4g}, best "
                  f"{s['random_sigma_min_best']:.4g}); condition number {s['condition_number']:.4g}; "
                  f"log-det {s['log_det']:.4g}; rank {s['rank']}")


# --------------------------------------------------------------------------------------------
# rx90 preprocess
# --------------------------------------------------------------------------------------------


@app.command("preprocess")
@handles_errors
def preprocess(
    seam: Path = typer.Option(..., "--seam", help="Seam file (configs/seams/*.yaml)."),
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); default: the config's priors."),
    points: int = typer.Option(300, "--points", help="Linearisation points along the nominal trajectory."),
    speed: Optional[str] = typer.Option(None, "--speed", help="Path speed [mm/s], e.g. 200 or '0.2 m/s' (default: the seam's)."),
    radius: Optional[str] = typer.Option(None, "--radius", help="Corner radius [mm], e.g. 25 or '25 mm' (default: the seam's)."),
    out: Path = typer.Option(Path("artefacts/ltv"), "--out", help="Folder for the ltv/2 HDF5 file."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Linearise the arm along the seam's nominal trajectory into ltv/2 (thesis 5.3)."""
    from rx90.pipeline.preprocess import run_preprocess

    from rx90 import options

    result = run_preprocess(seam_path_file=seam, robot_path=robot, out=out, params=params, points=points,
                            speed_mm_s=options.speed_mm_s(speed), radius_mm=options.radius_mm(radius), force=force)
    if as_json:
        emit_json({**result.summary, "ltv": str(result.path), "skipped": result.skipped})
        return
    console.print(f"LTV model -> {result.path}" + (" (up to date, not recomputed)" if result.skipped else ""))
    console.print(", ".join(f"{k}: {v}" for k, v in result.summary.items() if not isinstance(v, (list, dict))), markup=False)


# --------------------------------------------------------------------------------------------
# rx90 compensate
# --------------------------------------------------------------------------------------------


@app.command("compensate")
@handles_errors
def compensate(
    seam: Path = typer.Option(..., "--seam", help="Seam file (configs/seams/*.yaml)."),
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); default: the config's priors."),
    flexibility: Optional[Path] = typer.Option(None, "--flexibility", help="Elastic joints identified by rx90 "
                                               "fit-flexibility (flexibility/1): the static sag is compensated."),
    flexible: bool = typer.Option(False, "--flexible", help="Elastic joints from the robot config's 'flexibility' section."),
    kinematics: Optional[Path] = typer.Option(None, "--kinematics", help="Calibrated kinematics (kinematics/1 from rx90 "
                                              "fit-kinematics): the model's DH table and focal point."),
    speed: Optional[str] = typer.Option(None, "--speed", help="Path speed [mm/s], e.g. 100 or '0.1 m/s' (default: the seam's)."),
    radius: Optional[str] = typer.Option(None, "--radius", help="Corner radius [mm], e.g. 25 or '25 mm' (default: the seam's)."),
    iterations: int = typer.Option(3, "--iterations", help="Iterative-learning updates after the static correction."),
    cutoff: Optional[str] = typer.Option(None, "--cutoff", help="Learning filter cut-off [Hz], e.g. 8 or '8 Hz' (default 8 Hz, at most "
                                           "0.7 x the model's lowest locked-rotor mode with elastic joints)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the sensor noise."),
    out: Path = typer.Option(Path("artefacts/compensate"), "--out", help="Folder for <seam>.program.parquet, summary and figure."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Write a compensated program: the seam's joint reference pre-distorted so that the model's focal point lies on
    the seam (static deflection by the exact inverse, then iterative learning on the simulated closed loop)."""
    from rx90 import options
    from rx90.pipeline.compensate import run_compensate

    speed, radius = options.speed_mm_s(speed), options.radius_mm(radius)
    cutoff = options.frequency(cutoff, "--cutoff")
    with stage_progress("compensate", quiet=as_json) as note:
        result = run_compensate(seam_path_file=seam, robot_path=robot, out=out, params=params, flexibility=flexibility,
                                flexible=flexible, kinematics=kinematics, speed_mm_s=speed, radius_mm=radius, iterations=iterations, cutoff_hz=cutoff, seed=seed,
                                force=force, progress=note)
    s = result.summary
    if as_json:
        emit_json({**s, "skipped": result.skipped})
        return
    console.print(f"{s['seam']} at {s['speed_mm_s']:.0f} mm/s, {escape(s['model'])}: predicted peak path error "
                  f"(start point located) per step:")
    for step in s["steps"]:
        console.print(f"  {step['step'] + ('' if step.get('kept', True) else ' (not kept)'):<14} |y| {step['max_abs_error_y_mm']:.4f} mm, |z| {step['max_abs_error_z_mm']:.4f} mm "
                      f"(static part {step['static_max_abs_y_mm']:.4f} / {step['static_max_abs_z_mm']:.4f}, dynamic "
                      f"{step['dynamic_max_abs_y_mm']:.4f} / {step['dynamic_max_abs_z_mm']:.4f} mm)")
    verdict = "[green]within tolerance[/green]" if s["within_tolerance"] else "[red]OUT OF TOLERANCE[/red]"
    console.print(f"compensated ({s['compensated_step']}, learning filter {s['cutoff_hz']:.1f} Hz): {verdict}, "
                  f"{s['reduction']:.1f}x smaller than uncompensated; program -> {s['program']}"
                  + (" (up to date, not recomputed)" if result.skipped else ""))


# --------------------------------------------------------------------------------------------
# rx90 max-speed
# --------------------------------------------------------------------------------------------


@app.command("max-speed")
@handles_errors
def max_speed(
    seam: Path = typer.Option(..., "--seam", help="Seam file (configs/seams/*.yaml)."),
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); default: the config's priors."),
    radius: Optional[str] = typer.Option(None, "--radius", help="Corner radius [mm], e.g. 25 or '25 mm' (default: the seam's)."),
    min_speed: str = typer.Option("10", "--min-speed", help="Lowest speed to search [mm/s], e.g. 10 or '0.01 m/s'; failing there means failing at every speed."),
    max_speed_mm_s: Optional[str] = typer.Option(None, "--max-speed", help="Highest speed to search [mm/s] (default: the seam's kinematic limit)."),
    speed_tolerance: float = typer.Option(0.005, "--speed-tolerance", help="Relative width of the final bisection bracket."),
    bands: bool = typer.Option(False, "--bands", help="Require the path-error band at the answer (needs --params with svd.h5 beside it)."),
    compensated: bool = typer.Option(False, "--compensated", help="Also the highest speed of the program rx90 compensate "
                                     "writes at each speed (nonlinear runs only: slower), beside the plain one."),
    flexibility: Optional[Path] = typer.Option(None, "--flexibility", help="Elastic joints identified by rx90 "
                                               "fit-flexibility (flexibility/1): the verdict includes the static sag."),
    flexible: bool = typer.Option(False, "--flexible", help="Elastic joints from the robot config's 'flexibility' section."),
    kinematics: Optional[Path] = typer.Option(None, "--kinematics", help="Calibrated kinematics (kinematics/1 from rx90 "
                                              "fit-kinematics): the model's DH table and focal point."),
    model_error: Optional[str] = typer.Option(None, "--model-error", help="The model's relative error rho in [0, 1), "
                                              "e.g. 0.05 or '5 %': a speed passes when peak + rho x the uncompensated "
                                              "program's peak + --margin is within the tolerance."),
    model_error_from: Optional[Path] = typer.Option(None, "--model-error-from", help="rho measured on the robot: the "
                                                    "truth sidecar (or saved --json, or its folder) of rx90 measure seam "
                                                    "--program welding a program of rx90 compensate (its "
                                                    "<seam>.compensate.json beside the program)."),
    margin: Optional[str] = typer.Option(None, "--margin", help="A constant path-error margin [mm] besides rho, "
                                         "e.g. 0.02 or '0.02 mm' (e.g. the held-out residual of rx90 fit-kinematics)."),
    model_error_of: str = typer.Option("deviation", "--model-error-of", help="What rho scales: 'deviation' (the "
                                       "uncompensated program's predicted peak: static sag variation and dynamic "
                                       "error) or 'dynamic' (its dynamic part; the static sag taken as known)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the sensor noise."),
    out: Path = typer.Option(Path("artefacts/max_speed"), "--out", help="Folder for <seam>.max_speed.json and the figure."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Highest speed within tolerance with no following-error trip (fast LTV search, nonlinear check).

    With --model-error RHO (or --model-error-from, RHO measured on the robot) and --margin MM the
    verdict keeps a margin for the model's error: peak + RHO x the uncompensated program's peak at
    that speed + MM within the tolerance (for --compensated, what the model gets wrong of the
    deviation the compensation removes; docs/compensation.md)."""
    from rx90 import options
    from rx90.pipeline.max_speed import run_max_speed

    radius = options.radius_mm(radius)
    low, high = options.speed_mm_s(min_speed, "--min-speed"), options.speed_mm_s(max_speed_mm_s, "--max-speed")
    if high is not None and high <= low:
        raise Rx90Error(f"must be above --min-speed ({low:g} mm/s), got {max_speed_mm_s!r}", field="--max-speed")
    with stage_progress("max-speed", quiet=as_json) as note:
        result = run_max_speed(seam_path_file=seam, robot_path=robot, out=out, params=params,
                               radius_mm=radius, min_speed_mm_s=low, max_speed_mm_s=high, tolerance=speed_tolerance,
                               bands=bands, seed=seed, force=force, compensated=compensated, flexibility=flexibility,
                               flexible=flexible, kinematics=kinematics,
                               model_error=options.fraction(model_error, "--model-error"),
                               model_error_from=model_error_from, margin_mm=options.margin_mm(margin),
                               model_error_of=model_error_of, progress=note)
    s = result.summary
    if as_json:
        emit_json(s)
        return
    me = s.get("model_error") or {}
    if me.get("model_error", 0.0) > 0 or me.get("margin_mm", 0.0) > 0:
        console.print(f"model-error margin: rho {me['model_error']:.4g} of the {me.get('model_error_of', 'deviation')} "
                      f"({me.get('source', 'given')}"
                      + (f" on {me['seam']} at {me['speed_mm_s']:.1f} mm/s" if me.get("seam") else "")
                      + f"), margin {me['margin_mm']:g} mm")
    if s.get("compensated"):
        c = s["compensated"]
        top = c["max_speed_mm_s"] if c["max_speed_mm_s"] is not None else c["highest_feasible_mm_s"]
        console.print(f"{s['seam']} compensated: " + (f"highest feasible [green]{top:.1f} mm/s[/green]; " if top else "")
                      + f"{escape(c['verdict'])} ({c['runs']['compensated']} compensated programs)")
    if s["max_speed_mm_s"] is None:
        colour = "yellow" if s.get("feasible_intervals_mm_s") else "red"  # intervals: feasible, not from the floor up
        console.print(f"{s['seam']}: [{colour}]{escape(s['verdict'])}[/{colour}]")
    else:
        console.print(f"{s['seam']}: max speed [green]{s['max_speed_mm_s']:.1f} mm/s[/green]; {escape(s['verdict'])} "
                      f"(limiting: {s['limiting']}; {s['runs']['ltv']} LTV runs, {s['runs']['nonlinear']} nonlinear)")
    if s.get("band"):
        b = s["band"]
        console.print(f"  band at that speed: σ up to {b['max_sigma_y_mm'] * 1e3:.3f} / {b['max_sigma_z_mm'] * 1e3:.3f} um (y/z), "
                      f"probability of leaving the tolerance {b['probability_outside_tolerance']:.3g}")
    elif s.get("band_note"):
        console.print(f"  no band: {escape(s['band_note'])}")
    console.print(f"  model: {escape(s['model'])}")
    console.print(f"-> {result.summary_path}" + (" (up to date, not recomputed)" if result.skipped else ""))


# --------------------------------------------------------------------------------------------
# rx90 fit-flexibility
# --------------------------------------------------------------------------------------------


@app.command("fit-flexibility")
@handles_errors
def fit_flexibility(
    data: Path = typer.Option(..., "--data", help="Impact test (measurement/1 from rx90 measure tap or a real robot's log)."),
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1): its inertia; default: the priors."),
    joints: Optional[str] = typer.Option(None, "--joints", help="Candidate elastic joints, e.g. 1,2,3 (uncoupled 1..4; default: all four, the data choose)."),
    static: Optional[Path] = typer.Option(None, "--static", help="Static load test (measurement/1 from rx90 measure static-load): "
                                          "every transmission's stiffness; the wrist's (5, 6) for the model."),
    out: Path = typer.Option(Path("artefacts/flexibility"), "--out", help="Folder for flexibility.json and figures."),
    link_encoders: Optional[bool] = typer.Option(None, "--link-encoders/--no-link-encoders", help="Transmission stiffness "
                                                 "from link-side encoders (q_link columns): deflection against the transmitted "
                                                 "torque. Default: on for a log (not an impact test) with q_link columns."),
    predict: Optional[Path] = typer.Option(None, "--predict", help="Link-encoder mode: another log whose deflection is "
                                           "predicted with the fitted k, lag, lost motion and offset."),
    published: Optional[str] = typer.Option(None, "--published", help="Link-encoder mode: published stiffness per "
                                            "link-encoder joint [N·m/rad] to compare, e.g. 4.58e6,7.52e6,4.10e6."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Stiffness and damping of elastic joints from an impact test, by output error through the closed loop;
    with link-side encoders, each transmission's stiffness from its deflection."""
    from rx90.pipeline.fit_flexibility import run_fit_flexibility

    from rx90 import options

    chosen = None if joints is None else [int(j) for j in options.number_list(joints, "--joints", integer=True)]
    with stage_progress("fit-flexibility", quiet=as_json) as note:
        result = run_fit_flexibility(data=data, robot_path=robot, out=out, params=params, joints=chosen, static=static,
                                     force=force, progress=note, link_encoders=link_encoders, predict=predict,
                                     published=options.number_list(published, "--published"))
    if as_json:
        emit_json({**result.summary, "flexibility": str(result.path), "skipped": result.skipped})
        return
    s = result.summary
    console.print(f"joint flexibility -> {result.path}" + (" (up to date, not recomputed)" if result.skipped else ""))
    if s.get("mode") == "link_encoders":
        _print_link_encoders(s)
        return
    for j in s["joints"]:
        console.print(f"  joint {j}: k = {s['stiffness_Nm_per_rad'][j - 1]:.4g} ± {s['stiffness_std_Nm_per_rad'][j - 1]:.2g} N·m/rad, "
                      f"d = {s['damping_Nm_s_per_rad'][j - 1]:.3g} N·m·s/rad (ζ = {s['damping_ratio'][j - 1]:.4f})")
    console.print(f"  lowest locked-rotor mode at the candle {s['frequency_hz_candle']:.2f} Hz"
                  + ("" if s["joints"] else " (extrapolated from the stiffness fitted above the band)"))
    for tap in s["taps"]:
        if tap.get("measured_peak_hz") is None:
            console.print(f"  {tap['label']}: no response above the sensor noise ({tap['response_snr']:.1f}x): the blow excites no joint mode")
        else:
            model = tap.get("model_peak_hz")
            console.print(f"  {tap['label']}: highest FRF peak in the band {tap['measured_peak_hz']:.2f} Hz, the model's nearest "
                          + (f"{model:.2f} Hz" if model is not None else "none (no joint of the model rings in the band)"))
    console.print(f"  rms residual {s['rms_residual_m_s2']:.3g} m/s² (start {s['rms_start_residual_m_s2']:.3g}, signal {s['rms_signal_m_s2']:.3g})")
    if s.get("rigid_within_band"):
        console.print(f"  [yellow]note[/yellow]: at the candle every fitted mode lies above the {s['band_hz'][1]:g} Hz band; "
                      f"joints {s['joints']} ring in it at the tap poses and bend under the seams' changing torques "
                      "(simulate with --flexibility)" if s["joints"] else
                      f"  [yellow]note[/yellow]: no candidate's fitted locked-rotor mode lies in the {s['band_hz'][1]:g} Hz band at "
                      "the tap poses; the joints act as rigid (simulate without --flexibility)")
    if s.get("static"):
        st = s["static"]
        console.print(f"  static load test ({st['loads']} loads, rms residual {st['residual_rms_m'] * 1e6:.1f} µm, "
                      f"{st['residual_rms_rad'] * 1e6:.0f} µrad):")
        for j in range(6):
            k, std = st["stiffness_Nm_per_rad"][j], st["stiffness_std_Nm_per_rad"][j]
            text = (f"k = {k:.4g} ± {std:.2g} N·m/rad" if k is not None else
                    f"rigid at this resolution (k ≥ {st['stiffness_lower_bound_Nm_per_rad'][j]:.3g} N·m/rad)")
            ratio = st["static_over_tap"][j]
            console.print(f"    joint {j + 1}: {text}" + (f", static / tap {ratio:.3f}" if ratio is not None else ""))
        console.print("  wrist (5, 6) from the static test " + ("in the model" if st["wrist_in_model"] else
                      f"not in the model: {st['wrist_reason']}"), markup=False)
    console.print(f"figures: {', '.join(Path(p).name for p in result.figures)}")


def _print_link_encoders(s: dict) -> None:
    enc = s["link_encoders"]
    console.print(f"  transmission stiffness from link-side encoders on joints {s['link_joints']} ({s['data']}); "
                  f"no estimate (0 = rigid in the model) on joints {enc['joints_without_link_encoder']}", markup=False)
    for r in enc["per_joint"]:
        k = (f"k = {r['stiffness_Nm_per_rad']:.3g} ± {r['stiffness_std_Nm_per_rad']:.2g} N·m/rad"
             if r["significant"] else f"no significant compliance (k ≥ {r['stiffness_lower_bound_Nm_per_rad'] or float('inf'):.3g} N·m/rad)")
        b = "b not identifiable (torque one-sided)" if r["backlash_b_urad"] is None else \
            f"lost motion b = {r['backlash_b_urad']:.0f} ± {r['backlash_b_std_urad']:.0f} µrad"
        console.print(f"  joint {r['joint']}: {k}; encoder lag {r['lag_ms']:.2f} ± {r['lag_std_ms']:.2f} ms; {b}; "
                      f"rms residual {r['rms_residual_urad']:.0f} of {r['rms_deflection_urad']:.0f} µrad "
                      f"(straight line without lag: k = {r['straight_line_stiffness_Nm_per_rad'] or float('inf'):.3g}, "
                      f"{r['straight_line_rms_residual_urad']:.0f} µrad)", markup=False)
        ls = r["link_side_estimate"]
        console.print(f"    link-side torque estimate: k = {ls['stiffness_Nm_per_rad'] or float('nan'):.3g}; motor minus link "
                      f"torque mean {r['motor_minus_link_torque_mean_Nm']:.0f}, rms {r['motor_minus_link_torque_rms_Nm']:.0f} "
                      f"of {r['transmitted_torque_rms_Nm']:.0f} N·m; residual per motor revolution "
                      f"{r['encoder_harmonics_urad']['1_per_motor_rev']:.0f} µrad", markup=False)
        if "published_Nm_per_rad" in r:
            console.print(f"    published {r['published_Nm_per_rad']:.3g} N·m/rad: {r['published_off_by_std']:+.1f} std of the "
                          f"compliance away; rms residual with it held {r['rms_residual_at_published_urad']:.0f} µrad", markup=False)
        if "prediction" in r:
            p = r["prediction"]
            rk = p["refit_stiffness_Nm_per_rad"]
            console.print(f"    predicted {Path(p['data']).name}: rms error {p['rms_residual_urad']:.0f} of {p['rms_deflection_urad']:.0f} µrad; "
                          f"refitted there k = " + (f"{rk:.3g} ± {p['refit_stiffness_std_Nm_per_rad']:.2g}" if rk else "not significant")
                          + f", lag {p['refit_lag_ms']:.2f} ms", markup=False)
    console.print(f"figures: {', '.join(Path(p).name for p in s['figures'])}")


# --------------------------------------------------------------------------------------------
# rx90 fit-tracking
# --------------------------------------------------------------------------------------------


@app.command("fit-tracking")
@handles_errors
def fit_tracking(
    data: list[Path] = typer.Option(..., "--data", help="Log(s) with set-points qr1..6 (excitation, ptp, seam); repeat the option for several."),
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); default: the priors."),
    flexibility: Optional[Path] = typer.Option(None, "--flexibility", help="Elastic joints (flexibility/1 from rx90 fit-flexibility)."),
    flexible: bool = typer.Option(False, "--flexible", help="Without --flexibility: the config's prior elastic joints (as simulate --flexible)."),
    duration: float = typer.Option(40.0, "--duration", help="Seconds of each log used, from its start [s]."),
    window: float = typer.Option(0.25, "--reversal-window", help="Window after each start, stop and reversal for c0 [s] (a duration; --window is its old name)."),
    gains: str = typer.Option("k_af,kv,kp", "--gains", help="Cabinet settings fitted per joint on the whole logs, in this order "
                              "(of k_af, kp, ki, kv, tau_in, tau_fb, tau_out, tau_ff); 'none': the config's."),
    refine: str = typer.Option("k_af,ki,kv,kp", "--refine-gains", help="Cabinet settings then refined together per joint by "
                               "Gauss-Newton on the logs' tracking error (of k_af, kp, ki, kv, tau_*); 'none': the scans' values."),
    laws: str = typer.Option("lugre,masing", "--laws", help="Pre-sliding laws of the closed loop compared, each with its own c0 "
                             "fit; the one that tracks the logs best is kept (lugre, masing, arctan, switching)."),
    out: Path = typer.Option(Path("artefacts/tracking"), "--out", help="Folder for params.parquet, tracking.json, figure."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """The closed loop fitted on a log's tracking error: cabinet delay and interpolation, its gains per joint, then the pre-sliding law and c0 per friction model."""
    from rx90.pipeline.fit_tracking import run_fit_tracking

    gain_fields = [] if gains.strip().lower() == "none" else [f.strip() for f in gains.split(",") if f.strip()]
    refine_fields = [] if refine.strip().lower() == "none" else [f.strip() for f in refine.split(",") if f.strip()]
    with stage_progress("fit-tracking", quiet=as_json) as note:
        result = run_fit_tracking(robot_path=robot, params=params, data=data, out=out, flexibility=flexibility,
                                  flexible=flexible, duration_s=duration, window_s=window, gain_fields=gain_fields,
                                  refine_fields=refine_fields,
                                  laws=[law.strip() for law in laws.split(",") if law.strip()], force=force, progress=note)
    if as_json:
        emit_json({**result.summary, "params": str(result.params_path), "skipped": result.skipped})
        return
    s = result.summary
    console.print(f"closed loop fitted on the tracking error -> {result.params_path}, {result.path}"
                  + (" (up to date, not recomputed)" if result.skipped else ""))
    gains_fit = s.get("gains")
    console.print("  cabinet: " + (", ".join(f"{k} {v}" for k, v in s["controller"].items()
                                             if not (gains_fit and k in gains_fit["fields"])) or "the config's"))
    if gains_fit:
        for f in gains_fit["fields"]:
            console.print(f"  {f} ({gains_fit['choice'][f]}) on the config's, per joint: "
                          + ", ".join(f"x{x:.3f}" for x in gains_fit["factors_on_config"][f]))
        for name, before, after in zip(s["data"], gains_fit["rms_mismatch_before_urad"], gains_fit["rms_mismatch_after_urad"]):
            console.print(f"  {Path(name).name}: rms tracking mismatch over the log [µrad], input gains -> fitted: "
                          + ", ".join(f"j{j + 1} {b:.1f} -> {a:.1f}" for j, (b, a) in enumerate(zip(before, after))
                                      if b is not None and a is not None))
    if len(s.get("presliding_laws", {})) > 1:
        console.print(f"  pre-sliding law: {s['presliding_law']} (tracking cost "
                      + ", ".join(f"{law} {v['cost']:.2f}" for law, v in s["presliding_laws"].items()) + ")")
    console.print(f"  c0 ({s['choice']}): " + ", ".join(f"{k} x{f:.2f} ({c:.3g} N·m/rad)" for k, f, c
                                                    in zip(s["models"], s["factors"], s["stiffness_Nm_per_rad"])))
    for name, before, after in zip(s["data"], s["rms_mismatch_input_urad"], s["rms_mismatch_fitted_urad"]):
        console.print(f"  {Path(name).name}: rms tracking mismatch after starts, stops, reversals [µrad], input -> fitted: "
                      + ", ".join(f"j{j + 1} {b:.1f} -> {a:.1f}" for j, (b, a) in enumerate(zip(before, after))
                                  if b is not None and a is not None))
    console.print(f"  {s['closed_loop_runs']} closed-loop runs")
    console.print(f"figures: {', '.join(Path(p).name for p in result.figures)}")


# --------------------------------------------------------------------------------------------
# rx90 measure stribeck | excitation | seam (the virtual robot)
# --------------------------------------------------------------------------------------------

EffectsOption = typer.Option(None, "--effects", help="Hidden effects NAME=VALUE,... (see rx90 measure --list-effects).")
SeedOption = typer.Option(0, "--seed", help="Seed of the sensor noise (same seed, same file).")
RobotSeedOption = typer.Option(None, "--robot-seed", min=0,
                               help="Which virtual robot (drawn around the data sheet; default: the config's "
                                    "virtual.robot_seed, else the demo's robot).")


@measure_app.callback()
def measure(
    ctx: typer.Context,
    list_effects: bool = typer.Option(False, "--list-effects", help="List the hidden-effect catalogue and exit."),
    as_json: bool = JsonOption,
) -> None:
    """Measure on the virtual robot; files look exactly like a real robot's converted logs."""
    if list_effects:
        from rx90.pipeline.measure import list_effects as catalogue

        effects = catalogue()
        if as_json:
            emit_json(effects)
        else:
            table = Table("effect", "default", "unit", "mechanism", box=None)
            for e in effects:
                table.add_row(e["name"], f"{e['default']:g}", escape(str(e.get("unit", ""))), escape(str(e.get("mechanism", e.get("description", "")))))
            console.print(table)
        raise typer.Exit()
    if ctx.invoked_subcommand is None:
        console.print(ctx.get_help())
        raise typer.Exit()


def _print_measure(result, as_json: bool) -> None:
    if as_json:
        emit_json({**result.summary, "skipped": result.skipped})
        return
    s = result.summary
    console.print(f"{s.get('experiment')} measurement -> {result.measurement_path}" + (" (up to date, not recomputed)" if result.skipped else ""))
    console.print(", ".join(f"{k}: {v}" for k, v in s.items() if k not in ("measurement", "truth", "experiment") and not isinstance(v, (list, dict))), markup=False)


@measure_app.command("stribeck")
@handles_errors
def measure_stribeck(
    robot: Path = RobotOption("Robot config (the nominal robot)."),
    effects: Optional[str] = EffectsOption,
    seed: int = SeedOption,
    robot_seed: Optional[int] = RobotSeedOption,
    quick: bool = typer.Option(False, "--quick", help="Fewer velocities and repeats (tests, previews)."),
    out: Path = typer.Option(Path("artefacts/measure"), "--out", help="Folder for stribeck.parquet."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Constant-velocity plateaus per joint and the wrist combinations of thesis (3.53) -> stribeck/1."""
    from rx90.pipeline.measure import run_measure_stribeck

    with stage_progress("measure stribeck", quiet=as_json) as note:
        result = run_measure_stribeck(robot=robot, out=out, robot_seed=robot_seed, effects=effects, seed=seed, quick=quick, force=force, progress=note)
    _print_measure(result, as_json)


@measure_app.command("excitation")
@handles_errors
def measure_excitation(
    robot: Path = RobotOption("Robot config (the nominal robot)."),
    trajectory: Optional[Path] = typer.Option(None, "--trajectory", help="trajectory/1 from rx90 excite (default: a documented Fourier trajectory)."),
    repeats: int = typer.Option(8, "--repeats", help="Repeats of the 4-period run (thesis: 8)."),
    slowed: Optional[float] = typer.Option(None, "--slowed", help="Run the trajectory this many times slower (>= 1; "
                                           "default: as designed, slowed x1.25 up to 3 times if the robot cannot follow it)."),
    test_mass: Optional[float] = typer.Option(None, "--test-mass", help="A known mass [kg] clamped to the head for this run "
                                              "(thesis 4.4.4; rx90 diagnose adds it to link 6 for this log)."),
    test_mass_com: Optional[str] = typer.Option(None, "--test-mass-com", help="Its centre x,y,z [m] in the flange frame "
                                                "(default: the payload's centre)."),
    effects: Optional[str] = EffectsOption,
    seed: int = SeedOption,
    robot_seed: Optional[int] = RobotSeedOption,
    out: Path = typer.Option(Path("artefacts/measure"), "--out", help="Folder for excitation.parquet."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Run an excitation trajectory in closed loop (4 periods x repeats) -> measurement/1."""
    from rx90.options import vector3
    from rx90.pipeline.measure import run_measure_excitation

    with stage_progress("measure excitation", quiet=as_json) as note:
        result = run_measure_excitation(robot=robot, out=out, robot_seed=robot_seed, trajectory=trajectory, effects=effects, seed=seed,
                                        repeats=repeats, slowed=slowed, test_mass=test_mass,
                                        test_mass_com=vector3(test_mass_com, "--test-mass-com"), force=force, progress=note)
    _print_measure(result, as_json)


@measure_app.command("ptp")
@handles_errors
def measure_ptp(
    robot: Path = RobotOption("Robot config (the nominal robot)."),
    moves: int = typer.Option(16, "--moves", help="Point-to-point moves between drawn poses (0.6 s standstill after each)."),
    effects: Optional[str] = EffectsOption,
    seed: int = SeedOption,
    robot_seed: Optional[int] = RobotSeedOption,
    out: Path = typer.Option(Path("artefacts/measure"), "--out", help="Folder for ptp.parquet."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Run point-to-point moves with standstills, a non-periodic log as a production program gives -> measurement/1."""
    from rx90.pipeline.measure import run_measure_ptp

    with stage_progress("measure ptp", quiet=as_json) as note:
        result = run_measure_ptp(robot=robot, out=out, robot_seed=robot_seed, moves=moves, effects=effects, seed=seed, force=force,
                                 progress=note)
    _print_measure(result, as_json)


@measure_app.command("seam")
@handles_errors
def measure_seam(
    seam: Path = typer.Option(..., "--seam", help="Seam file."),
    robot: Path = RobotOption("Robot config (the nominal robot)."),
    speed: Optional[str] = typer.Option(None, "--speed", help="Path speed [mm/s], e.g. 200 or '0.2 m/s' (default: the seam's)."),
    radius: Optional[str] = typer.Option(None, "--radius", help="Corner radius [mm], e.g. 25 or '25 mm' (default: the seam's)."),
    effects: Optional[str] = EffectsOption,
    seed: int = SeedOption,
    robot_seed: Optional[int] = RobotSeedOption,
    out: Path = typer.Option(Path("artefacts/measure"), "--out", help="Folder for seam_<name>.parquet."),
    program: Optional[Path] = typer.Option(None, "--program", help="A program for this seam and speed (program/1, e.g. "
                                           "from rx90 compensate) run instead of the seam's joint path."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Weld a seam on the virtual robot: measured joints, currents and focal-point path -> measurement/1."""
    from rx90 import options
    from rx90.pipeline.measure import run_measure_seam

    with stage_progress("measure seam", quiet=as_json) as note:
        result = run_measure_seam(robot=robot, seam=seam, out=out, robot_seed=robot_seed, effects=effects, seed=seed,
                                  speed=None if speed is None else options.speed_mm_s(speed) * 1e-3,
                                  radius=None if radius is None else options.radius_mm(radius) * 1e-3, program=program,
                                  force=force, progress=note)
    _print_measure(result, as_json)


@measure_app.command("tap")
@handles_errors
def measure_tap(
    robot: Path = RobotOption("Robot config (the nominal robot)."),
    effects: Optional[str] = EffectsOption,
    seed: int = SeedOption,
    robot_seed: Optional[int] = RobotSeedOption,
    quick: bool = typer.Option(False, "--quick", help="One pose, two axes, shorter records (tests, previews)."),
    out: Path = typer.Option(Path("artefacts/measure"), "--out", help="Folder for tap.parquet."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Impact test: strike the held welding head, log hammer force and head accelerometer -> measurement/1."""
    from rx90.pipeline.measure import run_measure_tap

    with stage_progress("measure tap", quiet=as_json) as note:
        result = run_measure_tap(robot=robot, out=out, robot_seed=robot_seed, effects=effects, seed=seed, quick=quick, force=force,
                                 progress=note)
    _print_measure(result, as_json)


@measure_app.command("static-load")
@handles_errors
def measure_static_load(
    robot: Path = RobotOption("Robot config (the nominal robot)."),
    effects: Optional[str] = EffectsOption,
    seed: int = SeedOption,
    robot_seed: Optional[int] = RobotSeedOption,
    quick: bool = typer.Option(False, "--quick", help="Two poses, shorter holds (tests, previews)."),
    out: Path = typer.Option(Path("artefacts/measure"), "--out", help="Folder for static_load.parquet."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Static load test: known wrenches on the held head, resolvers, load cell and laser tracker -> measurement/1."""
    from rx90.pipeline.measure import run_measure_static_load

    with stage_progress("measure static-load", quiet=as_json) as note:
        result = run_measure_static_load(robot=robot, out=out, robot_seed=robot_seed, effects=effects, seed=seed, quick=quick, force=force,
                                         progress=note)
    _print_measure(result, as_json)


@measure_app.command("poses")
@handles_errors
def measure_poses(
    robot: Path = RobotOption("Robot config (the nominal robot)."),
    poses: Optional[int] = typer.Option(None, "--poses", help="Held poses, spread over the seams' workspace "
                                        "(default 160: the calibration's own error falls as 1/sqrt(poses))."),
    effects: Optional[str] = EffectsOption,
    seed: int = SeedOption,
    robot_seed: Optional[int] = RobotSeedOption,
    out: Path = typer.Option(Path("artefacts/measure"), "--out", help="Folder for poses.parquet."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Laser-tracker poses: the focal point held at rest in N poses, read by a tracker -> measurement/1 (rx90 fit-kinematics)."""
    from rx90.pipeline.measure import run_measure_poses

    with stage_progress("measure poses", quiet=as_json) as note:
        result = run_measure_poses(robot=robot, out=out, **({} if poses is None else {"poses": poses}),
                                   robot_seed=robot_seed, effects=effects, seed=seed, force=force, progress=note)
    _print_measure(result, as_json)


# --------------------------------------------------------------------------------------------
# rx90 fit-kinematics
# --------------------------------------------------------------------------------------------


@app.command("fit-kinematics")
@handles_errors
def fit_kinematics(
    data: Path = typer.Option(..., "--data", help="Laser-tracker poses (measurement/1 from rx90 measure poses)."),
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1): its gravity for the sag; default: the priors."),
    flexibility: Optional[Path] = typer.Option(None, "--flexibility", help="Elastic joints (flexibility/1 from rx90 fit-flexibility): "
                                               "the link angles are the resolvers' less the static sag."),
    flexible: bool = typer.Option(False, "--flexible", help="Elastic joints from the robot config's 'flexibility' section."),
    holdout: int = typer.Option(8, "--holdout", help="The last N poses are left out of the fit and score it."),
    out: Path = typer.Option(Path("artefacts/kinematics"), "--out", help="Folder for kinematics.json and its figure."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Kinematic calibration: the modified-DH table and the focal point from laser-tracker poses -> kinematics/1."""
    from rx90.pipeline.fit_kinematics import run_fit_kinematics

    with stage_progress("fit-kinematics", quiet=as_json) as note:
        result = run_fit_kinematics(data=data, robot_path=robot, out=out, params=params, flexibility=flexibility,
                                    flexible=flexible, holdout=holdout, force=force, progress=note)
    s = result.summary
    if as_json:
        emit_json({**s, "kinematics": str(result.path), "skipped": result.skipped})
        return
    console.print(f"calibrated kinematics -> {result.path}" + (" (up to date, not recomputed)" if result.skipped else ""))
    console.print(f"  {escape(s['model'])}; link angles: {s['link_angles']}")
    console.print(f"  rank {s['rank']} of {s['parameters']} (identifiable only in combination, the dropped combinations at the data sheet's: "
                  f"{', '.join(s['unidentifiable']) or 'none'})")
    for key, label in (("fit", f"fit poses ({s['poses_fit']})"), ("held_out", f"held-out poses ({s['poses_held_out']})")):
        b, a = s[f"{key}_before"], s[f"{key}_after"]
        if b["n"]:
            console.print(f"  {label}: rms {b['rms_mm']:.4f} -> {a['rms_mm']:.4f} mm, max {b['max_mm']:.4f} -> {a['max_mm']:.4f} mm")
    from rx90.artefacts import load_json

    for p in load_json(result.path)["parameters"]:
        scale, unit = (1e3, "mm") if p["unit"] == "m" else (180.0 / 3.141592653589793 * 1e3, "mdeg")
        console.print(f"    {p['name']:<14} delta {p['delta'] * scale:+9.4f} ± {p['std'] * scale:.4f} {unit}"
                      + ("" if p["identifiable"] else " (in a dropped combination)"))
    console.print(f"  figure: {s['figures'][0]}")


# --------------------------------------------------------------------------------------------
# rx90 diagnose
# --------------------------------------------------------------------------------------------


@app.command("diagnose")
@handles_errors
def diagnose(
    robot: Path = RobotOption("Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); default: the priors."),
    data: Optional[list[Path]] = typer.Option(None, "--data", help="measurement/1 file(s) to diagnose; repeat the option."),
    max_effects: int = typer.Option(3, "--max-effects", help="Greedy passes: at most this many effects are named."),
    list_candidates: bool = typer.Option(False, "--list", help="List the catalogue of candidate effects and exit."),
    out: Path = typer.Option(Path("artefacts/diagnose"), "--out", help="Folder for diagnosis.json, params_augmented.parquet, figures."),
    tracking: bool = typer.Option(True, "--tracking/--no-tracking",
                                  help="Seam measurements: also diagnose the tracking error (closed loop on their references)."),
    tracking_names: bool = typer.Option(True, "--tracking-names/--no-tracking-names",
                                        help="Name effects in the tracking error (one closed-loop run per candidate column)."),
    window: list[str] = typer.Option([], "--window", help="START:END [s], e.g. 12.5:40 or '20 s:50 s'; repeat for several, disjoint. Each window is a segment of its own."),
    baseline: list[Path] = typer.Option([], "--baseline",
                                        help="Reference run of the same arm, the same experiment (one per --data, in "
                                             "order): diagnose what changed against its noise."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Find where model and measurement disagree, name the missing effect, add it, show the gap shrink."""
    from rx90.pipeline.diagnose import list_candidates as catalogue
    from rx90 import options
    from rx90.pipeline.diagnose import run_diagnose

    if list_candidates:
        entries = catalogue()
        if as_json:
            emit_json(entries)
            return
        table = Table("candidate", "joints", "description", box=None)
        for e in entries:
            table.add_row(e["name"], escape(str(e.get("joints", ""))), escape(str(e.get("description", ""))))
        console.print(table)
        return
    if not data:
        raise Rx90Error("give at least one measurement (--data) or --list", field="--data")
    with stage_progress("diagnose", quiet=as_json) as note:
        result = run_diagnose(robot_path=robot, params=params, data=data, out=out, force=force, max_effects=max_effects,
                              tracking=tracking, tracking_names=tracking_names,
                              windows=options.windows(window), baseline=baseline, progress=note)
    s = result.summary
    if as_json:
        emit_json(s)
        return
    if result.skipped:
        console.print("(up to date, not recomputed)")
    console.print(s.get("conclusion", ""), markup=False)
    for e in s["effects"]:
        console.print(f"  {e['name']} on joints {', '.join(map(str, e['joints']))}:", markup=False)
        for t in e["terms"]:
            console.print(f"    {t['term']}: {t['magnitude']:.4g} ± {t['std']:.2g} {t.get('unit', '')}", markup=False)
    before, after = s["residual_rms_before"], s["residual_rms_after"]
    table = Table("joint", "residual rms before [N·m]", "after [N·m]", box=None)
    for j, (b, a) in enumerate(zip(before, after), start=1):
        table.add_row(str(j), f"{b:.4g}", f"{a:.4g}")
    console.print(table)
    for u in s.get("unexplained", []):
        windows = ", ".join(f"{w['t_start']:.2f}-{w['t_end']:.2f} s ({w['regime']})" for w in u.get("windows", [])[:3])
        console.print(f"  joint {u['joint']}: unexplained: {u.get('note', 'structured residual')}, rms {u['rms']:.3g} N·m "
                      f"(noise {u['noise']:.3g}); worst windows {windows}", markup=False)
    for seam in s.get("tracking", {}).get("seams", []):
        worst = ", ".join(f"joint {w['joint']} {w['t_start']:.2f}-{w['t_end']:.2f} s" for w in seam["worst_windows"][:3])
        line = f"tracking {seam['file']}: {seam['conclusion']}; worst windows {worst}"
        if "path_error_difference" in seam:
            y, z = seam["path_error_difference"]["max_abs_mm"][1:3]
            line += f"; path error measured - simulated up to {y:.3f} mm (y), {z:.3f} mm (z)"
        console.print(line, markup=False)
    console.print(f"augmented model -> {result.params_path}; figures: {', '.join(Path(p).name for p in result.figures)}")


# --------------------------------------------------------------------------------------------
# rx90 sweep
# --------------------------------------------------------------------------------------------


@app.command("sweep")
@handles_errors
def sweep(
    seams: str = typer.Option(..., "--seams", help="Seam files, comma-separated; a bare name takes the first's folder (configs/seams/line.yaml,corner_fixed.yaml)."),
    speeds: str = typer.Option(..., "--speeds", help="Path speeds [mm/s]: START:STOP:STEP (stop included) or V1,V2,..., e.g. 100:500:50 or '0.1 m/s,0.2 m/s'."),
    placements: Path = typer.Option(..., "--placements", help="Cell file with the workpiece placements (configs/cells/*.yaml)."),
    robot: Path = typer.Option(Path("configs/robots/rx90b.yaml"), "--robot", help="Robot config."),
    params: Optional[Path] = typer.Option(None, "--params", help="Identified model (params/1); default: the config's priors."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Local Dask worker processes (1 thread each); default: the cores."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler (tcp://host:8786)."),
    connect_timeout: float = typer.Option(5.0, "--connect-timeout", help="Seconds to reach --scheduler before giving up."),
    serial: bool = typer.Option(False, "--serial", help="Run every task in this process, without Dask."),
    refine: int = typer.Option(0, "--refine", help="Bisection steps above each highest feasible grid speed."),
    seed: int = typer.Option(0, "--seed", help="Seed of the sensor noise (the same for every row)."),
    resume: bool = typer.Option(False, "--resume", help="Take the rows an interrupted run of the same inputs checkpointed; compute only the rest."),
    compensated: bool = typer.Option(False, "--compensated", help="Also each row's program compensated for the model "
                                     "(rx90 compensate; about five nonlinear runs a row): the speeds with compensation beside those without."),
    flexibility: Optional[Path] = typer.Option(None, "--flexibility", help="Elastic joints identified by rx90 "
                                               "fit-flexibility (flexibility/1): every row's verdict includes the static sag."),
    flexible: bool = typer.Option(False, "--flexible", help="Elastic joints from the robot config's 'flexibility' section."),
    kinematics: Optional[Path] = typer.Option(None, "--kinematics", help="Calibrated kinematics (kinematics/1 from rx90 "
                                              "fit-kinematics): the model's DH table and focal point."),
    out: Path = typer.Option(Path("artefacts/sweep"), "--out", help="Folder for sweep.parquet, its summary and the maps."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """Seams x speeds x workpiece placements on Dask: the highest feasible speed and the best placement."""
    from contextlib import nullcontext

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from rx90.pipeline.sweep import SweepInterrupted, run_sweep

    from rx90.options import path_list, quantity_list

    seam_files = path_list(seams)
    speeds = ",".join(f"{v:.12g}" for v in quantity_list(speeds, "speed", "--speeds", unit="mm/s"))  # [mm/s], units read
    bar = None
    if not as_json and progress_mode() == "bar":  # a terminal: a bar of runs done; a log: the shared notes
        bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                       TimeRemainingColumn(), console=err_console, transient=True)
    with (bar or nullcontext()), stage_progress("sweep", quiet=as_json or bar is not None) as note:
        task = bar.add_task("sweep", total=None) if bar is not None else None

        def progress(done: int, total: int, what: str) -> None:
            if bar is not None:
                bar.update(task, completed=done, total=total, description=what)
            else:
                note(f"{done} of {total} runs done")  # numbers only: a log gets a line every 30 s

        try:
            result = run_sweep(seam_files=seam_files, speeds=speeds, cell_file=placements, robot_path=robot, out=out,
                               params=params, workers=workers, scheduler=scheduler, serial=serial,
                               connect_timeout=connect_timeout, refine=refine, seed=seed, force=force, resume=resume,
                               compensated=compensated, flexibility=flexibility, flexible=flexible, kinematics=kinematics,
                               progress=progress)
        except SweepInterrupted as stop:
            err_console.print(f"interrupted: {stop.rows} rows checkpointed in {stop.folder}; the same command with --resume "
                              "computes only the rest", markup=False, highlight=False, soft_wrap=True)
            raise typer.Exit(code=130) from None
    s = result.summary
    if as_json:
        emit_json(s)
        return
    if result.skipped:
        console.print("(up to date, not recomputed)")
    c = s["counts"]
    reused = f", {s['reused_rows']} reused from the checkpoint" if s.get("reused_rows") else ""
    console.print(f"{s['rows']} runs ({c['ok']} simulated, {c['unreachable']} unreachable, {c['failed']} failed{reused}) on "
                  f"{s['executor']} in {s['elapsed_s']:.1f} s; model: {s['model']}", markup=False)
    part = s["best_placement"]["part_speed_per_placement_mm_s"]
    table = Table("placement", *[escape(seam) for seam in s["seams"]], "whole part", title="highest feasible speed [mm/s]", box=None)
    cells = {(h["seam"], h["placement"]): h for h in s["highest_feasible"]}
    for p in s["placements"]:
        row = []
        for seam in s["seams"]:
            h = cells[(seam, p["name"])]
            row.append("unreachable" if not h["reachable"] else
                       f"{h['highest_feasible_mm_s']:.0f}" if h["highest_feasible_mm_s"] else "none")
        table.add_row(escape(p["name"]), *row, f"{part[p['name']]:.0f}" if part[p["name"]] else "none")
    console.print(table)
    for label, best in (("", s["best_placement"]),) + ((("compensated: ", s["compensated"]["best_placement"]),)
                                                       if s.get("compensated") else ()):
        if best["speed_mm_s"]:
            console.print(f"{label}best placement: {best['placement']} (every seam up to {best['speed_mm_s']:.0f} mm/s; "
                          f"slowest seam {best['bottleneck_seam']})", markup=False)
        else:
            console.print(f"{label}no placement welds every seam within tolerance at any of the speeds; the most seams at "
                          f"{best['placement']}: {best['feasible_seams']} of {len(s['seams'])} (not: "
                          f"{', '.join(best['infeasible_seams'])})", markup=False)
    for u in s["unreachable"]:
        console.print(f"  unreachable: seam {u['seam']} at placement {u['placement']} "
                      f"({', '.join(f'{v:g}' for v in u['speeds_mm_s'])} mm/s): {u['reason']}", markup=False)
    for f in s["failed_tasks"]:
        console.print(f"  [red]failed[/red]: {escape(f['task'])}: {escape(f['reason'])}")
    console.print(f"table -> {result.table_path}; figures: {', '.join(Path(p).name for p in result.figures)}")


# --------------------------------------------------------------------------------------------
# rx90 report
# --------------------------------------------------------------------------------------------


@app.command("report")
@handles_errors
def report(
    run_dir: Path = typer.Argument(..., help="A run's artefact folder (e.g. artefacts/)."),
    page: Optional[Path] = typer.Option(None, "--out", show_default="RUN_DIR/report.html", help="The HTML file to write."),
    readme: Optional[Path] = typer.Option(None, "--readme", help="Quote the run's summary.md in this file's demo-summary block (make demo: docs/demo.md)."),
    front: Optional[Path] = typer.Option(None, "--front", help="Quote the seam verdicts in this file's demo-verdict block (make demo: README.md)."),
    as_json: bool = JsonOption,
    force: bool = ForceOption,
) -> None:
    """One self-contained HTML page of a run: every stage's summary, seam verdicts, identification, diagnosis, sweep maps."""
    from rx90.pipeline.report import run_report

    # --out names a file here, not a folder (hence not ``out``: the shared folder check would refuse an existing
    # page); its folder gets that check, first, as every command's --out
    if page is not None:
        try:
            check_output_folder(Path(page).parent)
        except Rx90Error as exc:
            raise Rx90Error(exc.message, file=page, field="--out") from None
    result = run_report(run_dir=run_dir, out=page, readme=readme, front=front)
    s = result.summary
    if as_json:
        emit_json(s)
        return
    console.print(f"report -> {result.path} ({s['bytes'] / 1e6:.1f} MB, {s['figures']} figures inline, {s['seam_runs']} seam runs)",
                  markup=False)
    console.print(f"stages: {', '.join(s['stages']) or 'none'}" + (f"; absent: {', '.join(s['absent'])}" if s["absent"] else ""),
                  markup=False)
    for name in s["missing_figures"]:
        console.print(f"  [yellow]figure not found[/yellow]: {escape(name)}")
    for u in s["unreadable"]:
        console.print(f"  [yellow]unreadable[/yellow]: {escape(u['file'])}: {escape(u['reason'])}")
