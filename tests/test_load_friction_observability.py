"""benchmarks/load_friction_observability.py (issue 29, item 6): the period stacking and the split of a
residual into a friction-level part and what load-proportional friction columns add beyond it."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import load_friction_observability as lfo  # noqa: E402


def test_periods_of_stacks_the_whole_periods_of_every_segment():
    x = np.arange(22.0)[:, None]
    segment = np.r_[np.zeros(12, int), np.ones(10, int)]
    periods = lfo.periods_of(x, segment, 5)
    assert periods.shape == (4, 5, 1)  # segment 0: 2 whole periods of its 12 samples; segment 1: 2
    np.testing.assert_array_equal(periods[1, :, 0], np.arange(5, 10))
    np.testing.assert_array_equal(periods[2, :, 0], np.arange(12, 17))


def _wrist(n=2000):
    t = np.arange(n) / 250.0
    w = np.sin(2 * np.pi * t / 8.0)
    g = np.tanh(w / 0.05)  # an asperity (Stribeck-like) shape: a friction level
    load = np.abs(np.cos(2 * np.pi * 3 * t / 8.0 + 0.4))  # |tau|/T_max: not a function of the velocity
    return g, np.sign(w), load


def test_a_changed_friction_level_has_no_load_part():
    g, s, load = _wrist()
    y = 0.02 * g
    level, beyond = lfo.split_level_load(y, np.c_[g * load, s * load], g[:, None])
    assert level == pytest.approx(0.02 * np.sqrt(np.mean(g**2)), rel=1e-9)
    assert beyond < 1e-9 * level


def test_load_proportional_friction_shows_its_load_dependence_beyond_the_level():
    g, s, load = _wrist()
    y = 0.02 * g * load  # the candidate's own form: a level that grows with the load
    level, beyond = lfo.split_level_load(y, np.c_[g * load, s * load], g[:, None])
    # the level re-fit takes the projection on g (about the mean load); the load columns add the rest exactly
    along_g = g * (g @ y) / (g @ g)
    assert level == pytest.approx(np.sqrt(np.mean(along_g**2)), rel=1e-9)
    assert beyond == pytest.approx(np.sqrt(np.mean((y - along_g) ** 2)), rel=1e-9)
    assert beyond > 0.3 * np.sqrt(np.mean(y**2))  # |cos|'s spread about its mean: 0.44 of the effect's rms
