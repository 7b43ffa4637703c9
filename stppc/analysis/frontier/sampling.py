"""The frontier's Sobol design: its axes, the unknowns it shares with the robustness design,
and the configs of its points.

Part of :mod:`stppc.analysis.frontier`.

The axes of a point are the two limit margins (``u_max`` and ``|u_min|`` as multiples of the
peak input the leader demands of the point's own plant, :func:`peak_demand`), the
initial-error scale, and the unknowns of ``robustness.parameters`` (the robustness design's
table, the limit entries left out) with the entries of ``frontier.parameters`` replacing or
adding to them by name (the disturbance amplitudes and F_inf). Every config comes from
:func:`stppc.analysis.robustness.point_config` and :func:`stppc.analysis.robustness.make_point`,
as the robustness design builds its points.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from ...config.scenario import build_graph, build_problem, initial_states
from ...errors import ConfigError, as_typed
from ...model.leader import leader_derivative
from ..demand import demand_series
from ..robustness.sampling import (
    Parameter,
    Point,
    design,
    make_point,
    parameters,
    point_config,
    simulation_config,
)
from ..robustness.settings import SOBOL
from .settings import FrontierSettings

__all__ = [
    "AXES",
    "LIMIT_KEYS",
    "FrontierPoint",
    "axes",
    "frontier_parameters",
    "frontier_point",
    "peak_demand",
    "scaled_initial_states",
    "unit_design",
]

#: Config keys the margins set (entries of ``robustness.parameters`` with these keys are not
#: sampled by the frontier: its margins replace them).
LIMIT_KEYS = ("saturation.u_min", "saturation.u_max")
#: The frontier's own axes, first in every Sobol point.
AXES = ("margin_upper", "margin_lower", "initial_error_scale")


def frontier_parameters(cfg: dict, s: FrontierSettings) -> list[Parameter]:
    """The unknowns sampled besides the frontier's own axes: ``frontier.unknowns`` (the
    robustness design's table) without the limit entries (:data:`LIMIT_KEYS`), each entry of
    ``frontier.parameters`` replacing the entry of its name or added after them.

    Raises
    ------
    ConfigError
        A bad entry, naming its key under ``frontier.unknowns`` or ``frontier.parameters``;
        an entry of ``frontier.parameters`` on a limit key.
    """
    with as_typed("robustness.parameters", "frontier.unknowns"):
        base = [p for p in (parameters(s.unknowns) if s.unknowns else [])
                if p.key not in LIMIT_KEYS]
    with as_typed("robustness.parameters", "frontier.parameters"):
        extra = parameters(s.parameters) if s.parameters else []
    for p in extra:
        if p.key in LIMIT_KEYS:
            raise ConfigError(f"frontier.parameters.{p.name}.key", p.key,
                              "the limits are the frontier's margins (frontier.margin)")
    names = {p.name for p in extra}
    return [p for p in base if p.name not in names] + extra


def axes(s: FrontierSettings) -> list[Parameter]:
    """The frontier's own axes (:data:`AXES`) as uniform parameters of the unit cube (their
    ``key`` is informative: they are set by :func:`frontier_point`, not by key)."""
    m, e = s.margin, s.initial_error_scale
    return [Parameter("margin_upper", "A6", "saturation.u_max", "uniform", m.low, m.high,
                      reason="u_max / peak demand"),
            Parameter("margin_lower", "A6", "saturation.u_min", "uniform", m.low, m.high,
                      reason="|u_min| / peak demand"),
            Parameter("initial_error_scale", "stated", "scenario.initial_states", "uniform",
                      e.low, e.high, reason="x(0) - leader state at t = 0, scaled")]


def unit_design(params: list[Parameter], s: FrontierSettings) -> np.ndarray:
    """The scrambled Sobol points of the study, shape (samples, 3 + len(params)): the axes
    first (:func:`stppc.analysis.robustness.design`, seeded: every process draws the same)."""
    return design(axes(s) + params, s.samples, s.seed)


def scaled_initial_states(cfg: dict, scale: float) -> list[list[float]]:
    """``scenario.initial_states`` with each follower's error from the leader's state at
    t = 0 multiplied by ``scale``: ``x_j(0) = y_0^(j-1)(0) + scale (x_j(0) - y_0^(j-1)(0))``."""
    order = int(cfg["plant"]["order"])
    n = build_graph(cfg["topology"]).n_agents
    x0 = initial_states(cfg["scenario"]["initial_states"], n, order)
    lead = cfg["leader"]
    lp = (float(lead["amplitude"]), float(lead["omega"]), float(lead.get("phase", 0.0)),
          float(lead.get("offset", 0.0)))
    y0 = np.array([leader_derivative(0.0, *lp, j) for j in range(order)])
    return (y0 + float(scale) * (x0 - y0)).tolist()


def peak_demand(problem, dt: float, disturbances: bool = False) -> float:
    """The largest |input| any follower needs to follow the leader exactly over the horizon
    (:func:`stppc.analysis.demand.demand_series` on a grid of step ``dt``), without the
    disturbances by default: the torque the leader itself demands."""
    _, u = demand_series(problem, 0, disturbances=disturbances, dt=dt)
    return float(np.max(np.abs(u)))


@dataclass
class FrontierPoint:
    """One point of the frontier: its robustness-style :class:`Point` (every design's config)
    and the values of its axes."""

    point: Point
    values: dict
    peak: float
    peak_disturbed: float


def frontier_point(cfg: dict, params: list[Parameter], s: FrontierSettings, sample: int,
                   u: np.ndarray) -> FrontierPoint:
    """The point ``sample`` of the design at unit coordinates ``u`` (:func:`unit_design`).

    The unknowns are set as the robustness design sets them
    (:func:`stppc.analysis.robustness.point_config`: J = m l^2 when
    ``frontier.point_mass_inertia``); the peak demand of the sampled plant
    (:func:`peak_demand`, on the ``frontier.sample_dt`` grid) then fixes the limits,
    ``u_max = margin_upper * peak`` and ``u_min = -margin_lower * peak`` (every follower),
    and the initial errors are scaled (:func:`scaled_initial_states`)."""
    own = axes(s)
    values = {p.name: p.value(x) for p, x in zip(own + params, u)}
    others = {p.name: values[p.name] for p in params}
    pm = bool(s.point_mass_inertia)
    base = {k: copy.deepcopy(v) for k, v in cfg.items() if k != "frontier"}
    probe = point_config(base, params, others, s.sample_dt, pm)
    base["scenario"]["initial_states"] = scaled_initial_states(probe,
                                                               values["initial_error_scale"])
    probe["scenario"]["initial_states"] = base["scenario"]["initial_states"]
    problem = build_problem(simulation_config(probe))
    peak = peak_demand(problem, s.sample_dt)
    peak_d = peak_demand(problem, s.sample_dt, disturbances=True)
    base["saturation"]["u_max"] = float(values["margin_upper"] * peak)
    base["saturation"]["u_min"] = -float(values["margin_lower"] * peak)
    point = make_point(base, params, sample, SOBOL, others, s.sample_dt, pm)
    return FrontierPoint(point, values, peak, peak_d)
