"""Reproduction under uncertainty: which claims hold across plausible values of what the paper
leaves out.

Each unknown of the assumptions register (A1..A15 of ``reports/reconstruction.md``) that can
take a value gets a range in config (``robustness.parameters``, each with its reason). A
scrambled, seeded Sobol design (:mod:`scipy.stats.qmc`) over those ranges gives the design
points; each point becomes three runs of the batched RK4 kernel (STPPC, the baseline stand-in
``ptftc``, and the baseline without input limits, which claim 4 needs), in chunks so that the
sampled trajectories stay small. Every run goes through :func:`stppc.analysis.metrics.compute` and the
claim tests of :mod:`stppc.analysis.claims`, on STPPC and on the baseline.

Results
-------
``samples``
    one row per design point and controller: the sampled values, the run's status, each
    claim's outcome (``claim<k>``) and measured value (``claim<k>_value``; the ledger's text
    ``claim<k>_measured`` for the default and calibrated points), and the calibration errors of
    the STPPC run;
``fractions``
    per claim and controller, the fraction of design points in which it holds with a
    binomial confidence interval (Wilson or Clopper-Pearson, :func:`scipy.stats.binomtest`).
    Scrambled Sobol points are a randomised quasi-Monte Carlo design, whose estimates vary
    less than those of i.i.d. sampling, so the binomial interval is conservative;
``sensitivity``
    per claim, controller and parameter: Spearman's rank correlation between the parameter
    and the outcome, and a first-order index, the bias-corrected correlation ratio
    ``eps^2 = (SS_between - (K - 1) MS_within) / SS_total`` of the outcome over K quantile
    bins of the parameter (categories for a choice). It estimates the first-order Sobol index
    ``Var(E[Y | X_i]) / Var(Y)`` from the given design, without extra runs. The parameter with
    the largest index (at least ``min_index``) "decides" the claim;
``designs`` (``robustness_designs.parquet``)
    the benchmark of saturation-handling designs (:data:`stppc.engine.layout.DESIGNS`, and the
    ``linear`` reading of awbs) at every Sobol point, in the same kernel batches as the claim
    runs (lcppc and awbs derived from the point's STPPC run, :func:`stppc.analysis.comparison.design_runs`):
    per design the fraction of points where it completes, stays inside its own bounds after
    T_a, and reaches max|zeta| <= F_inf after T_b (binomial intervals as ``fractions``), and
    the median and 90th percentile of its RMS tracking error after T_b over the points where
    it completed;
``design_points`` (``robustness_design_points.parquet``)
    the per-point rows behind ``designs``: one row per design point (Sobol and the default
    point) and design label, with the run's status and its outcomes (:func:`design_outcome`);
``calibration``
    the values of the unknowns, inside their ranges, that best match what the paper reports in
    numbers: saturation starting near 7 s and 12 s (follower 1, Figure 3), the error inside
    the bounds from before T_a = 0.56 s, and converged (|zeta| <= F_inf) by T_b = 3 s. The best
    design points seed :func:`scipy.optimize.differential_evolution` (vectorised: each
    generation is one kernel batch). The calibrated values are reported beside the default
    assumptions, never in their place.

Nothing here reads or writes files except :func:`robustness_stage`, which writes through
:mod:`stppc.store.io` and :mod:`stppc.store.tracking`.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import optimize, stats
from scipy.stats import qmc

from ..config.scenario import build_problem, stack
from ..config.schema import ControllerConfig, StppcConfig
from ..engine.progress import bar
from ..engine.simulate import run_rk4
from ..errors import ConfigError, as_typed
from ..model.plant import torque_demand
from ..store import tracking
from . import claims as claimsmod
from . import metrics
from .comparison import (
    DESIGN_MAIN_RUNS,
    DESIGN_READINGS,
    DESIGN_SWITCHES,
    NO_LIMITS,
    design_controller,
    with_keys,
)

__all__ = [
    "CALIBRATED",
    "CI_METHODS",
    "CLAIM_IDS",
    "CONTROLLERS",
    "DEFAULT",
    "DESIGNS_FILE",
    "DESIGN_OF_ROLE",
    "DESIGN_OUTCOMES",
    "DESIGN_POINTS_FILE",
    "DESIGN_POINT_COLUMNS",
    "EXTRA_KEYS",
    "FILES",
    "KINDS",
    "ROLES",
    "SCALES",
    "SOBOL",
    "CalibrationSettings",
    "Parameter",
    "Point",
    "Robustness",
    "RobustnessConfig",
    "RobustnessSettings",
    "calibrate",
    "calibration_table",
    "check_keys",
    "claim_outcomes",
    "compute",
    "deciders",
    "default_values",
    "design",
    "design_configs",
    "design_fractions",
    "design_outcome",
    "design_points_table",
    "effective_bins",
    "first_order_index",
    "fractions",
    "make_point",
    "match_errors",
    "pair_bins",
    "pair_index",
    "parameters",
    "peak_torque_demand",
    "point_config",
    "proportion_ci",
    "refine_claim4",
    "robustness_stage",
    "sampling_check",
    "sensitivity",
    "settings_of",
    "simulation_config",
    "sweep",
    "thresholds_of",
    "unit_values",
]

CONTROLLERS = ("stppc", "ptftc")
CLAIM_IDS = (1, 2, 3, 4, 5, 6, 7)
KINDS = ("uniform", "loguniform", "choice")
SCALES = ("torque_demand",)
CI_METHODS = {"wilson": "wilson", "exact": "exact", "clopper-pearson": "exact"}
#: Config nodes that are not part of a simulation config.
EXTRA_KEYS = ("baseline", "claims", "robustness")
#: Design labels in ``samples``.
SOBOL, DEFAULT, CALIBRATED = "sobol", "default", "calibrated"
#: The three runs of a design point.
ROLES = ("stppc", "baseline", "baseline_unsat")
#: The benchmark designs and the run of a point that is each one's (the other designs' runs
#: are :attr:`Point.designs`, by label).
DESIGN_OF_ROLE = {DESIGN_MAIN_RUNS["stppc"]: "stppc", "baseline": "ptftc"}
#: Outcomes of ``robustness_designs.parquet`` (fractions of the Sobol points).
DESIGN_OUTCOMES = ("completes", "inside_bounds", "converged")


# ----------------------------------------------------------------------------- config schema
@dataclass
class CalibrationSettings:
    """Settings of the calibration against the paper's figures (``robustness.calibration``)."""
    top: int = 16
    maxiter: int = 20
    good_fit: float = 1.0
    time_scale_s: float = 1.0
    entry_scale_s: float = 0.56
    failure_penalty: float = 100.0


@dataclass
class RobustnessSettings:
    """The ``robustness`` node (``conf/robustness.yaml`` documents every field)."""

    samples: int = 512
    seed: int = 20250816
    chunk: int = 32
    sample_dt: float = 0.01
    refine_dt: float | None = 0.001
    check_sample_dts: list = field(default_factory=lambda: [0.001, 0.01])
    check_samples: int = 32
    confidence: float = 0.95
    ci_method: str = "wilson"
    bins: int = 8
    min_index: float = 0.05
    point_mass_inertia: bool = True
    calibration: CalibrationSettings = field(default_factory=CalibrationSettings)
    parameters: dict = field(default_factory=dict)
    not_sampled: dict = field(default_factory=dict)


