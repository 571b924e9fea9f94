"""Numerical helpers shared by the physics packages (pure numpy)."""

from rx90.model.numerics.interpolation import hermite_weights

__all__ = [
    "hermite_weights"]
