"""Low-complexity prescribed performance control, ``controller=lcppc`` (benchmark design, not
part of the reproduced paper).

Bechlioulis and Rovithakis, "A low-complexity global approximation-free control scheme with
prescribed performance for unknown pure feedback systems", Automatica 50(4), 2014 (single
agent), and "Decentralized robust synchronization of unknown high order nonlinear multi-agent
systems with prescribed transient and steady state performance", IEEE TAC 62(1), 2017 (the
multi-agent form, whose level-1 error is the neighbourhood error zeta_i of eq. 3 of the paper).

No approximator, no observer, no filter and no adaptive law: at every level j = 1..n

* ``rho_j(t) = (rho_j,0 - rho_j,inf) exp(-l t) + rho_j,inf`` (:func:`performance_function`),
* ``xi_j = e_j / rho_j`` (:func:`normalized_error`), ``eps_j = ln((1 + xi_j)/(1 - xi_j))``
  (:func:`transformed_error`),
* ``alpha_j = -k_j eps_j`` (:func:`virtual_control`), with ``e_1 = zeta_i`` and
  ``e_{j+1} = x_{j+1} - alpha_j`` (:func:`level_error`); the designed input is
  ``v = alpha_n = -k_n eps_n``.

The guarantee ``|e_j| < rho_j`` holds as long as the input is not limited; the run stops
(``singular``) when any ``|xi_j|`` reaches 1. reports/reconstruction.md ("Benchmark design
lcppc") lists the choices made where the sources leave one and the tuning rule.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = [
    "level_error",
    "normalized_error",
    "performance_function",
    "transformed_error",
    "virtual_control",
]


@njit(cache=True)
def performance_function(t, rho_0, rho_inf, decay):
    """Exponential performance function of Bechlioulis-Rovithakis (2014, eq. 3; 2017, eq. 8):
    ``rho(t) = (rho_0 - rho_inf) exp(-l t) + rho_inf``.

    Returns
    -------
    rho, rho_dot : float
        rho(t) and its derivative (the law uses rho only; rho_dot is returned so that the
        kernel's bound channel ``F`` has the same form for every design).
    """
    e = math.exp(-decay * t)
    return (rho_0 - rho_inf) * e + rho_inf, -decay * (rho_0 - rho_inf) * e


@njit(cache=True)
def normalized_error(e, rho):
    """Normalized error ``xi_j = e_j / rho_j`` (symmetric bounds -rho_j < e_j < rho_j)."""
    return e / rho


@njit(cache=True)
def transformed_error(xi):
    """Transformed error ``eps_j = ln((1 + xi_j)/(1 - xi_j))``, finite only for |xi_j| < 1."""
    return math.log((1.0 + xi) / (1.0 - xi))


@njit(cache=True)
def virtual_control(k, eps):
    """Static feedback of every level, ``alpha_j = -k_j eps_j`` (the input for j = n)."""
    return -k * eps


@njit(cache=True)
def level_error(x_next, alpha):
    """Error of the next level, ``e_{j+1} = x_{j+1} - alpha_j``."""
    return x_next - alpha
