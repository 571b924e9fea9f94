"""The sliding-friction laws, written once (thesis 3.2, 3.35, 3.40, 3.46, 3.72a-c).

Scalar numba kernels that the closed loop's friction block (:mod:`rx90.model.closed_loop.kernels`)
calls per model and step, and numpy ufuncs built from the same kernels that the vectorised models
of :mod:`rx90.model.friction.models` use for their regressor columns, so both evaluate the same
arithmetic. SI units: speeds |q̇| [rad/s], torques [N·m]. Pure, no I/O.

* Stribeck (asperity) decay, thesis (3.35), (3.40), (3.46), (3.72a)::

      s(|q̇|) = exp(-(|q̇|/q̇_s)^δ)

* viscous part f(|q̇|) of the sliding curve written for q̇ > 0, three laws (``kind``):

  ``VISCOUS_POWER``    m·|q̇|^p, p = 1 - δv (Newtonian film, thesis 3.40, 3.72b);
  ``VISCOUS_LIMITING`` m·(1 - exp(-|q̇|/q̇_l)) (limiting shear stress, thesis 3.46, 3.72c);
  ``VISCOUS_LINEAR``   m·|q̇| (classic viscous friction, thesis 3.2),

  with its slope df/d|q̇| (the power law's infinite slope at 0 is evaluated at ``W_FLOOR``).

* the LuGre bristle state's relaxation (3.70a) over a displacement, :func:`lugre_relax`: the
  closed loop's step, and (constant level) :func:`rx90.model.friction.models.lugre_step`'s.
"""

from __future__ import annotations

import math

import numba

__all__ = [
    "VISCOUS_LIMITING",
    "VISCOUS_LINEAR",
    "VISCOUS_POWER",
    "W_FLOOR",
    "lugre_relax",
    "lugre_relax_array",
    "power",
    "stribeck_decay",
    "stribeck_shape",
    "viscous_law",
    "viscous_shape",
]

#: Viscous law codes (the closed loop's friction block stores them as floats).
VISCOUS_POWER, VISCOUS_LIMITING, VISCOUS_LINEAR = 0.0, 1.0, 2.0
#: Speed [rad/s] at which the power law's slope is evaluated below it (it is infinite at 0).
W_FLOOR = 1e-9


@numba.njit(cache=True)
def power(x, exponent):
    """x**exponent for x > 0, with the common exponents 0.5 and 1 without pow()."""
    if exponent == 0.5:
        return math.sqrt(x)
    if exponent == 1.0:
        return x
    return x**exponent


@numba.njit(cache=True)
def stribeck_decay(speed, qd_s, delta):
    """(exp(-x^δ), x^δ) with x = speed/q̇_s: the Stribeck decay (3.35) and its exponent.

    ``speed`` = |q̇| [rad/s] >= 0, ``qd_s`` [rad/s] > 0, ``delta`` [-] > 0; 1 at rest; NaN in,
    NaN out. ``delta * x^δ * exp(-x^δ)`` is -|q̇| ds/d|q̇|, what the slopes need.
    """
    if speed == 0.0:
        return 1.0, 0.0
    xd = power(speed / qd_s, delta)
    return math.exp(-xd), xd


@numba.njit(cache=True)
def viscous_law(kind, magnitude, shape, speed):
    """(f, df/d|q̇|): the viscous part of the sliding curve at ``speed`` = |q̇| >= 0 [rad/s].

    ``kind``: ``VISCOUS_POWER`` (f = m |q̇|^shape, shape = 1 - δv, thesis 3.72b),
    ``VISCOUS_LIMITING`` (f = m (1 - exp(-|q̇|/shape)), shape = q̇_l [rad/s], thesis 3.72c) or
    ``VISCOUS_LINEAR`` (f = m |q̇|, thesis 3.2); ``magnitude`` m in N·m per the law's unit.
    The power law's slope below ``W_FLOOR`` is its value there; f(0) = 0 for all three.
    """
    if kind == VISCOUS_POWER:
        if speed > W_FLOOR:
            f_abs = magnitude * power(speed, shape)
            f_slope = shape * f_abs / speed
        else:
            f_abs = magnitude * power(speed, shape) if speed > 0.0 else 0.0
            f_slope = magnitude * shape * power(W_FLOOR, shape - 1.0)
    elif kind == VISCOUS_LIMITING:
        e = math.exp(-speed / shape)
        f_abs = magnitude * (1.0 - e)
        f_slope = magnitude / shape * e
    else:
        f_abs = magnitude * speed
        f_slope = magnitude
    return f_abs, f_slope


@numba.njit(cache=True)
def lugre_relax(c0, z, displacement, g_start, g_end):
    """LuGre state (3.70a) after a displacement [rad] of the model's coordinate.

    Along the path s, (3.70a) reads dz/ds = -(c0/g) (z - z_ss(s)), z_ss = sign(ds) g / c0: a
    relaxation towards a moving target. With the rate c0/g frozen at the mean level and z_ss
    linear between its values at the start and end levels (exponential time differencing)::

        z1 = z_ss1 + (z0 - z_ss0) e^(-x) - (z_ss1 - z_ss0) (1 - e^(-x)) / x,   x = c0 |Delta| / g_mean,

    exact for constant g (what :func:`rx90.model.friction.models.lugre_step` evaluates), second order
    otherwise and stable for any x: in sliding (x >> 1) it ends on the target minus its lag,
    so c1 dz/dt stays the true, small bristle rate instead of an O(h) artefact.
    """
    direction = 1.0 if displacement > 0.0 else -1.0
    target_start = direction * g_start / c0
    target_end = direction * g_end / c0
    x = c0 * abs(displacement) / (0.5 * (g_start + g_end))
    decay = math.exp(-x)
    phi1 = (1.0 - decay) / x if x > 1e-8 else 1.0 - 0.5 * x
    return target_end + (z - target_start) * decay - (target_end - target_start) * phi1


@numba.vectorize(["float64(float64, float64, float64, float64, float64)"], cache=True)
def lugre_relax_array(c0, z, displacement, g_start, g_end):
    """ufunc: :func:`lugre_relax` elementwise (a state at rest, displacement 0, stays put)."""
    if displacement == 0.0:
        return z
    return lugre_relax(c0, z, displacement, g_start, g_end)


@numba.vectorize(["float64(float64, float64, float64)"], cache=True)
def stribeck_shape(speed, qd_s, delta):
    """ufunc: exp(-(speed/q̇_s)^δ) elementwise (:func:`stribeck_decay`), speed = |q̇| [rad/s]."""
    return stribeck_decay(speed, qd_s, delta)[0]


@numba.vectorize(["float64(float64, float64, float64)"], cache=True)
def viscous_shape(kind, shape, speed):
    """ufunc: the viscous law per unit magnitude, f(|q̇|)/m, elementwise (:func:`viscous_law`)."""
    return viscous_law(kind, 1.0, shape, speed)[0]


# The eagerly compiled NumPy ufuncs themselves: numba's dynamic wrapper costs microseconds per
# call, which the scalar calls of fine integrations (lugre_step in a loop) would pay.
stribeck_shape = stribeck_shape.ufunc
viscous_shape = viscous_shape.ufunc
lugre_relax_array = lugre_relax_array.ufunc
