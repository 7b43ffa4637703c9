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
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..errors import ConfigError
from . import keys
from .base import Design

__all__ = [
    "DESIGN",
    "LcppcConfig",
    "build_arrays",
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


@dataclass
class LcppcConfig:
    """lcppc's keys of ``controller`` (defaults = conf/controller/lcppc.yaml): the gains k_j
    (n values), the bounds of the levels j = 2..n (n - 1 values; level 1 is F_0, F_inf) and
    the decay rate l of every rho_j."""

    k: list = field(default_factory=lambda: [1.3375, 29.25])
    rho_0: list = field(default_factory=lambda: [100.0])
    rho_inf: list = field(default_factory=lambda: [1.0])
    rho_decay: float = 1.5317


def build_arrays(ctl: dict, ctx) -> None:
    """Validate the lcppc keys and set its kernel columns (:class:`~stppc.designs.base.Design`).

    ``k`` (n gains k_j > 0), ``rho_0`` and ``rho_inf`` (levels j = 2..n, rho_j,0 > rho_j,inf >
    0; level 1 is F_0 > F_inf), ``rho_decay`` (l > 0, every level). lcppc has no observer, no
    auxiliary system and no shift function; its unused adaptive and observer gains are zeroed
    so that theta_j and the observer states stay 0."""
    keys.require_off(ctl, "lcppc", ("observer", "aux", "shift"),
                     "the low-complexity controller (Bechlioulis-Rovithakis) has no observer, "
                     "no auxiliary system and no shift function; its bounds are exponential "
                     "from rho_1(0) = F_0 and need |zeta_i(0)| < F_0")
    N, order = ctx.n_agents, ctx.order
    ctx.gain("k", keys.per_agent_order("controller.k", ctl.get("k"), N, order, positive=True))
    rho0 = keys.levels("controller.rho_0", ctl.get("rho_0"), N, order, positive=True)
    rhoinf = keys.levels("controller.rho_inf", ctl.get("rho_inf"), N, order, positive=True)
    if np.any(rho0 <= rhoinf):
        raise ConfigError("controller.rho_0", ctl.get("rho_0"),
                          f"must exceed controller.rho_inf={ctl.get('rho_inf')} at every level "
                          "(rho_j decreases from rho_j,0 to rho_j,inf)")
    col = np.empty((N, order))
    col[:, 0], col[:, 1:] = ctx.F_0, rho0
    ctx.gain("rho_0", col)
    col = np.empty((N, order))
    col[:, 0], col[:, 1:] = ctx.F_inf, rhoinf
    ctx.gain("rho_inf", col)
    ctx.scen("rho_decay", keys.number("controller.rho_decay", ctl.get("rho_decay"),
                                      positive=True))
    ctx.gain("theta0", 0.0)
    ctx.gain("k_d", 0.0)


#: The registry record (:mod:`stppc.designs`).
DESIGN = Design(
    name="lcppc",
    code=3,
    summary="low-complexity prescribed performance control (Bechlioulis-Rovithakis)",
    switches={"name": "lcppc", "observer": False, "aux": False, "shift": False},
    schema=LcppcConfig,
    gains=("k", "rho_0", "rho_inf"),
    scen=("rho_decay",),
    build=build_arrays,
)