@dataclass
class RobustnessConfig(StppcConfig):
    """Schema of the robustness stage: the simulation config (its ``controller`` is STPPC),
    the baseline's controller, the claim thresholds and the sweep settings."""

    baseline: ControllerConfig = field(default_factory=ControllerConfig)  # conf: ptftc
    claims: claimsmod.Thresholds = field(default_factory=claimsmod.Thresholds)
    robustness: RobustnessSettings = field(default_factory=RobustnessSettings)


# ----------------------------------------------------------------------------- parameters
@dataclass
class Parameter:
    """One sampled unknown: maps a unit-interval coordinate to a config value."""

    name: str
    register: str
    key: str
    kind: str
    low: float = math.nan
    high: float = math.nan
    choices: list = field(default_factory=list)
    scale: str | None = None
    reason: str = ""

    @property
    def categorical(self) -> bool:
        """A choice among non-numeric options (no order: no rank correlation)."""
        return self.kind == "choice" and not all(_is_number(c) for c in self.choices)

    @property
    def controllers(self) -> tuple:
        """The controllers whose runs this parameter changes."""
        return ("ptftc",) if self.key.startswith("baseline.") else CONTROLLERS

    def value(self, u: float):
        """The sampled value at unit coordinate ``u`` (a ratio for ``scale`` entries; the
        index of the option for a categorical choice)."""
        u = min(max(float(u), 0.0), 1.0)
        if self.kind == "uniform":
            return self.low + u * (self.high - self.low)
        if self.kind == "loguniform":
            return float(math.exp(math.log(self.low) + u * math.log(self.high / self.low)))
        k = min(int(u * len(self.choices)), len(self.choices) - 1)
        return self.choices[k] if not self.categorical else k

    def unit(self, value) -> float:
        """Inverse of :meth:`value` (the middle of an option's cell for a choice); NaN when
        the value is outside the range."""
        if self.kind == "choice":
            opts = list(range(len(self.choices))) if self.categorical else self.choices
            return (opts.index(value) + 0.5) / len(opts) if value in opts else math.nan
        lo, hi, v = self.low, self.high, float(value)
        if self.kind == "loguniform":
            lo, hi, v = math.log(lo), math.log(hi), math.log(v) if v > 0 else -math.inf
        u = (v - lo) / (hi - lo)
        return u if 0.0 <= u <= 1.0 else math.nan

    def label(self, value) -> str:
        if self.categorical:
            c = self.choices[int(value)]
            return str(c.get("label", int(value))) if isinstance(c, dict) else str(c)
        return f"{value:.4g}"

    def config_value(self, value):
        """What is written at ``key``: the option itself for a categorical choice (without
        its ``label``)."""
        if self.categorical:
            c = self.choices[int(value)]
            return {k: v for k, v in c.items() if k != "label"} if isinstance(c, dict) else c
        return value


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def parameters(spec: dict) -> list[Parameter]:
    """Validate ``robustness.parameters`` (name -> entry) and build the parameters.

    Raises
    ------
    ConfigError
        On an empty spec, an unknown kind or scale, a missing reason, or an empty or
        inverted range.
    """
    if not isinstance(spec, dict) or not spec:
        raise ConfigError("robustness.parameters", spec, "needs at least one entry")
    out = []
    for name, e in spec.items():
        key = f"robustness.parameters.{name}"
        if not isinstance(e, dict):
            raise ConfigError(key, e, "must be a mapping")
        kind = e.get("kind")
        if kind not in KINDS:
            raise ConfigError(f"{key}.kind", kind, f"choose one of {list(KINDS)}")
        for req in ("register", "key", "reason"):
            if not isinstance(e.get(req), str) or not e.get(req).strip():
                raise ConfigError(f"{key}.{req}", e.get(req), "must be a non-empty string")
        scale = e.get("scale")
        if scale is not None and scale not in SCALES:
            raise ConfigError(f"{key}.scale", scale, f"choose one of {list(SCALES)} or null")
        p = Parameter(name, e["register"], e["key"], kind, scale=scale, reason=e["reason"])
        if kind == "choice":
            ch = e.get("choices")
            if not isinstance(ch, (list, tuple)) or len(ch) < 2:
                raise ConfigError(f"{key}.choices", ch, "needs at least two options")
            p.choices = list(ch)
        else:
            lo, hi = e.get("low"), e.get("high")
            if not (_is_number(lo) and _is_number(hi)) or not lo < hi:
                raise ConfigError(f"{key}.low", (lo, hi), "needs numbers low < high")
            if kind == "loguniform" and lo <= 0:
                raise ConfigError(f"{key}.low", lo, "must be > 0 for loguniform")
            p.low, p.high = float(lo), float(hi)
        out.append(p)
    return out


