"""Figures: one place that imports matplotlib with a non-interactive backend, and that saves and
closes a stage's figures (stages only)."""

from __future__ import annotations

from pathlib import Path

from rx90.artefacts import save_figure


def pyplot():
    """matplotlib.pyplot on the Agg backend (unless a backend is already chosen), imported lazily."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def finish_figure(path: Path, fig, *, tight: bool = True) -> Path:
    """Lay out (``tight``), save atomically (:func:`rx90.artefacts.save_figure`) and close ``fig``; its path."""
    if tight:
        fig.tight_layout()
    saved = save_figure(path, fig)
    pyplot().close(fig)
    return saved
