"""Leader trajectory y_0(t) (Section 4: ``y_0 = 1.5 sin(0.5 t)``)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["leader_derivative", "leader_derivatives"]


@njit(cache=True)
def leader_derivative(t, amplitude, omega, phase, offset, k):
    """k-th time derivative of the leader ``y_0 = A sin(omega t + phase) + offset``.

    Parameters
    ----------
    t : float
        Time [s].
    amplitude, omega, phase, offset : float
        A [rad], omega [rad/s], phase [rad], offset [rad].
    k : int
        Order of the derivative (0 gives y_0 itself).

    Returns
    -------
    float
        d^k y_0 / dt^k at t.
    """
    val = amplitude * omega**k * math.sin(omega * t + phase + 0.5 * math.pi * k)
    if k == 0:
        val += offset
    return val


def leader_derivatives(t, amplitude=1.5, omega=0.5, phase=0.0, offset=0.0, order=2):
    """y_0 and its first ``order`` derivatives on an array of times, shape (order + 1, len(t))."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    out = np.empty((order + 1, t.size))
    for k in range(order + 1):
        for m, tm in enumerate(t):
            out[k, m] = leader_derivative(tm, amplitude, omega, phase, offset, k)
    return out