def design(params: list[Parameter], n: int, seed: int) -> np.ndarray:
    """Scrambled Sobol points in the unit cube, shape (n, len(params)); ``n`` a power of 2."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 2 or n & (n - 1):
        raise ConfigError("robustness.samples", n,
                          "must be a power of two >= 2 (balance of the Sobol sequence)")
    return qmc.Sobol(d=len(params), scramble=True, seed=seed).random_base2(int(math.log2(n)))


# ----------------------------------------------------------------------------- configs
def _set(node: dict, dotted: str, value) -> None:
    """Set a dotted key whose integer parts index lists (``controller.r.0``); a mapping value
    on a mapping node updates it."""
    *parents, leaf = dotted.split(".")
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node[part]
    if isinstance(node, list):
        node[int(leaf)] = value
    elif isinstance(value, dict) and isinstance(node.get(leaf), dict):
        node[leaf].update(copy.deepcopy(value))
    else:
        node[leaf] = value


def _get(node, dotted: str):
    for part in dotted.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def peak_torque_demand(cfg: dict, n_grid: int = 4001) -> float:
    """Peak |J y0'' + m g l sin y0 + tau_f y0'| over one period of the leader: the torque the
    pendulum needs to follow the leader exactly, without disturbance."""
    p, lead = cfg["plant"], cfg["leader"]
    om = float(lead["omega"])
    t = np.linspace(0.0, 2.0 * math.pi / om, n_grid)
    d = torque_demand(t, float(p["mass"]), float(p["gravity"]), float(p["length"]),
                      float(p["inertia"]), float(p["friction"]), float(lead["amplitude"]), om)
    return float(np.max(np.abs(d)))


def simulation_config(cfg: dict) -> dict:
    """The STPPC simulation config (without the baseline, claims and sweep nodes)."""
    return {k: copy.deepcopy(v) for k, v in cfg.items() if k not in EXTRA_KEYS}


def point_config(cfg: dict, params: list[Parameter], values: dict | None,
                 sample_dt: float, point_mass: bool = True) -> dict:
    """The stage config with one design point's values set (``values`` None: the default
    point), ``solver.sample_dt`` set, J = m l^2 when ``point_mass``, and the ``scale`` entries
    multiplied by the peak torque demand. Keys under ``controller.`` are set on the baseline
    too."""
    c = {k: copy.deepcopy(v) for k, v in cfg.items() if k not in ("robustness", "claims")}
    c["solver"]["sample_dt"] = float(sample_dt)
    scaled = []
    for p in params:
        if values is None or p.name not in values:
            continue
        v = p.config_value(values[p.name])
        if p.scale:
            scaled.append((p, v))
            continue
        _set(c, p.key, v)
        if p.key.startswith("controller."):
            _set(c, "baseline." + p.key[len("controller."):], copy.deepcopy(v))
    if point_mass and values is not None:
        c["plant"]["inertia"] = float(c["plant"]["mass"]) * float(c["plant"]["length"]) ** 2
    if scaled:
        peak = peak_torque_demand(c)
        for p, v in scaled:
            _set(c, p.key, float(v) * peak)
    return c


def check_keys(cfg: dict, params: list[Parameter]) -> None:
    """Every parameter's ``key`` names a value of the stage config (a mapping for a choice
    of mappings); ConfigError naming the parameter otherwise."""
    for p in params:
        try:
            node = _get(cfg, p.key)
        except (KeyError, IndexError, ValueError, TypeError):
            raise ConfigError(f"robustness.parameters.{p.name}.key", p.key,
                              "no such key in the stage config") from None
        if p.categorical and not isinstance(node, dict):
            raise ConfigError(f"robustness.parameters.{p.name}.key", p.key,
                              "a choice of mappings needs a mapping node")


def default_values(cfg: dict, params: list[Parameter]) -> dict:
    """The default point's value of each parameter (a ratio of the peak torque demand for
    ``scale`` entries; the option index, or None if the default is none of the options, for a
    categorical choice)."""
    out = {}
    for p in params:
        raw = _get(cfg, p.key)
        if p.scale:
            out[p.name] = float(raw) / peak_torque_demand(cfg)
        elif p.categorical:
            out[p.name] = next((k for k, c in enumerate(p.choices)
                                if all(raw.get(kk) == vv for kk, vv in c.items()
                                       if kk != "label")), None)
        else:
            out[p.name] = raw
    return out


def unit_values(params: list[Parameter], u: np.ndarray) -> dict:
    """The parameter values of the unit-cube point ``u``."""
    return {p.name: p.value(x) for p, x in zip(params, u)}


@dataclass
class Point:
    """One design point and its three run configs."""

    sample: int
    design: str
    values: dict | None
    stppc: dict
    baseline: dict
    baseline_unsat: dict
    problems: dict = field(default_factory=dict)
    #: configs of the benchmark designs that are not among the three runs, by label
    designs: dict = field(default_factory=dict)

    def config(self, role: str) -> dict:
        """The config of a run: one of :data:`ROLES` or a label of :attr:`designs`."""
        return self.designs[role] if role in self.designs else getattr(self, role)

    def problem(self, role: str):
        """The validated kernel problem of one run (built once)."""
        if role not in self.problems:
            if role.startswith("baseline"):  # built from the baseline node: its keys
                with as_typed("controller", "baseline"):
                    self.problems[role] = build_problem(self.config(role))
            else:
                self.problems[role] = build_problem(self.config(role))
        return self.problems[role]


def make_point(cfg: dict, params, sample: int, label: str, values: dict | None,
               sample_dt: float, point_mass: bool) -> Point:
    """One point of the design: its STPPC and baseline configs."""
    c = point_config(cfg, params, values, sample_dt, point_mass)
    sim = simulation_config(c)
    base = {**copy.deepcopy(sim), "controller": copy.deepcopy(c["baseline"])}
    return Point(sample, label, values, sim, base, with_keys(base, NO_LIMITS),
                 designs=design_configs(sim))


def design_configs(sim: dict) -> dict:
    """The point's lcppc and awbs runs (and awbs' ``linear`` reading), by label, derived from
    its STPPC config as the compare stage derives them (:func:`stppc.analysis.comparison.design_runs`):
    the sampled unknowns of the plant, graph, disturbances and limits apply to every design."""
    out = {}
    for d in DESIGN_SWITCHES:
        c = {**copy.deepcopy(sim), "controller": design_controller(sim["controller"], d)}
        out[d] = c
        for des, key, value in DESIGN_READINGS:
            if des == d:
                out[f"{d}[{key}={value}]"] = with_keys(c, {f"controller.{key}": value})
    return out


# ----------------------------------------------------------------------------- simulation
def _run_point_batch(points: list[Point], with_baseline: bool = True,
                     with_designs: bool = False):
    """Simulate the runs of several points in one kernel batch; returns per point a dict
    controller -> Result (``baseline_unsat`` too; with ``with_designs`` the benchmark designs'
    runs too, by label)."""
    roles = ROLES if with_baseline else ("stppc",)
    per = [roles + (tuple(p.designs) if with_designs else ()) for p in points]
    problems = [p.problem(r) for p, rs in zip(points, per) for r in rs]
    results = run_rk4(stack(problems))
    it = iter(results)
    return [{r: next(it) for r in rs} for rs in per]


def design_outcome(view: metrics.View, ctl: dict) -> dict:
    """The benchmark outcomes of one run: ``completes`` (reached t_end), ``inside_bounds``
    (completed and no follower's zeta outside its own bounds at t >= T_a: a run stopped at a
    bound did not stay inside), ``converged`` (completed and max|zeta| <= F_inf for t >= T_b,
    every follower; F_inf of the run's own controller) and ``rms`` (the worst follower's RMS
    tracking error after T_b; NaN unless completed)."""
    done = view("completed") == 1.0
    viol = view.agents("bound_violations")
    zmax = view.agents("max_abs_zeta_after_T_b")
    rms = view.agents("rms_tracking_error_after_T_b")
    return {"completes": bool(done),
            "inside_bounds": bool(done and viol.size and np.all(viol == 0)),
            "converged": bool(done and zmax.size and np.all(zmax <= float(ctl["F_inf"]))),
            "rms": float(np.nanmax(rms)) if done and np.any(np.isfinite(rms)) else math.nan}


def _design_rows(point: Point, res: dict, views: dict) -> list[dict]:
    """Per benchmark design, its outcomes at one point (stppc, ptftc: the claim runs)."""
    rows = []
    for role, ctrl in DESIGN_OF_ROLE.items():
        rows.append({"sample": point.sample, "design": point.design, "controller": ctrl,
                     "status": res[role].status,
                     **design_outcome(views[role], point.config(role)["controller"])})
    for label, cfg in point.designs.items():
        v = _view(res[label], cfg, label)
        rows.append({"sample": point.sample, "design": point.design, "controller": label,
                     "status": res[label].status, **design_outcome(v, cfg["controller"])})
    return rows


def _view(result, cfg, run):
    return metrics.View(metrics.compute(result, cfg, run=run), run)


def claim_outcomes(views: dict, ctl: dict, th: claimsmod.Thresholds, t_end: float,
                   sample_dt: float) -> dict:
    """Outcomes of the claim tests of one design point, by controller: ``{controller:
    {claim_id: Outcome}}``; claim 4 (the comparison) is listed under the baseline. ``views``
    and ``ctl`` (controller config nodes) are keyed by run (``stppc``, ``baseline``,
    ``baseline_unsat``)."""
    out = {}
    for ctrl, run in (("stppc", "stppc"), ("ptftc", "baseline")):
        out[ctrl] = {k: fn(views[run], ctl[run], th) for k, fn in claimsmod.STPPC_TESTS.items()}
    out["ptftc"][4] = claimsmod.claim4(views["baseline"], views["stppc"],
                                       views["baseline_unsat"], th, t_end, sample_dt)
    return out


def match_errors(view: metrics.View, ctl: dict, th: claimsmod.Thresholds,
                 cal: CalibrationSettings, agent: int = 1) -> dict:
    """Distance of one STPPC run from what the paper reports in numbers.

    ``err_sat_<t>``: |start of the nearest visible saturation episode after T_a - t| for each
    reported time t (follower ``agent``, Figure 3; 20 s when there is none). Visible means
    what the paper says of these episodes ("causing a significant fluctuation in the error",
    the boundary adjusted "flexibly"), tested as claim 3 does: over the episode and its tail
    |zeta| rises by at least F_inf and the bounds' half-width grows by at least F_inf. Without
    it the search finds blips of a few samples that start exactly at 7 s and 12 s.
    ``err_entry``: how much later than T_a the last follower enters the bounds for good;
    ``err_conv``: ``max(0, max_i |zeta_i(T_b)| / F_inf - 1)``. ``objective`` sums their squares, scaled by
    ``time_scale_s``, ``entry_scale_s`` and 1, plus ``failure_penalty`` when the run is not
    ``ok``."""
    t_a, f_inf = float(ctl["T_a"]), float(ctl["F_inf"])
    starts = [s for k, (s, _) in enumerate(view.episodes(agent), 1)
              if view(f"sat_zeta_peak_{k}", agent) - view(f"sat_zeta_start_{k}", agent) >= f_inf
              and view(f"sat_widening_{k}", agent) >= f_inf]
    out = {}
    obj = 0.0
    for t_star in th.saturation_times:
        e = min((abs(s - t_star) for s in starts), default=20.0)
        out[f"err_sat_{t_star:g}"] = e
        obj += (e / cal.time_scale_s) ** 2
    enter = view.agents("t_enter_bounds")
    e_entry = max(0.0, float(np.max(enter)) - t_a) if enter.size else math.inf
    e_entry = min(e_entry, 20.0)
    zb = view.agents("abs_zeta_at_T_b")
    e_conv = max(0.0, float(np.nanmax(zb)) / f_inf - 1.0) if np.any(np.isfinite(zb)) else 20.0
    out["err_entry"], out["err_conv"] = e_entry, e_conv
    obj += (e_entry / cal.entry_scale_s) ** 2 + e_conv ** 2
    if view("status_code") != 0:
        obj += cal.failure_penalty
    out["objective"] = obj
    return out


def _rows(point: Point, params, res: dict, views: dict, th, cal) -> list[dict]:
    """Rows of ``samples`` for one simulated point (its results and metric views by run)."""
    cfg = point.stppc
    ctl = {r: getattr(point, r)["controller"] for r in ROLES}
    outs = claim_outcomes(views, ctl, th, float(cfg["solver"]["t_end"]),
                          float(cfg["solver"]["sample_dt"]))
    errs = match_errors(views["stppc"], ctl["stppc"], th, cal)
    sat = cfg["saturation"]
    # the tightest limits over the followers (a limit may be given per follower)
    common = {"sample": point.sample, "design": point.design,
              "inertia": float(cfg["plant"]["inertia"]),
              "torque_demand": peak_torque_demand(cfg),
              "u_min": float(np.max(sat["u_min"])), "u_max": float(np.min(sat["u_max"]))}
    vals = point.values
    for p in params:
        v = vals[p.name] if vals is not None else None
        common[p.name] = (p.label(v) if v is not None else None) if p.categorical else (
            float(v) if v is not None else math.nan)
    rows = []
    for ctrl, run in (("stppc", "stppc"), ("ptftc", "baseline")):
        r = {**common, "controller": ctrl, "status": res[run].status,
             "event_time": math.nan if res[run].event_time is None else res[run].event_time,
             "claim4_refined": False}
        for k in CLAIM_IDS:
            o = outs[ctrl].get(k)
            r[f"claim{k}"] = None if o is None else bool(o.passed)
            r[f"claim{k}_value"] = math.nan if o is None else float(o.measured_value)
            r[f"claim{k}_measured"] = (o.measured if o is not None and point.design != SOBOL
                                       else None)
        r.update(errs if ctrl == "stppc" else {e: math.nan for e in errs})
        rows.append(r)
    return rows


def _frame(rows: list[dict]) -> pd.DataFrame:
    df = pd.DataFrame(rows)
    for k in CLAIM_IDS:
        df[f"claim{k}"] = df[f"claim{k}"].astype("boolean")
    df["sample"] = df["sample"].astype(np.int64)
    return df


def _refine_candidate(views: dict, ptftc_row: dict) -> bool:
    """Claim 4 failed only because no saturated sample was seen at the singularity: the
    baseline stopped at the barrier, STPPC and the unsaturated baseline ran to the end."""
    return (ptftc_row["claim4"] is False and views["baseline"]("status_code") == 1
            and views["stppc"]("status_code") == 0
            and views["baseline_unsat"]("status_code") == 0)


def refine_claim4(cands: list, th, refine_dt: float, chunk: int = 8) -> None:
    """Re-run the baseline of each candidate ``(point, views, row)`` with output every
    ``refine_dt`` and re-test claim 4 on it (in place in ``row``).

    On a coarse output grid a saturation episode that begins in the last interval before the
    singularity has no sample, so claim 4's test "singular inside a saturation episode" fails
    for want of a sample; the run itself (the RK4 step, the stop) does not depend on the
    output grid. The STPPC and unsaturated-baseline views are reused (claim 4 uses their
    status only)."""
    for i in range(0, len(cands), max(1, int(chunk))):
        part = cands[i:i + chunk]
        cfgs = [with_keys(p.baseline, {"solver.sample_dt": float(refine_dt)}) for p, _, _ in part]
        results = run_rk4(stack([build_problem(c) for c in cfgs]))
        for (p, views, row), c, res in zip(part, cfgs, results):
            o = claimsmod.claim4(_view(res, c, "baseline"), views["stppc"],
                                 views["baseline_unsat"], th, float(c["solver"]["t_end"]),
                                 float(refine_dt))
            row["claim4"], row["claim4_value"] = bool(o.passed), float(o.measured_value)
            row["claim4_refined"] = True
            if row["claim4_measured"] is not None:
                row["claim4_measured"] = o.measured


def sweep(points: list[Point], params, th, cal, chunk: int = 32, refine_dt: float | None = None,
          progress=None, design_rows: list | None = None) -> pd.DataFrame:
    """Simulate the points (``chunk`` at a time, three runs each, one kernel batch per chunk)
    and return their ``samples`` rows. With ``refine_dt`` (finer than the points' output
    grid), claim 4 is re-tested on a finer grid where the coarse one cannot tell
    (:func:`refine_claim4`); ``claim4_refined`` marks those rows. With ``design_rows`` (a
    list), the benchmark designs of every point run in the same batches and their outcomes
    (:func:`design_outcome`) are appended to it."""
    rows, cands = [], []
    with_designs = design_rows is not None
    for i in range(0, len(points), max(1, int(chunk))):
        part = points[i:i + chunk]
        for p, res in zip(part, _run_point_batch(part, with_designs=with_designs)):
            views = {r: _view(res[r], getattr(p, r), r) for r in ROLES if r in res}
            if with_designs:
                design_rows += _design_rows(p, res, views)
            new = _rows(p, params, res, views, th, cal)
            if refine_dt and refine_dt < float(p.stppc["solver"]["sample_dt"]) \
                    and _refine_candidate(views, new[1]):
                cands.append((p, {k: views[k] for k in ("stppc", "baseline_unsat")}, new[1]))
            rows += new
        if progress is not None:
            progress.update(len(part))
    refine_claim4(cands, th, refine_dt)
    return _frame(rows)


# ----------------------------------------------------------------------------- statistics
def proportion_ci(k: int, n: int, confidence: float = 0.95, method: str = "wilson"):
    """Fraction k/n and its binomial confidence interval (scipy.stats.binomtest)."""
    if n == 0:
        return math.nan, math.nan, math.nan
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence,
                                                       method=CI_METHODS[method])
    return k / n, float(ci.low), float(ci.high)


def fractions(samples: pd.DataFrame, confidence: float = 0.95,
              method: str = "wilson") -> pd.DataFrame:
    """Per claim and controller, how many design points hold the claim, with the interval.
    Only the Sobol points count (not the default and calibrated points). ``holds_completed``
    counts the points where it holds and the run also reached t_end: the claim tests judge a
    run that stopped at the barrier on the samples before the stop."""
    s = samples[samples["design"] == SOBOL]
    rows = []
    text = {c.claim_id: c.claim for c in claimsmod.CLAIMS}
    for k in CLAIM_IDS:
        for ctrl in CONTROLLERS:
            d = s[(s["controller"] == ctrl) & s[f"claim{k}"].notna()]
            if d.empty:
                continue
            h = d[f"claim{k}"].astype(bool)
            n, kk = int(h.size), int(h.sum())
            f, lo, hi = proportion_ci(kk, n, confidence, method)
            rows.append({"claim": k, "controller": ctrl, "n": n, "holds": kk, "fraction": f,
                         "ci_low": lo, "ci_high": hi, "confidence": confidence,
                         "ci_method": method,
                         "holds_completed": int((h & (d["status"] == "ok")).sum()),
                         "claim_text": text[k]})
    df = pd.DataFrame(rows)
    df[["claim", "n", "holds", "holds_completed"]] = df[
        ["claim", "n", "holds", "holds_completed"]].astype(np.int64)
    return df


def design_fractions(rows: pd.DataFrame, confidence: float = 0.95,
                     method: str = "wilson") -> pd.DataFrame:
    """``robustness_designs.parquet``: per benchmark design (in the order of
    :data:`stppc.engine.layout.DESIGNS`, readings after their design) and outcome of
    :data:`DESIGN_OUTCOMES`, the fraction of Sobol points where it holds with its binomial
    interval (:func:`proportion_ci`), and a row ``rms_tracking_error_after_T_b`` with the
    median and 90th percentile of the worst follower's RMS tracking error after T_b over the
    points where the design completed (``n`` of them), and a row
    ``rms_tracking_error_after_T_b_all_completed`` with the same over the points where every
    design completed (the like-for-like comparison: each design's own completed points are
    different sets)."""
    s = rows[rows["design"] == SOBOL]
    # the points where every design completed: the like-for-like RMS comparison
    every = s.groupby("sample")["completes"].all()
    common = set(every.index[every])
    out = []

    def rms_row(ctrl, outcome, r):
        return {"controller": ctrl, "outcome": outcome, "n": int(r.size), "holds": 0,
                "fraction": math.nan, "ci_low": math.nan, "ci_high": math.nan,
                "confidence": confidence, "ci_method": method,
                "median": float(np.median(r)) if r.size else math.nan,
                "p90": float(np.percentile(r, 90)) if r.size else math.nan}

    for ctrl in dict.fromkeys(s["controller"]):
        d = s[s["controller"] == ctrl]
        n = len(d)
        for o in DESIGN_OUTCOMES:
            k = int(d[o].sum())
            f, lo, hi = proportion_ci(k, n, confidence, method)
            out.append({"controller": ctrl, "outcome": o, "n": n, "holds": k, "fraction": f,
                        "ci_low": lo, "ci_high": hi, "confidence": confidence,
                        "ci_method": method, "median": math.nan, "p90": math.nan})
        out.append(rms_row(ctrl, "rms_tracking_error_after_T_b",
                           d.loc[d["completes"], "rms"].to_numpy(float)))
        out.append(rms_row(ctrl, "rms_tracking_error_after_T_b_all_completed",
                           d.loc[d["sample"].isin(common), "rms"].to_numpy(float)))
    df = pd.DataFrame(out)
    df[["n", "holds"]] = df[["n", "holds"]].astype(np.int64)
    return df


def first_order_index(x, y, bins: int = 8, categorical: bool = False) -> float:
    """Bias-corrected correlation ratio of ``y`` over the groups of ``x`` (its categories,
    or ``bins`` quantile bins): an estimate of the first-order Sobol index
    Var(E[y | x]) / Var(y). NaN when y is constant."""
    y = np.asarray(y, dtype=float)
    n = y.size
    if n < 3 or np.all(y == y[0]):
        return math.nan
    groups = _groups(x, bins, categorical)
    labels, inv = np.unique(groups, return_inverse=True)
    k = labels.size
    if k < 2 or n <= k:
        return math.nan
    ybar = y.mean()
    ss_tot = float(np.sum((y - ybar) ** 2))
    counts = np.bincount(inv)
    means = np.bincount(inv, weights=y) / counts
    ss_b = float(np.sum(counts * (means - ybar) ** 2))
    ms_w = (ss_tot - ss_b) / (n - k)
    return (ss_b - (k - 1) * ms_w) / ss_tot


def effective_bins(n: int, bins: int) -> int:
    """Quantile bins actually used for n points: at most ``bins``, at least 16 points a bin
    (the correction of the index grows with the number of bins over n), at least 2."""
    return max(2, min(int(bins), n // 16))


def _groups(x, bins, categorical):
    x = np.asarray(x)
    bins = effective_bins(x.size, bins)
    if categorical or np.unique(x).size <= bins:
        return x
    r = stats.rankdata(x, method="ordinal")
    return np.minimum(((r - 1) * bins) // x.size, bins - 1)


def _bin_extremes(x, y, bins, categorical, p: Parameter):
    """(lowest, highest) fraction holding over the groups of x, each with its group."""
    g = _groups(x, bins, categorical)
    bins = effective_bins(len(x), bins)
    d = pd.DataFrame({"g": g, "x": x, "y": y}).groupby("g")
    frac = d["y"].mean()
    lo_g, hi_g = frac.idxmin(), frac.idxmax()

    def name(gid):
        xs = d.get_group(gid)["x"]
        if categorical or np.unique(x).size <= bins:
            return f"{p.name} = {xs.iloc[0] if categorical else f'{xs.iloc[0]:.4g}'}"
        return f"{p.name} in [{xs.min():.4g}, {xs.max():.4g}]"

    return (float(frac[lo_g]), name(lo_g)), (float(frac[hi_g]), name(hi_g))


def _spearman(x, y):
    """Spearman's rho and p-value over the pairs where both are finite (NaN if constant)."""
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.all(y[ok] == y[ok][0]) or np.all(x[ok] == x[ok][0]):
        return math.nan, math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", stats.ConstantInputWarning)
        r = stats.spearmanr(x[ok], y[ok])
    return float(r.statistic), float(r.pvalue)


