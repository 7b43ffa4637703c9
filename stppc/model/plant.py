"""Follower dynamics: the strict-feedback chain of eq. (1), the inverted pendulum of
Section 4 written in that form, and the external disturbances d_{i,j}(t).

The chain is ``x_j' = x_{j+1} + h_j(xbar_j) + d_j(t)`` for j < n and
``x_n' = g_u u + h_n(xbar_n) + d_n(t)``. The nonlinearities are parametrised as
``h_j = k_sin_j sin(x_1) + k_lin_j x_j + k_cub_j x_j^3`` (all in ``xbar_j``, as eq. 1 requires).
The inverted pendulum ``J W' = u - m g l sin(w) - tau_f W`` maps onto n = 2 with
``k_sin_2 = -m g l / J``, ``k_lin_2 = -tau_f / J`` and input gain ``g_u = 1/J``; eq. (1) has unit
input gain, so for J != 1 the difference ``(g_u - 1) u`` is part of the composite disturbance that
the observer estimates.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "DIST_FIELDS",
    "DIST_KINDS",
    "disturbance",
    "nonlinearity",
    "pendulum_coefficients",
    "torque_demand",
]

#: Disturbance component kinds (columns of a component row: kind, amplitude, omega, phase, t_on,
#: t_off).
DIST_KINDS = {"none": 0, "sine": 1, "step": 2, "pulse": 3}
DIST_FIELDS = 6


@njit(cache=True)
def nonlinearity(x_1, x_j, k_sin, k_lin, k_cub):
    """h_{i,j}(xbar_{i,j}) of eq. (1) in the parametrised family
    ``k_sin sin(x_1) + k_lin x_j + k_cub x_j^3``."""
    return k_sin * math.sin(x_1) + k_lin * x_j + k_cub * x_j * x_j * x_j


@njit(cache=True)
def disturbance(t, comps):
    """External disturbance d_{i,j}(t) of eq. (1): a sum of configured components.

    Parameters
    ----------
    t : float
        Time [s].
    comps : ndarray, shape (M, 6)
        Rows ``(kind, amplitude, omega, phase, t_on, t_off)``: kind 1 sine
        ``A sin(omega t + phase)`` active on [t_on, t_off); kind 2 step ``A`` for t >= t_on;
        kind 3 pulse ``A`` on [t_on, t_off); kind 0 ignored.

    Returns
    -------
    float
    """
    d = 0.0
    for m in range(comps.shape[0]):
        kind = int(comps[m, 0])
        if kind == 0:
            continue
        a = comps[m, 1]
        t_on = comps[m, 4]
        t_off = comps[m, 5]
        if kind == 1:
            if t >= t_on and t < t_off:
                d += a * math.sin(comps[m, 2] * t + comps[m, 3])
        elif (kind == 2 and t >= t_on) or (kind == 3 and t_on <= t < t_off):
            d += a
    return d


def pendulum_coefficients(m, g, l, inertia, friction):
    """Map the Section 4 pendulum ``J W' = u - m g l sin(w) - tau_f W`` to the chain form.

    Returns
    -------
    k_sin, k_lin, k_cub : ndarray, shape (2,)
        Coefficients of h_1, h_2.
    input_gain : float
        g_u = 1/J.
    """
    k_sin = np.array([0.0, -m * g * l / inertia])
    k_lin = np.array([0.0, -friction / inertia])
    k_cub = np.zeros(2)
    return k_sin, k_lin, k_cub, 1.0 / inertia


def torque_demand(t, m, g, l, inertia, friction, amplitude=1.5, omega=0.5):
    """Torque the pendulum needs to follow the leader exactly (inverse dynamics),
    ``J y0'' + m g l sin(y0) + tau_f y0'``; used to place the saturation episodes."""
    y = amplitude * np.sin(omega * t)
    yd = amplitude * omega * np.cos(omega * t)
    ydd = -amplitude * omega**2 * np.sin(omega * t)
    return inertia * ydd + m * g * l * np.sin(y) + friction * yd
