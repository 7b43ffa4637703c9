"""Stand-in for the comparison method of ref. [30] (``controller=ptftc``).

The paper names ref. [30] only as "adaptive backstepping fault-tolerant control based on
practical prescribed-time stability". This stand-in keeps the STPPC backstepping/DSC structure
and changes exactly what that description implies: fixed bounds (no auxiliary system), no
disturbance observer, a practical prescribed-time performance function with settling time T_p,
predefined-time terms in every virtual and actual control, and an optional actuator fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numba import njit

from .base import Design

__all__ = ["DESIGN", "BaselineConfig", "actuator_fault", "predefined_time_term",
           "prescribed_time_bound", "sig"]


@njit(cache=True)
def prescribed_time_bound(t, f_0, f_inf, t_p, kappa):
    """Practical prescribed-time performance function
    ``F_p(t) = (F_0 - F_inf)(1 - t/T_p)^kappa + F_inf`` for t < T_p, ``F_inf`` after.

    Returns
    -------
    F, F_dot : float
    """
    if t >= t_p:
        return f_inf, 0.0
    g = 1.0 - t / t_p
    return (f_0 - f_inf) * g**kappa + f_inf, -(f_0 - f_inf) * kappa * g ** (kappa - 1.0) / t_p


@njit(cache=True)
def sig(x, a):
    """``sig^a(x) = |x|^a sign(x)``."""
    if x == 0.0:
        return 0.0
    return math.copysign(abs(x) ** a, x)


@njit(cache=True)
def predefined_time_term(q, g, t_p):
    """Predefined-time stabilising term ``-(pi / (g T_p)) (sig^(1-g)(Q) + sig^(1+g)(Q))``,
    0 < g < 1."""
    return -(math.pi / (g * t_p)) * (sig(q, 1.0 - g) + sig(q, 1.0 + g))


@njit(cache=True)
def actuator_fault(u, rho, u_bar):
    """Actuator fault model ``u_applied = rho sat(v) + u_bar`` (rho = 1, u_bar = 0: healthy)."""
    return rho * u + u_bar


@dataclass
class BaselineConfig:
    """The stand-in's keys of ``controller`` (defaults = conf/controller/ptftc.yaml's values
    where it sets them): settling time T_p and gain g_pt of the predefined-time terms, the
    exponent kappa of the prescribed-time bound, the actuator fault u = rho v + u_bar. They are
    columns of the shared backstepping block, so the problem builder checks them for every
    design."""

    T_p: float = 3.0
    g_pt: float = 0.5
    kappa: float = 2.0
    fault_rho: float = 1.0
    fault_bias: float = 0.0


#: The registry record (:mod:`stppc.designs`): the compare stage's baseline run.
DESIGN = Design(
    name="ptftc",
    code=1,
    summary="stand-in for ref. [30]: practical prescribed-time fault-tolerant backstepping",
    main_run="baseline",
    schema=BaselineConfig,
)
