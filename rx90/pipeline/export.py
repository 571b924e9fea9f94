"""Stage ``rx90 export``: an identified params/1 model -> URDF (:func:`rx90.model.arm.export.urdf_from_robot`).

Loads the robot config with the identified values and friction models (:func:`rx90.pipeline.models.robot_from_params`),
refuses a model with a link that is not physically realisable (its pseudo-inertia not positive
semidefinite: :func:`rx90.model.arm.export.body_from_parameters`, naming the link; a degenerate body
such as two point masses on an axis, the KR 300's link 6 with its payload, is physical and is
written), and writes the URDF text. Without
``params`` the config's priors are written.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rx90.errors import Rx90Error
from rx90.model.arm.export import urdf_from_robot
from rx90.pipeline.models import params_vector, robot_from_params


@dataclass
class ExportResult:
    urdf_path: Path
    robot: str
    links: list[dict]


def run_export(*, robot_path: Path, params: Path | None, urdf: Path) -> ExportResult:
    """Write the model of ``params`` (or the config's priors) for ``robot_path`` as URDF to ``urdf``."""
    robot = robot_from_params(robot_path, params, realisable=False)
    p = robot.parameters if params is None else params_vector(params, robot)
    try:
        text = urdf_from_robot(robot, p)
    except Rx90Error as exc:
        raise Rx90Error(exc.message, file=params, field=exc.field) from None
    urdf = Path(urdf)
    if urdf.parent != Path("."):
        urdf.parent.mkdir(parents=True, exist_ok=True)
    urdf.write_text(text)
    links = [{"link": k + 1, "mass_kg": float(p[10 * k])} for k in range(6)]
    return ExportResult(urdf, robot.name, links)
