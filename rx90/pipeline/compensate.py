"""Stage ``rx90 compensate --seam S.yaml``: a seam program pre-distorted so that the model's focal point lies on the seam.

Seam file + model (params/1 or the config's priors, with its elastic joints: ``--flexibility`` or
the config's ``--flexible``; its geometry calibrated by ``rx90 fit-kinematics`` with ``--kinematics``) -> the seam's checked joint path (:func:`rx90.model.seam.run.joint_path`)
-> :func:`rx90.model.seam.compensate.compensate_program` (the exact static inverse through the
elastic joints, then iterative learning on the model's closed loop) -> ``<seam>.program.parquet``
(program/1: the 250 Hz set-points the controller runs, and the seam's own joint path beside them),
``<seam>.compensate.json`` (the predicted path error after each step, static and dynamic parts),
and the figure ``<seam>_compensation.png`` (predicted y and z error per step against the travelled
distance with the tolerance band, and the correction per joint). The program runs wherever a
program runs: ``rx90 simulate --program``, ``rx90 measure seam --program``.

A program that leaves the joint position or speed limits, drives a current to the amplifier's
limit or trips the following-error limit is refused (exit 2, one line naming the step, the seam
point and the joint); nothing is written then.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_json
from rx90.config import load_seam_config
from rx90.errors import Rx90Error
from rx90.model.seam.compensate import ITERATIONS, compensate_program
from rx90.model.seam.geometry import seam_path
from rx90.model.seam.run import joint_path
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.pipeline.models import elastic_joints, load_appended_effects, model_text, robot_from_params, save_program
from rx90.schemas import PROGRAM, SIMULATION


@dataclass
class CompensateResult:
    summary: dict
    program_path: Path
    summary_path: Path
    figures: list[Path] = field(default_factory=list)
    skipped: bool = False


def run_compensate(*, seam_path_file: Path, robot_path: Path, out: Path, params: Path | None = None,
                   flexibility: Path | None = None, flexible: bool = False, kinematics: Path | None = None,
                   speed_mm_s: float | None = None,
                   radius_mm: float | None = None, iterations: int = ITERATIONS, cutoff_hz: float | None = None,
                   seed: int = 0, force: bool = False, command: str = "rx90 compensate",
                   progress: Callable[[str], None] | None = None) -> CompensateResult:
    """Compensate a seam for a model and write its program, summary and figure to ``out``."""
    seam_path_file, robot_path, out = Path(seam_path_file), Path(robot_path), Path(out)
    seam = load_seam_config(seam_path_file)
    if radius_mm is not None and seam.type == "line":
        raise Rx90Error("a line seam has no corner radius", file=seam_path_file, field="--radius")
    inputs = [seam_path_file] + [p for p in (params, flexibility, kinematics) if p is not None]
    arguments = {"speed_mm_s": speed_mm_s, "radius_mm": radius_mm, "iterations": int(iterations),
                 "cutoff_hz": cutoff_hz, "seed": int(seed), "flexible": bool(flexible or flexibility is not None)}
    summary_path = out / f"{seam.name}.compensate.json"
    program_path = out / f"{seam.name}.program.parquet"
    if not force and summary_path.exists() and program_path.exists() and \
            is_up_to_date(summary_path, inputs, [robot_path], arguments):
        stored = load_json(summary_path)
        return CompensateResult(stored, program_path, summary_path, [Path(p) for p in stored.get("figures", [])],
                                skipped=True)
    robot = robot_from_params(robot_path, params, kinematics=kinematics)
    elastic, source = elastic_joints(robot, flexibility, flexible)
    model = model_text(params, kinematics=kinematics, elastic=elastic, source=source)
    effects = load_appended_effects(params, robot) if params is not None else []
    sp = seam_path(seam, speed=None if speed_mm_s is None else speed_mm_s * 1e-3,
                   radius=None if radius_mm is None else radius_mm * 1e-3)
    q_seam, qd_seam = joint_path(robot, seam, sp)
    compensated = compensate_program(robot, seam, sp, q_seam, qd_seam, flexibility=elastic, effects=effects,
                                     iterations=int(iterations), cutoff_hz=cutoff_hz, seed=int(seed),
                                     progress=progress)
    first, last = compensated.steps[0], compensated.steps[compensated.best]
    peak = lambda step: max(step["max_abs_error_y_mm"], step["max_abs_error_z_mm"])  # noqa: E731
    summary = {
        "seam": seam.name, "speed_mm_s": sp.speed * 1e3, "radius_mm": None if sp.radius is None else sp.radius * 1e3,
        "model": model, "iterations": int(iterations), "cutoff_hz": compensated.cutoff_hz, "lead_s": compensated.lead_s,
        "lowest_mode_hz": compensated.lowest_mode_hz if np.isfinite(compensated.lowest_mode_hz) else None,
        "steps": compensated.steps, "compensated_step": last["step"],
        "uncompensated_peak_mm": peak(first), "compensated_peak_mm": peak(last),
        "reduction": peak(first) / peak(last) if peak(last) > 0 else float("inf"),
        "within_tolerance": bool(last["within_tolerance"]),
        "max_abs_correction_mrad": (np.abs(compensated.correction).max(axis=0) * 1e3).tolist(),
        "program": str(program_path),
    }
    out.mkdir(parents=True, exist_ok=True)
    figure = _compensation_figure(out / f"{seam.name}_compensation.png", compensated, seam, summary)
    summary["figures"] = [str(figure)]
    prov = Provenance.new(PROGRAM.id, command, arguments, inputs=inputs, configs=[robot_path],
                          extra=PROGRAM.extra(robot=robot.name, seam=seam.name, speed_m_per_s=sp.speed,
                                              radius_m=sp.radius, summary={k: v for k, v in summary.items() if k != "steps"}))
    save_program(program_path, compensated.t, compensated.q, compensated.qd, compensated.q_seam, prov)
    save_json(summary_path, summary, Provenance.new(SIMULATION.id, command, arguments, inputs=inputs, configs=[robot_path],
                                                    extra={"seam": seam.name, "robot": robot.name}))
    return CompensateResult(summary, program_path, summary_path, [figure])


def _compensation_figure(path: Path, compensated, seam, summary: dict) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for ax, axis, tol in ((axes[0], "y", seam.tolerance.lateral), (axes[1], "z", seam.tolerance.vertical)):
        for step, run in zip(compensated.steps, compensated.runs):
            table = run.table
            ax.plot(table["distance"] * 1e3, table[f"error_{axis}"] * 1e3, lw=0.9,
                    ls="-" if step.get("kept", True) else ":",
                    label=f"{step['step']} (peak {step[f'max_abs_error_{axis}_mm']:.3f} mm)"
                    + ("" if step.get("kept", True) else ", not kept"))
        for sign in (1, -1):
            ax.axhline(sign * tol * 1e3, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"predicted {axis} error [mm]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    distance = np.interp(compensated.t, compensated.runs[0].table["t"], compensated.runs[0].table["distance"])
    for j in range(6):
        axes[2].plot(distance * 1e3, compensated.correction[:, j] * 1e3, lw=0.9, label=f"joint {j + 1}")
    axes[2].set_ylabel("program - seam [mrad]")
    axes[2].grid(True, alpha=0.3)
    axes[2].legend(fontsize=7, ncol=6)
    axes[2].set_xlabel("travelled distance along the seam [mm]")
    fig.suptitle(f"Seam {seam.name} at {summary['speed_mm_s']:.0f} mm/s compensated: predicted path error "
                 f"(start point located) {summary['uncompensated_peak_mm']:.3f} -> {summary['compensated_peak_mm']:.3f} mm")
    return finish_figure(path, fig)
