"""Performance functions and the barrier transform (paper Section 2.3, eqs. 4-8 and the
partial derivatives printed after eq. 27).

All functions here are scalar and compiled with numba so that the RK4 kernel and the
``solve_ivp`` reference path call the same code.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = [
    "F_FORMS",
    "barrier_partials",
    "barrier_transform",
    "performance_bound",
    "shift_function",
]

#: Registry of forms of the finite-time performance function F(t) (eq. 5).
F_FORMS = {"paper": 0, "normalized": 1, "exponential": 2}


@njit(cache=True)
def shift_function(t, t_a):
    """Shift (transformation) function T(t) of eq. (4) and its derivative.

    ``T(t) = sin^2(pi t / (2 T_a))`` for ``0 <= t < T_a`` and ``T(t) = 1`` afterwards.

    Parameters
    ----------
    t : float
        Time [s].
    t_a : float
        Deferred time T_a > 0 [s].

    Returns
    -------
    T, T_dot : float
        T(t) and dT/dt.
    """
    if t < t_a:
        a = math.pi * t / (2.0 * t_a)
        sa = math.sin(a)
        return sa * sa, (math.pi / (2.0 * t_a)) * math.sin(2.0 * a)
    return 1.0, 0.0


@njit(cache=True)
def performance_bound(t, f_0, f_inf, t_b, form, a_f):
    """Finite-time prescribed performance function F(t) of eq. (5) and its derivative.

    Forms (``form``), see ``reports/reconstruction.md``:

    * 0 ``paper``: ``F = (F_0 - t/T_b) exp(1 - T_b/(T_b - t)) + F_inf`` for t < T_b
      (the token order of the garbled print with its signs restored), ``F_inf`` after.
    * 1 ``normalized``: ``F = (F_0 - F_inf)(1 - t/T_b) exp(1 - T_b/(T_b - t)) + F_inf``,
      so that F(0) = F_0 exactly.
    * 2 ``exponential``: ``F = (F_0 - F_inf) exp(-a_F t) + F_inf`` (infinite time; the only
      reading in which the listed, otherwise unused a_F = 5 enters).

    Parameters
    ----------
    t, f_0, f_inf, t_b : float
        Time, F_{i,0}, F_{i,inf}, settling time T_b.
    form : int
        Index of the form, see :data:`F_FORMS`.
    a_f : float
        Decay rate for the ``exponential`` form.

    Returns
    -------
    F, F_dot : float
    """
    if form == 2:
        e = math.exp(-a_f * t)
        return (f_0 - f_inf) * e + f_inf, -a_f * (f_0 - f_inf) * e
    if t >= t_b:
        return f_inf, 0.0
    rem = t_b - t
    e = math.exp(1.0 - t_b / rem)
    de = -e * t_b / (rem * rem)
    if form == 0:
        g = f_0 - t / t_b
        dg = -1.0 / t_b
    else:
        g = (f_0 - f_inf) * (1.0 - t / t_b)
        dg = -(f_0 - f_inf) / t_b
    return g * e + f_inf, dg * e + g * de


@njit(cache=True)
def barrier_transform(zeta, shift, p_l, p_u):
    """Modified barrier function s of eq. (7): ``s = P_l P_u zeta / ((P_l + eta)(P_u - eta))``
    with ``eta = T zeta`` (eq. 6). Finite only for ``-P_l < eta < P_u``.
    """
    eta = shift * zeta
    return p_l * p_u * zeta / ((p_l + eta) * (p_u - eta))


@njit(cache=True)
def barrier_partials(zeta, shift, p_l, p_u):
    """Partial derivatives of s (eq. 7) printed after eq. (27).

    With ``Dn = (P_l + T zeta)(P_u - T zeta)``:

    * ``psi   = ds/dzeta = P_l P_u (P_l P_u + T^2 zeta^2) / Dn^2``
    * ``psi_l = ds/dP_l  = P_u zeta^2 T / ((P_l + T zeta)^2 (P_u - T zeta))``
    * ``psi_u = ds/dP_u  = -P_l zeta^2 T / ((P_l + T zeta)(P_u - T zeta)^2)`` (minus lost in print)
    * ``psi_T = ds/dT    = P_l P_u zeta^2 (P_l - P_u + 2 zeta T) / Dn^2``

    Returns
    -------
    psi, psi_l, psi_u, psi_t : float
    """
    a = p_l + shift * zeta
    b = p_u - shift * zeta
    dn = a * b
    dn2 = dn * dn
    z2 = zeta * zeta
    psi = p_l * p_u * (p_l * p_u + shift * shift * z2) / dn2
    psi_l = p_u * z2 * shift / (a * a * b)
    psi_u = -p_l * z2 * shift / (a * b * b)
    psi_t = p_l * p_u * z2 * (p_l - p_u + 2.0 * zeta * shift) / dn2
    return psi, psi_l, psi_u, psi_t
