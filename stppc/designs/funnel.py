"""Funnel control of relative degree two with input saturation, ``controller=funnel``
(benchmark design, not part of the reproduced paper).

Hackl, Hopfe, Ilchmann, Mueller and Trenn, "Funnel control for systems with relative degree
two", SIAM J. Control Optim. 51(2), 2013: the model-free proportional-derivative error feedback

* ``u = -k_0(t)^2 e - k_1(t) e'`` with ``k_0 = 1 / (1 - phi_0^2 e^2)`` and
  ``k_1 = 1 / (1 - phi_1^2 e'^2)`` (:func:`funnel_gain`, :func:`control_law`),

for ``(phi_0, phi_1)`` in the funnel class of that paper (the derivative funnel
``1/phi_1`` must leave room for the error funnel's own rate: ``1/phi_1 >= delta - d/dt
(1/phi_0)``, some ``delta > 0``). The same paper shows that the law also tolerates input
saturation under a feasibility condition on the saturation level; :func:`required_input_level`
and :func:`feasibility` compute a condition of that structure (see their notes: the published
constants were not available here, the bound is a reconstruction).

stppc applies it per follower i to its neighbourhood error ``e_i = zeta_i`` (eq. 3 of the
paper) and the velocity error ``e_i' = sum_j a_ij (x_2,i - x_2,j) + b_i (x_2,i - y_0')``, with

* the error funnel ``1/phi_0 = F(t)``, the paper's level-1 bound (eq. 5, ``controller.F_form``);
* the derivative funnel ``1/phi_1 = psi_1(t) = delta_1 + kappa_1 F(t) + |F'(t)|``
  (:func:`derivative_funnel`), which is in the funnel class with ``delta = delta_1`` by
  construction;
* scalings ``v = -(varsigma_0 k_0^2 e + varsigma_1 k_1 e')`` (the unit gains of the source
  are ``varsigma_0 = varsigma_1 = 1``; Hackl 2017 scales both), and ``u = sat(v)`` (eq. 2).

The law needs the output and its first derivative: relative degree two, plant order n = 2
only (the builder refuses ``plant.order`` != 2). No controller state. A run whose error or
velocity error leaves its funnel (``1 - phi^2 e^2 <= 0``) stops as ``singular``.
reports/reconstruction.md ("Benchmark design funnel") lists the choices and the tuning rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import ConfigError
from ..model import graph as graphmod
from ..model import leader as leadermod
from ..model import leader_family, performance, plant
from . import keys
from .base import Design

__all__ = [
    "DESIGN",
    "FunnelConfig",
    "build_arrays",
    "control_law",
    "derivative_funnel",
    "feasibility",
    "funnel_distance",
    "funnel_gain",
    "required_input_level",
]


@njit(cache=True)
def derivative_funnel(F, F_dot, delta_1, kappa_1):
    """Boundary of the derivative funnel, ``1/phi_1 = delta_1 + kappa_1 F + |F'|``.

    Hackl et al. (2013) require ``(phi_0, phi_1)`` in their funnel class, in which the
    derivative funnel exceeds the speed of the error funnel: ``1/phi_1(t) >= delta -
    d/dt (1/phi_0(t))`` for some ``delta > 0``. With ``1/phi_0 = F`` this holds here for
    ``delta = delta_1`` whatever the sign of F'.

    Parameters
    ----------
    F, F_dot : float
        The error funnel ``1/phi_0 = F(t)`` and its derivative.
    delta_1, kappa_1 : float
        Floor ``delta_1 > 0`` [1/s] and rate ``kappa_1 >= 0`` [1/s].
    """
    return delta_1 + kappa_1 * F + abs(F_dot)


@njit(cache=True)
def funnel_distance(e, psi):
    """``1 - phi^2 e^2`` with ``phi = 1/psi``: > 0 inside the funnel ``|e| < psi``."""
    r = e / psi
    return 1.0 - r * r


@njit(cache=True)
def funnel_gain(dist):
    """Gain ``k = 1 / (1 - phi^2 e^2)`` of Hackl et al. (2013) from
    :func:`funnel_distance`."""
    return 1.0 / dist


@njit(cache=True)
def control_law(e, e_dot, k_0, k_1, s_0, s_1):
    """Funnel controller of relative degree two, ``v = -(s_0 k_0^2 e + s_1 k_1 e')``
    (Hackl et al. 2013 with the scalings ``s_0 = s_1 = 1``)."""
    return -(s_0 * k_0 * k_0 * e + s_1 * k_1 * e_dot)


@dataclass
class FunnelConfig:
    """funnel's keys of ``controller`` (defaults = conf/controller/funnel.yaml): the scalings
    varsigma_0 [1/s^2], varsigma_1 [1/s] of the two gains and the derivative funnel's floor
    delta_1 and rate kappa_1 (the error funnel is F(t): F_0, F_inf, T_b, F_form)."""

    funnel_s0: float = 400.0
    funnel_s1: float = 15.0
    funnel_delta1: float = 1.0
    funnel_kappa1: float = 20.0


def build_arrays(ctl: dict, ctx) -> None:
    """Validate the funnel keys and set its kernel columns (:class:`~stppc.designs.base.Design`).

    ``funnel_s0``, ``funnel_s1``, ``funnel_delta1`` > 0 and ``funnel_kappa1`` >= 0; the
    plant order must be 2 (the relative-degree-two law needs e and e' only). No observer,
    no auxiliary system, no shift function; the unused adaptive and observer gains are
    zeroed so that theta_j and the observer states stay 0."""
    if ctx.order != 2:
        raise ConfigError("plant.order", ctx.order,
                          f"controller.name=funnel supports plant order 2 (the relative-degree-"
                          f"two funnel controller of Hackl et al. 2013); this plant has order "
                          f"{ctx.order}")
    keys.require_off(ctl, "funnel", ("observer", "aux", "shift"),
                     "the funnel controller (Hackl et al. 2013) is model-free: no observer, "
                     "no auxiliary system, no shift function; its funnel is F(t) and needs "
                     "|zeta_i(0)| < F(0)")
    ctx.scen("funnel_s0", keys.number("controller.funnel_s0", ctl.get("funnel_s0"),
                                      positive=True))
    ctx.scen("funnel_s1", keys.number("controller.funnel_s1", ctl.get("funnel_s1"),
                                      positive=True))
    ctx.scen("funnel_delta1", keys.number("controller.funnel_delta1",
                                          ctl.get("funnel_delta1"), positive=True))
    ctx.scen("funnel_kappa1", keys.number("controller.funnel_kappa1",
                                          ctl.get("funnel_kappa1"), nonneg=True))
    ctx.gain("theta0", 0.0)
    ctx.gain("k_d", 0.0)


# ----------------------------------------------------------------------------- feasibility
def required_input_level(demand_max, d2_max, psi1_dot_max, delta_i, g_u):
    """Input level a saturated funnel controller of relative degree two needs (reconstructed
    condition, see Notes).

    Parameters
    ----------
    demand_max : float
        ``sup_t |y_0''(t) - h_2(y_0(t), y_0'(t))|``: the acceleration the plant's drift leaves
        to the input when the follower moves exactly as the leader (the bound on f that the
        source leaves to the user, taken along the leader trajectory).
    d2_max : float
        ``sup_t |d_2(t)|``, bound of the disturbance in the input channel.
    psi1_dot_max : float
        ``sup_t |d/dt (1/phi_1(t))|``, the speed of the derivative funnel.
    delta_i : float
        ``Delta_i = sum_j a_ij + b_i``, the gain of u_i in e_i'' (eq. 3 differentiated twice).
    g_u : float
        Input gain (g_min of the source; constant here).

    Returns
    -------
    float
        ``(demand_max + d2_max + psi1_dot_max / delta_i) / g_u``: the feasibility condition
        asks ``min(-u_min, u_max) > required_input_level``.

    Notes
    -----
    Hopfe, Ilchmann and Ryan, "Funnel control with saturation: nonlinear SISO systems",
    IEEE TAC 55(9), 2010, give for relative degree one a feasibility condition of the form
    ``g_min u_hat > M_f + ||y_ref'||_inf + ||d/dt (1/phi)||_inf`` (plus terms of the
    internal dynamics and the initial state): the saturated input must overcome the drift,
    follow the reference and follow the funnel. Hackl et al. (2013) state a condition of the
    same ingredients for relative degree two ("system data, the saturation bounds, the funnel
    data, bounds on the reference signal, and the initial state"). The exact published
    constants were not available to this reconstruction; this function keeps the structure at
    the derivative level: when ``e_i'`` touches its funnel the saturated input must produce
    ``e_i''`` faster than ``psi_1'``, with the neighbours moving as the leader
    (``x_2,j' = y_0''``), so ``Delta_i g_u u_hat > Delta_i (demand + d_2) + |psi_1'|``.
    It is a necessary-type condition (the follower can at least follow the leader and the
    funnel), not the sufficient condition of the sources.
    """
    return (demand_max + d2_max + psi1_dot_max / delta_i) / g_u


def feasibility(cfg: dict, n_grid: int = 20001) -> dict:
    """The feasibility condition of :func:`required_input_level` for a resolved config (the
    plain dict of a simulation; ``plant.kind=pendulum`` or an order-2 chain).

    The bounds the source leaves to the user are computed from the configured plant along
    the leader trajectory on ``n_grid`` points of ``[0, solver.t_end]``: the drift demand
    ``|y_0'' - h_2(y_0, y_0')|``, the disturbance ``sup |d_2|`` (the sum of the component
    amplitudes of follower i's input channel, an upper bound), and the derivative funnel's
    speed ``sup |psi_1'|`` (central differences of :func:`derivative_funnel` over the grid).

    Returns
    -------
    dict
        ``required`` (one input level per follower), ``available`` (``min(-u_min, u_max)``
        per follower), ``feasible`` (bool per follower), ``demand_max``, ``d2_max``,
        ``psi1_dot_max``, ``delta``.
    """
    pl, ctl, lead = cfg["plant"], cfg["controller"], cfg["leader"]
    if pl.get("kind", "pendulum") == "pendulum":
        k_sin, k_lin, k_cub, g_u = plant.pendulum_coefficients(
            pl["mass"], pl["gravity"], pl["length"], pl["inertia"], pl["friction"])
        k_sin, k_lin, k_cub = k_sin[1], k_lin[1], k_cub[1]
    else:
        if int(pl.get("order", 2)) != 2:
            raise ConfigError("plant.order", pl.get("order"),
                              "the funnel feasibility condition is for plant order 2")
        k_sin, k_lin, k_cub = pl["k_sin"][1], pl["k_lin"][1], pl["k_cub"][1]
        g_u = float(pl.get("input_gain", 1.0))
    topo = cfg["topology"]
    n = int(topo["n_agents"])
    if topo.get("kind", "edges") in graphmod.GENERATED:
        g = graphmod.generated(topo["kind"], n, topo.get("n_chords", 0), topo.get("seed", 0))
    else:
        g = graphmod.from_edges(n, topo["edges"], topo["pins"])
    delta = np.asarray(g.adjacency.sum(axis=1)).ravel() + g.pins
    t = np.linspace(0.0, float(cfg["solver"]["t_end"]), n_grid)
    try:
        kind, lp = leader_family.pack(dict(lead))
    except ValueError as exc:  # (key, value, reason)
        raise ConfigError(*exc.args) from None
    y0, y1, y2 = (np.array([leadermod.leader_signal(s, kind, lp, k) for s in t])
                  for k in (0, 1, 2))
    demand = np.abs(y2 - (k_sin * np.sin(y0) + k_lin * y1 + k_cub * y1**3)).max()
    d2 = np.zeros(n)
    for c in cfg["disturbance"].get("components", []) or []:
        if c.get("j", 1) == 2:
            who = range(n) if c.get("agent", "all") == "all" else [int(c["agent"]) - 1]
            for i in who:
                d2[i] += abs(float(c.get("amplitude", 0.0)))
    form = performance.F_FORMS[ctl["F_form"]]
    T_b = float(ctl["T_b"])
    psi1 = np.array([derivative_funnel.py_func(
        *performance.performance_bound.py_func(s, ctl["F_0"], ctl["F_inf"], T_b, form,
                                               ctl["a_F"]),
        ctl["funnel_delta1"], ctl["funnel_kappa1"]) for s in t])
    psi1_dot = float(np.abs(np.gradient(psi1, t)).max())
    required = np.array([required_input_level(demand, d2[i], psi1_dot, delta[i], g_u)
                         for i in range(n)])
    sat = cfg["saturation"]
    avail = np.minimum(-np.broadcast_to(np.asarray(sat["u_min"], float), n),
                       np.broadcast_to(np.asarray(sat["u_max"], float), n))
    return {"required": required, "available": avail, "feasible": avail > required,
            "demand_max": float(demand), "d2_max": d2, "psi1_dot_max": psi1_dot,
            "delta": delta}


#: The registry record (:mod:`stppc.designs`).
DESIGN = Design(
    name="funnel",
    code=5,
    summary="funnel control of relative degree two with saturation (Hackl et al. 2013)",
    switches={"name": "funnel", "observer": False, "aux": False, "shift": False},
    schema=FunnelConfig,
    scen=("funnel_s0", "funnel_s1", "funnel_delta1", "funnel_kappa1"),
    build=build_arrays,
    paper_bound=True,
)
