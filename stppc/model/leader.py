"""Leader trajectory y_0(t): the paper's sinusoid (Section 4: ``y_0 = 1.5 sin(0.5 t)``) and a
documented family around it, each with exact derivatives of every order the designs use.

The family (``leader.kind``):

* ``sine``: ``y_0 = A sin(omega t + phase) + offset``, the paper's (Section 4);
* ``sines``: a sum of up to :data:`~stppc.model.leader_family.MAX_TERMS` sinusoids ``sum_m A_m sin(omega_m t + phase_m)
  + offset``;
* ``smooth_step``: ``y_0 = offset + height (1 + tanh((t - t_step) / tau)) / 2``, a step from
  ``offset`` to ``offset + height`` of width about ``4 tau`` centred at ``t_step``; smooth
  (infinitely differentiable) and bounded with bounded derivatives, as Assumption 1 asks.

The engine packs a leader into :data:`stppc.model.leader_family.PARAMS` (one float each, in
this order) and calls :func:`leader_signal`; a config's leader is packed by
:func:`stppc.model.leader_family.pack`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .leader_family import MAX_ORDER, MAX_TERMS, P_HEIGHT, P_OFFSET, P_TAU, P_TSTEP

__all__ = ["leader_derivative", "leader_derivatives", "leader_signal", "smooth_step_derivative"]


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


@njit(cache=True)
def smooth_step_derivative(t, height, t_step, tau, k):
    """k-th time derivative (0 <= k <= :data:`stppc.model.leader_family.MAX_ORDER`) of the smooth step
    ``height (1 + tanh((t - t_step) / tau)) / 2`` (without its offset).

    Exact: with ``s = tanh(x)``, ``x = (t - t_step) / tau``, the k-th derivative of tanh in x
    is a polynomial ``P_k(s)``, ``P_0 = s``, ``P_{k+1}(s) = P_k'(s) (1 - s^2)``; each time
    derivative divides by ``tau``.

    Parameters
    ----------
    t : float
        Time [s].
    height, t_step, tau : float
        Step height [rad], its centre [s] and time constant (> 0) [s].
    k : int
        Order of the derivative.

    Returns
    -------
    float
        d^k/dt^k of the step at t.
    """
    s = math.tanh((t - t_step) / tau)
    if k == 0:
        return 0.5 * height * (1.0 + s)
    c = np.zeros(MAX_ORDER + 2)  # coefficients of P_k in powers of s (degree k + 1)
    nxt = np.zeros(MAX_ORDER + 2)  # both allocated once: this runs in the kernel's RHS
    c[1] = 1.0
    for deg in range(1, k + 1):
        nxt[:] = 0.0
        for m in range(1, deg + 1):  # P'(s) (1 - s^2), term by term
            d = m * c[m]
            nxt[m - 1] += d
            nxt[m + 1] -= d
        c, nxt = nxt, c
    val = 0.0
    for m in range(k + 1, -1, -1):  # Horner
        val = val * s + c[m]
    return 0.5 * height * val / tau**k


@njit(cache=True)
def leader_signal(t, kind, p, k):
    """k-th time derivative of the leader of ``kind`` (:data:`stppc.model.leader_family.KINDS`) with the packed
    parameters ``p`` (:data:`stppc.model.leader_family.PARAMS`): the ``sine`` leader is exactly
    :func:`leader_derivative` of the first term.

    Parameters
    ----------
    t : float
        Time [s].
    kind : int
        :data:`KINDS` code.
    p : numpy.ndarray
        The packed parameters, length ``len(PARAMS)``.
    k : int
        Order of the derivative.

    Returns
    -------
    float
        d^k y_0 / dt^k at t.
    """
    if kind == 0:
        return leader_derivative(t, p[0], p[1], p[2], p[P_OFFSET], k)
    if kind == 1:
        val = leader_derivative(t, p[0], p[1], p[2], p[P_OFFSET], k)
        for m in range(1, MAX_TERMS):
            if p[3 * m] != 0.0:
                val += leader_derivative(t, p[3 * m], p[3 * m + 1], p[3 * m + 2], 0.0, k)
        return val
    val = smooth_step_derivative(t, p[P_HEIGHT], p[P_TSTEP], p[P_TAU], k)
    if k == 0:
        val += p[P_OFFSET]
    return val


def leader_derivatives(t, amplitude=1.5, omega=0.5, phase=0.0, offset=0.0, order=2):
    """y_0 and its first ``order`` derivatives on an array of times, shape (order + 1, len(t))."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    out = np.empty((order + 1, t.size))
    for k in range(order + 1):
        for m, tm in enumerate(t):
            out[k, m] = leader_derivative(tm, amplitude, omega, phase, offset, k)
    return out
