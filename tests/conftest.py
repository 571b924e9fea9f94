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


def cad_head_prior(data: dict) -> dict:
    """The RX90B config ``data`` (rx90b.yaml read as a dict) with the laser head's CAD mass 10 % off
    (4.532 kg where the robot's head weighs 4.12 kg), changed in place and returned. A CAD mass, not
    weighed: its prior no surer than a wrist link's, so the weighed head's 2 % (``payload_mass`` of
    ``prior_uncertainty``) goes (it would hold the estimate at the wrong mass)."""
    data["tool"]["payload"]["mass"] = 4.12 * 1.10
    data["prior_uncertainty"].pop("payload_mass")
    return data


#: The test files that take longest, longest first (seconds each on main under `make test`):
#: `make test` hands whole files to its two workers in collection order (``--dist loadfile
#: --no-loadscope-reorder``), so the long ones start first and only short files are left for the
#: end, when one worker may already be idle (xdist's own order, by number of tests per file, put
#: a 100 s file with 4 tests among the last). Stable: within a file, and for the rest, the
#: collection order stands.
LONGEST_FIRST = (
    "test_study_fleet.py",  # its whole flow on one robot: the longest single test
    "test_flexibility.py",  # ~125 s
    "test_diagnose.py",  # ~115 s (its module fixture measures on two processes of its own)
    "test_diagnose_tracking.py",  # ~100 s
    "test_identify_virtual.py",  # ~70 s
    "test_excitation.py",  # ~60 s
    "test_virtual.py",  # ~55 s
    "test_drive_offset.py",
    "test_fit_friction_stage.py",
    "test_simulate_stage.py",
    "test_identify.py",
    "test_windows.py",
    "test_tracking_fit.py",
    "test_sweep.py",
    "test_report.py",
)


@pytest.hookimpl(tryfirst=True)  # before --ff/--nf, which then put their own first
def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def rx90b():
    from rx90.model.arm.robot import load_robot

    return load_robot(RX90B)


@pytest.fixture(scope="session")
def puma560():
    from rx90.model.arm.robot import load_robot

    return load_robot(PUMA560)
