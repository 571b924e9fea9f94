"""Figures: one place that imports matplotlib with a non-interactive backend (stages only)."""

from __future__ import annotations


def pyplot():
    """matplotlib.pyplot on the Agg backend (unless a backend is already chosen), imported lazily."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt
