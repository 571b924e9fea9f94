"""Shared fixtures: the shipped configs and robots built from them (built once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

import os

import rx90  # noqa: F401  first, so its one-BLAS-thread default acts before any test module loads numpy

# The CLI's progress notes (one line per step on stderr when not on a terminal) stay out of the tests'
# stderr, where the one-line errors are checked; tests of the notes set RX90_PROGRESS themselves.
os.environ.setdefault("RX90_PROGRESS", "off")

ROOT = Path(__file__).resolve().parents[1]
RX90B = ROOT / "configs" / "robots" / "rx90b.yaml"
PUMA560 = ROOT / "configs" / "robots" / "puma560.yaml"


@pytest.fixture(scope="session")
def rx90b():
    from rx90.model.robot import load_robot

    return load_robot(RX90B)


@pytest.fixture(scope="session")
def puma560():
    from rx90.model.robot import load_robot

    return load_robot(PUMA560)