def pair_index(xa, xb, y, n_bins: int, cat_a: bool = False, cat_b: bool = False) -> float:
    """Bias-corrected correlation ratio of ``y`` over the cells of two parameters (their
    joint effect, first order of each plus their interaction)."""
    ga = pd.factorize(_groups(xa, n_bins, cat_a))[0]
    gb = pd.factorize(_groups(xb, n_bins, cat_b))[0]
    return first_order_index(ga * (gb.max() + 1) + gb, y, 0, categorical=True)


def pair_bins(n: int, bins: int) -> int:
    """Bins per axis of a pair: about 16 points a cell, at most ``bins // 2``, at least 2."""
    return max(2, min(int(bins) // 2, int(math.sqrt(n / 16))))


def sensitivity(samples: pd.DataFrame, params: list[Parameter], bins: int = 8,
                min_index: float = 0.05) -> pd.DataFrame:
    """Which unknown decides each claim.

    Rows of ``kind = main``, per claim, controller and parameter: Spearman's rho (and
    p-value) between the parameter and the outcome (NaN for a categorical one), the
    first-order index, its rank, whether it decides the claim (rank 1 and index >=
    ``min_index``), the fraction holding in the worst and best bin of the parameter, and
    ``value_rho``, Spearman's rho between the parameter and the claim's measured value
    (informative also when the outcome never changes). Rows of ``kind = pair``: the joint
    index of the pair of parameters (``parameter = "a*b"``) on a coarser grid
    (:func:`pair_bins`), for the pairs of the parameters that change the controller's runs.
    Parameters that cannot change a controller's runs, and claims whose outcome never changes,
    get NaN indices."""
    s = samples[samples["design"] == SOBOL]
    rows = []
    for k in CLAIM_IDS:
        for ctrl in CONTROLLERS:
            d = s[(s["controller"] == ctrl) & s[f"claim{k}"].notna()]
            if d.empty:
                continue
            y = d[f"claim{k}"].astype(float).to_numpy()
            varies = not np.all(y == y[0])
            head = {"claim": k, "controller": ctrl, "n": int(y.size), "fraction": float(y.mean())}
            part = []
            for p in params:
                x = d[p.name].to_numpy()
                affects = ctrl in p.controllers
                vrho = rho = pv = fo = math.nan
                if affects and not p.categorical:
                    vrho = _spearman(x.astype(float), d[f"claim{k}_value"].to_numpy(float))[0]
                if affects and varies:
                    fo = first_order_index(x, y, bins, p.categorical)
                    if not p.categorical:
                        rho, pv = _spearman(x.astype(float), y)
                (lo, lo_at), (hi, hi_at) = _bin_extremes(x, y, bins, p.categorical, p)
                part.append({**head, "kind": "main", "parameter": p.name,
                             "register": p.register, "spearman_rho": rho, "spearman_p": pv,
                             "first_order": fo, "value_rho": vrho, "worst_bin": lo,
                             "worst_bin_at": lo_at, "best_bin": hi, "best_bin_at": hi_at})
            _rank(part, min_index)
            pairs = []
            active = [p for p in params if ctrl in p.controllers]
            nb = pair_bins(y.size, bins)
            for i, a in enumerate(active):
                for b in active[i + 1:]:
                    v = (pair_index(d[a.name].to_numpy(), d[b.name].to_numpy(), y, nb,
                                    a.categorical, b.categorical) if varies else math.nan)
                    pairs.append({**head, "kind": "pair", "parameter": f"{a.name}*{b.name}",
                                  "register": f"{a.register}*{b.register}", "first_order": v})
            _rank(pairs, min_index)
            rows += part + pairs
    df = pd.DataFrame(rows)
    df[["claim", "n", "rank"]] = df[["claim", "n", "rank"]].astype(np.int64)
    return df


def _rank(part: list[dict], min_index: float) -> None:
    order = sorted(range(len(part)), key=lambda i: -np.nan_to_num(
        part[i]["first_order"], nan=-np.inf))
    for rank, i in enumerate(order, 1):
        fo = part[i]["first_order"]
        part[i]["rank"] = rank
        part[i]["decides"] = bool(rank == 1 and np.isfinite(fo) and fo >= min_index)


def deciders(sens: pd.DataFrame) -> pd.DataFrame:
    """One row per claim and controller: the deciding parameter (or None) with its index,
    the fraction holding in its worst and best bin, the sum of the first-order indices (well
    below 1: the outcome rests on interactions), the pair with the largest joint index, and
    the parameter that moves the claim's measured value most (largest |value_rho|)."""
    rows = []
    for (k, ctrl), d in sens.groupby(["claim", "controller"], sort=True):
        main, pairs = d[d["kind"] == "main"], d[d["kind"] == "pair"]
        top = main.sort_values("rank").iloc[0]
        tp = pairs.sort_values("rank").iloc[0] if len(pairs) else None
        vr = main["value_rho"].abs()
        vtop = main.loc[vr.idxmax()] if vr.notna().any() else None
        rows.append({"claim": int(k), "controller": ctrl, "fraction": float(top["fraction"]),
                     "decides": top["parameter"] if top["decides"] else None,
                     "register": top["register"] if top["decides"] else None,
                     "first_order": float(top["first_order"]),
                     "spearman_rho": float(top["spearman_rho"]),
                     "worst_bin": float(top["worst_bin"]), "worst_bin_at": top["worst_bin_at"],
                     "best_bin": float(top["best_bin"]), "best_bin_at": top["best_bin_at"],
                     "first_order_sum": float(np.nansum(main["first_order"].clip(lower=0))),
                     "top_pair": None if tp is None or not np.isfinite(tp["first_order"])
                     else tp["parameter"],
                     "top_pair_index": math.nan if tp is None else float(tp["first_order"]),
                     "moves_value": None if vtop is None else vtop["parameter"],
                     "value_rho": math.nan if vtop is None else float(vtop["value_rho"])})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- calibration
def _objective_batch(cfg, params, cal_idx, base_u, th, cal, sample_dt, point_mass):
    """Vectorised objective for differential_evolution: x of shape (len(cal_idx), S). Every
    evaluated point (full unit coordinates) and its objective are appended to ``evals``."""
    evals = []

    def f(x):
        x = np.atleast_2d(np.asarray(x).T if np.ndim(x) == 2 else x[None, :])
        pts, us = [], []
        for row in x:
            u = base_u.copy()
            u[cal_idx] = row
            us.append(u)
            vals = unit_values(params, u)
            pts.append(make_point(cfg, params, -1, CALIBRATED, vals, sample_dt, point_mass))
        res = _run_point_batch(pts, with_baseline=False)
        out = np.array([match_errors(_view(r["stppc"], p.stppc, "stppc"),
                                     p.stppc["controller"], th, cal)["objective"]
                        for p, r in zip(pts, res)])
        evals.extend(zip(us, out))
        return out

    return f, evals


def calibrate(cfg: dict, params: list[Parameter], samples: pd.DataFrame, units: np.ndarray,
              th, cal: CalibrationSettings, sample_dt: float, point_mass: bool,
              seed: int) -> dict:
    """Search the unknowns that change STPPC for the best match to the paper's numbers.

    The ``cal.top`` best Sobol points (by ``objective``) are the initial population of
    :func:`scipy.optimize.differential_evolution` over the unit cube of those parameters
    (``maxiter`` generations, no gradient polish: the objective is piecewise constant on the
    output grid). Parameters of the baseline only stay at their default.

    Returns
    -------
    dict
        ``values`` (calibrated, by name), ``unit`` (their unit coordinates), ``objective``,
        ``best_sobol`` (the best design point's sample id and objective), ``evaluations``,
        ``message``.
    """
    cal_idx = [i for i, p in enumerate(params) if "stppc" in p.controllers]
    defaults = default_values(cfg, params)
    base_u = np.array([p.unit(defaults[p.name]) if defaults[p.name] is not None else 0.5
                       for p in params])
    base_u = np.where(np.isfinite(base_u), base_u, 0.5)
    st = samples[(samples["design"] == SOBOL) & (samples["controller"] == "stppc")]
    best = st.nsmallest(max(5, int(cal.top)), "objective")
    init = units[best["sample"].to_numpy()][:, cal_idx]
    f, evals = _objective_batch(cfg, params, cal_idx, base_u, th, cal, sample_dt, point_mass)
    res = optimize.differential_evolution(
        f, bounds=[(0.0, 1.0)] * len(cal_idx), init=init, maxiter=int(cal.maxiter),
        vectorized=True, updating="deferred", polish=False, seed=seed, tol=0.0)
    u = base_u.copy()
    u[cal_idx] = res.x
    values = unit_values(params, u)
    # every point evaluated that fits about as well: how far the fit pins each unknown down
    pool = [(units[i], o) for i, o in zip(st["sample"], st["objective"])] + evals
    good = [unit_values(params, x) for x, o in pool if o <= cal.good_fit]
    return {"values": values, "good_fits": good, "labels": {p.name: p.label(values[p.name]) for p in params
                                         if p.name in [params[i].name for i in cal_idx]},
            "unit": u, "objective": float(res.fun),
            "best_sobol": {"sample": int(best["sample"].iloc[0]),
                           "objective": float(best["objective"].iloc[0])},
            "evaluations": len(evals), "message": str(res.message),
            "calibrated": [params[i].name for i in cal_idx]}


def _fit_range(p: Parameter, vals: list) -> str:
    """The values of one parameter over the good fits: min-max, or the options seen."""
    if p.kind == "choice":
        return "; ".join(dict.fromkeys(p.label(v) for v in vals))
    return f"{p.label(min(vals))} - {p.label(max(vals))}"


def calibration_table(params: list[Parameter], defaults: dict, cal: dict,
                      samples: pd.DataFrame, units: np.ndarray, th) -> pd.DataFrame:
    """Calibrated values beside the default assumptions (``kind = parameter``; with
    ``good_fits``, the number of evaluated points, Sobol or search, whose objective is at most
    ``good_fit``, and ``good_fit_range``, the values of the parameter over them: a wide range
    means the paper's numbers do not pin the parameter down), the quantities the paper reports
    at the default, best Sobol and calibrated points (``kind = target``), and the claims'
    outcomes there (``kind = claim``)."""
    rows = []
    best = unit_values(params, units[cal["best_sobol"]["sample"]])
    good = cal["good_fits"]
    for p in params:
        d, c = defaults[p.name], cal["values"][p.name]
        calibrated = p.name in cal["calibrated"]
        fit = _fit_range(p, [g[p.name] for g in good]) if calibrated and good else None
        rows.append({"kind": "parameter", "name": p.name, "register": p.register,
                     "paper": None, "default": p.label(d) if d is not None else None,
                     "best_sobol": p.label(best[p.name]),
                     "calibrated": p.label(c) if calibrated else None,
                     "low": p.label(p.value(0.0)) if p.kind != "choice" else None,
                     "high": p.label(p.value(1.0)) if p.kind != "choice" else None,
                     "good_fits": len(good) if calibrated else None, "good_fit_range": fit,
                     "note": ("ratio of the peak torque demand" if p.scale else "")
                     + ("" if calibrated else "baseline only: not calibrated")})
    st = samples[samples["controller"] == "stppc"]
    pick = {DEFAULT: st[st["design"] == DEFAULT],
            "best_sobol": st[st["sample"] == cal["best_sobol"]["sample"]],
            CALIBRATED: st[st["design"] == CALIBRATED]}
    targets = [(f"err_sat_{t:g}",
                f"|start of nearest visible saturation episode - {t:g} s| (follower 1) [s]",
                0.0) for t in th.saturation_times]
    targets += [("err_entry", "entry into the bounds after T_a [s]", 0.0),
                ("err_conv", "max |zeta(T_b)| / F_inf - 1 (if > 0)", 0.0),
                ("objective", "calibration objective", 0.0)]
    for col, what, paper in targets:
        v = {k: (float(d[col].iloc[0]) if len(d) else math.nan) for k, d in pick.items()}
        rows.append({"kind": "target", "name": col, "register": None, "paper": f"{paper:g}",
                     "default": f"{v[DEFAULT]:.4g}", "best_sobol": f"{v['best_sobol']:.4g}",
                     "calibrated": f"{v[CALIBRATED]:.4g}", "low": None, "high": None,
                     "good_fits": None, "good_fit_range": None, "note": what})
    for k in CLAIM_IDS:
        col = f"claim{k}"
        for ctrl in CONTROLLERS:
            sel = samples[samples["controller"] == ctrl]
            v = {DEFAULT: sel[sel["design"] == DEFAULT][col],
                 "best_sobol": sel[sel["sample"] == cal["best_sobol"]["sample"]][col],
                 CALIBRATED: sel[sel["design"] == CALIBRATED][col]}
            if all(x.isna().all() for x in v.values()):
                continue
            fmt = {kk: ("holds" if bool(x.iloc[0]) else "fails") if len(x) and x.notna().all()
                   else None for kk, x in v.items()}
            rows.append({"kind": "claim", "name": f"claim{k}", "register": None,
                         "paper": "holds", "default": fmt[DEFAULT],
                         "best_sobol": fmt["best_sobol"], "calibrated": fmt[CALIBRATED],
                         "low": None, "high": None, "good_fits": None, "good_fit_range": None,
                         "note": ctrl})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- sampling check
def sampling_check(cfg: dict, params, units: np.ndarray, settings: RobustnessSettings, th,
                   cal) -> dict:
    """Claim verdicts of the default point and the first ``check_samples`` design points at
    each of ``check_sample_dts``: whether the sweep's output sampling changes any verdict."""
    pm = settings.point_mass_inertia
    n = min(int(settings.check_samples), len(units))
    verdicts = {}
    for sdt in settings.check_sample_dts:
        pts = [make_point(cfg, params, -1, DEFAULT, None, sdt, pm)]
        pts += [make_point(cfg, params, i, SOBOL, unit_values(params, units[i]), sdt, pm)
                for i in range(n)]
        df = sweep(pts, params, th, cal, chunk=4, refine_dt=settings.refine_dt)
        verdicts[float(sdt)] = df
    dts = list(verdicts)
    ref = verdicts[dts[0]]
    cols = [f"claim{k}" for k in CLAIM_IDS]
    compared, differ = 0, []
    for sdt in dts[1:]:
        other = verdicts[sdt]
        for (_, a), (_, b) in zip(ref.iterrows(), other.iterrows()):
            for c in cols:
                if pd.isna(a[c]) and pd.isna(b[c]):
                    continue
                compared += 1
                if bool(a[c]) != bool(b[c]):
                    differ.append({"sample": int(a["sample"]), "design": a["design"],
                                   "controller": a["controller"], "claim": c,
                                   f"at_{dts[0]:g}": bool(a[c]), f"at_{sdt:g}": bool(b[c])})
    dflt = {f"{sdt:g}": {f"{r['controller']}:{c}": (None if pd.isna(r[c]) else bool(r[c]))
                         for _, r in verdicts[sdt][verdicts[sdt]["design"] == DEFAULT].iterrows()
                         for c in cols}
            for sdt in dts}
    default_same = all(dflt[f"{dts[0]:g}"] == dflt[f"{s:g}"] for s in dts[1:])
    return {"sample_dts": dts, "design_points": n, "default_verdicts": dflt,
            "default_same": default_same, "verdicts_compared": compared,
            "verdicts_differing": len(differ), "differences": differ}


# ----------------------------------------------------------------------------- stage
def settings_of(cfg: dict) -> RobustnessSettings:
    """The robustness settings of a stage config."""
    r = dict(cfg.get("robustness") or {})
    cal = CalibrationSettings(**(r.pop("calibration", None) or {}))
    s = RobustnessSettings(**r, calibration=cal)
    if s.ci_method not in CI_METHODS:
        raise ConfigError("robustness.ci_method", s.ci_method, f"choose one of {list(CI_METHODS)}")
    if not 0 < s.confidence < 1:
        raise ConfigError("robustness.confidence", s.confidence, "must be in (0, 1)")
    if isinstance(s.chunk, bool) or not isinstance(s.chunk, int) or s.chunk < 1:
        raise ConfigError("robustness.chunk", s.chunk, "must be an integer >= 1")
    if isinstance(s.bins, bool) or not isinstance(s.bins, int) or s.bins < 2:
        raise ConfigError("robustness.bins", s.bins, "must be an integer >= 2")
    if cal.top < 5:
        raise ConfigError("robustness.calibration.top", cal.top, "must be >= 5")
    return s


def thresholds_of(cfg: dict) -> claimsmod.Thresholds:
    """The claim thresholds of a stage config."""
    th = cfg.get("claims")
    return th if isinstance(th, claimsmod.Thresholds) else claimsmod.Thresholds(**(th or {}))


@dataclass
class Robustness:
    """The robustness stage's tables."""
    samples: pd.DataFrame
    fractions: pd.DataFrame
    sensitivity: pd.DataFrame
    calibration: pd.DataFrame
    calibrated: dict
    sampling_check: dict
    timings: dict
    designs: pd.DataFrame | None = None  # design_fractions()
    design_points: pd.DataFrame | None = None  # design_points_table()


def compute(cfg: dict) -> Robustness:
    """The whole analysis, no file I/O: validate, sweep the design, fractions, sensitivity,
    calibration, sampling check."""
    s = settings_of(cfg)
    th = thresholds_of(cfg)
    params = parameters(s.parameters)
    check_keys(cfg, params)
    units = design(params, s.samples, s.seed)
    pm = s.point_mass_inertia
    timings = {}
    t0 = time.perf_counter()
    points = [make_point(cfg, params, -1, DEFAULT, None, s.sample_dt, pm)]
    points += [make_point(cfg, params, i, SOBOL, unit_values(params, u), s.sample_dt, pm)
               for i, u in enumerate(units)]
    for p in points:  # every config is validated before anything runs
        for r in ROLES + tuple(p.designs):
            p.problem(r)
    timings["build_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    drows: list = []
    with bar(total=len(points), desc="robustness", unit="point") as b:
        samples = sweep(points, params, th, s.calibration, s.chunk, s.refine_dt, progress=b,
                        design_rows=drows)
    timings["sweep_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cal = calibrate(cfg, params, samples, units, th, s.calibration, s.sample_dt, pm, s.seed)
    calp = make_point(cfg, params, -2, CALIBRATED, cal["values"], s.sample_dt, pm)
    samples = pd.concat([samples, sweep([calp], params, th, s.calibration,
                                        refine_dt=s.refine_dt)],
                        ignore_index=True)
    timings["calibration_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    check = sampling_check(cfg, params, units, s, th, s.calibration)
    timings["sampling_check_s"] = time.perf_counter() - t0
    frac = fractions(samples, s.confidence, s.ci_method)
    sens = sensitivity(samples, params, s.bins, s.min_index)
    defaults = default_values(cfg, params)
    table = calibration_table(params, defaults, cal, samples, units, th)
    dfrac = design_fractions(pd.DataFrame(drows), s.confidence, s.ci_method)
    return Robustness(samples, frac, sens, table, cal, check, timings, dfrac,
                      design_points_table(drows))


FILES = ("samples.parquet", "robustness.parquet", "sensitivity.parquet", "calibration.parquet")
DESIGNS_FILE = "robustness_designs.parquet"
DESIGN_POINTS_FILE = "robustness_design_points.parquet"
#: Columns of ``robustness_design_points.parquet`` (the rows of :func:`_design_rows`).
DESIGN_POINT_COLUMNS = ("sample", "design", "controller", "status", "completes",
                        "inside_bounds", "converged", "rms")


def design_points_table(rows: list[dict]) -> pd.DataFrame:
    """``robustness_design_points.parquet``: the rows of :func:`_design_rows` of every point
    (``design`` ``sobol`` or ``default``; ``controller`` the design label, as in
    ``robustness_designs.parquet``), in sweep order, with fixed column types."""
    df = pd.DataFrame(rows, columns=list(DESIGN_POINT_COLUMNS))
    return df.astype({"sample": np.int64, "design": str, "controller": str, "status": str,
                      "completes": bool, "inside_bounds": bool, "converged": bool,
                      "rms": np.float64})


def robustness_stage(cfg: dict, out_dir, overrides=None) -> dict:
    """Run the robustness analysis and commit ``samples.parquet``, ``robustness.parquet``,
    ``sensitivity.parquet``, ``calibration.parquet``, ``robustness_designs.parquet``,
    ``robustness_design_points.parquet`` and ``run.json`` as the run
    ``out_dir`` (:func:`stppc.store.tracking.tracked_run`); a finished identical run there that
    verifies is reused (``force=true`` recomputes)."""
    return tracking.tracked_run("robustness", cfg, out_dir, _robustness_into, overrides,
                                validate=_validate)


def _validate(cfg: dict) -> None:
    """Bad input of the stage, before anything is written (as :func:`compute` checks it)."""
    s = settings_of(cfg)
    thresholds_of(cfg)
    check_keys(cfg, parameters(s.parameters))


def _robustness_into(cfg: dict, staging) -> tuple[str, dict]:
    rob = compute(cfg)
    for name, df in zip(FILES, (rob.samples, rob.fractions, rob.sensitivity, rob.calibration)):
        staging.write_parquet(df, name)
    staging.write_parquet(rob.designs, DESIGNS_FILE)
    staging.write_parquet(rob.design_points, DESIGN_POINTS_FILE)
    s = settings_of(cfg)
    dec = deciders(rob.sensitivity)
    n_designs = len(design_configs(simulation_config(cfg)))
    return "ok", {
        "n_samples": int(s.samples),
        "n_runs": int((3 + n_designs) * (s.samples + 1)),
        "designs": {f"{r.controller}:{r.outcome}": (
            {"fraction": r.fraction, "ci": [r.ci_low, r.ci_high], "n": r.n}
            if r.outcome in DESIGN_OUTCOMES else {
                "median": r.median if math.isfinite(r.median) else None,
                "p90": r.p90 if math.isfinite(r.p90) else None, "n": r.n})
            for r in rob.designs.itertuples()},
        "fractions": {f"{r.controller}:claim{r.claim}": {
            "fraction": r.fraction, "ci": [r.ci_low, r.ci_high], "n": r.n}
            for r in rob.fractions.itertuples()},
        "decides": {f"{r.controller}:claim{r.claim}": r.decides if isinstance(r.decides, str)
                    else None for r in dec.itertuples()},
        "calibration": {k: v for k, v in rob.calibrated.items()
                        if k not in ("unit", "values", "good_fits")},
        "sampling_check": rob.sampling_check,
        "timings": {k: round(v, 3) for k, v in rob.timings.items()}}
