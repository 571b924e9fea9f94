"""The virtual RX90B: an independent plant standing in for the real robot (DESIGN.md).

It imports nothing from :mod:`rx90.model`; only the ``measure`` stage and the tests import it.
Modules: :mod:`rx90.virtual.arm` (the arm in MuJoCo: own DH -> MJCF, rotors, transmissions,
spring), :mod:`rx90.virtual.gms` (generalised Maxwell-slip friction), :mod:`rx90.virtual.robot`
("this robot" drawn around its data sheet), :mod:`rx90.virtual.hidden` (hidden effects as plant
mechanisms), :mod:`rx90.virtual.plant` (the cabinet and the closed loop in one numba kernel),
:mod:`rx90.virtual.effects` (the catalogue and :class:`VirtualRobot`),
:mod:`rx90.virtual.experiments` (Stribeck plateaus, excitation runs, seams, impact tests).
"""

from rx90.virtual.effects import CATALOGUE, VirtualRobot, parse_effects

__all__ = ["CATALOGUE", "VirtualRobot", "parse_effects"]
