"""The gas-spring (hydropneumatic) counterbalance of joint 2, written once.

It generalises the thesis's slider-truss spring (4.4b, 4.12, 4.14, 4.19-4.23): the same truss
between an anchor A on link 1 and an anchor B on link 2, but the constitutive law (4.14),
sigma = sigma0 + k_c e_c, is replaced by a gas column: a cylinder whose piston annulus (area
A_p = pi (d_piston² - d_rod²) / 4) compresses a gas as the truss lengthens.

Geometry, in the plane of joint 2 (both anchors on lines perpendicular to axis 2): A at distance
``D`` from axis 2 on link 1, B at distance ``k`` on link 2, the angle between them
delta = q2 - q2_shortest, zero where the truss is shortest (anchors on one ray)::

    L(q2) = sqrt(D² + k² - 2 D k cos delta),   e_c = L - |D - k|     (cosine rule; thesis 4.4b)
    de_c/dq2 = D k sin(delta) / L                                      (the lever arm; thesis 4.5b)

Gas, polytropic p V^n = const with the real-gas state at the shortest length (volume V0)::

    p0 = Z m R_s T / V0,   V = V0 - A_p e_c,   p = p0 (V0 / V)^n,   sigma = p A_p (tension positive)

Joint torque (4.12) and energy (its q2-gradient is the torque)::

    tau_gas = (de_c/dq2) sigma,    W = integral sigma de_c = p0 V0 ln(V0/V)            (n = 1)
                                       = p0 V0 ((V0/V)^(n-1) - 1) / (n - 1)             (n != 1)

tau_gas is the torque the motor must supply against the gas (added to inverse dynamics like
gravity, as the slider-truss spring's). The model scales it by one identified factor, linear in
the regressor: its column is tau_gas(q2) per unit scale.

The scalar numba kernel :func:`gas_spring_terms` is what the closed loop's spring kernel calls
(:mod:`rx90.model.closed_loop.kernels`); :func:`gas_spring_arrays` loops the same kernel over
samples for :class:`rx90.model.arm.robot.Robot`, so both evaluate the same arithmetic. SI units:
rad, m, m², Pa, m³, N, N·m, J. Pure, no I/O.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["GAS_PARAMETER_COUNT", "gas_spring_arrays", "gas_spring_terms"]

#: Entries of the packed parameter vector (D, k, q2_shortest, A_p, p0, V0, n).
GAS_PARAMETER_COUNT = 7


@numba.njit(cache=True)
def gas_spring_terms(q2, D, k, q2_shortest, area, p0, V0, n):
    """(tau_gas, W, dtau_gas/dq2) at joint angle ``q2`` [rad] per unit scale: [N·m, J, N·m/rad].

    ``D``, ``k`` [m] anchor distances from axis 2 on links 1 and 2, ``q2_shortest`` [rad] the angle
    of the shortest truss, ``area`` [m²] the piston annulus, ``p0`` [Pa] the gas pressure at the
    shortest length, ``V0`` [m³] the gas volume there, ``n`` [-] the polytropic exponent. A gas
    volume compressed to zero or below gives NaN (configs are checked against this).
    """
    delta = q2 - q2_shortest
    s = math.sin(delta)
    c = math.cos(delta)
    length = math.sqrt(D * D + k * k - 2.0 * D * k * c)
    elongation = length - abs(D - k)
    if length > 0.0:
        dlength = D * k * s / length
        ddlength = (D * k * c - dlength * dlength) / length
    else:  # D = k at delta = 0: the anchors coincide (excluded by the config)
        dlength = 0.0
        ddlength = 0.0
    volume = V0 - area * elongation
    if volume <= 0.0:
        return math.nan, math.nan, math.nan
    ratio = V0 / volume
    pressure = p0 * ratio**n
    force = pressure * area
    if n == 1.0:
        energy = p0 * V0 * math.log(ratio)
    else:
        energy = p0 * V0 * (ratio ** (n - 1.0) - 1.0) / (n - 1.0)
    dforce = n * pressure * area * area / volume  # d sigma / d e_c
    torque = force * dlength
    stiffness = dforce * dlength * dlength + force * ddlength
    return torque, energy, stiffness


@numba.njit(cache=True)
def _gas_spring_loop(q2, packed, torque, energy, stiffness):
    for i in range(q2.shape[0]):
        torque[i], energy[i], stiffness[i] = gas_spring_terms(
            q2[i], packed[0], packed[1], packed[2], packed[3], packed[4], packed[5], packed[6])


def gas_spring_arrays(q2, packed) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gas_spring_terms` over samples ``q2`` (any shape) [rad] with ``packed`` =
    (D, k, q2_shortest, A_p, p0, V0, n): (tau_gas, W, dtau_gas/dq2), each of q2's shape."""
    q2 = np.asarray(q2, float)
    flat = np.ascontiguousarray(q2.reshape(-1))
    packed = np.asarray(packed, float)
    if packed.shape != (GAS_PARAMETER_COUNT,):
        raise ValueError(f"expected {GAS_PARAMETER_COUNT} gas-spring parameters, got {packed.shape}")
    torque, energy, stiffness = (np.empty_like(flat) for _ in range(3))
    _gas_spring_loop(flat, packed, torque, energy, stiffness)
    return torque.reshape(q2.shape), energy.reshape(q2.shape), stiffness.reshape(q2.shape)
