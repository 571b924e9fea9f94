"""The virtual RX90B: a truth plant with hidden effects and the robot's sensors.

It stands in for the real robot and produces "measured" data; only the ``measure`` stage and the
tests import it (DESIGN.md). Modules: :mod:`rx90.virtual.truth` (the truth parameter set),
:mod:`rx90.virtual.effects` (the hidden-effect catalogue and the virtual robot),
:mod:`rx90.virtual.experiments` (Stribeck plateaus, excitation runs, seams).
"""

from rx90.virtual.effects import CATALOGUE, VirtualRobot, parse_effects
from rx90.virtual.truth import TruthPlant, truth_plant

__all__ = ["CATALOGUE", "TruthPlant", "VirtualRobot", "parse_effects", "truth_plant"]
