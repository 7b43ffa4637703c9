"""The unknowns' ranges, the Sobol design over them and the configs of its design points.

Part of :mod:`stppc.analysis.robustness`."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import qmc

from ...config.scenario import build_problem
from ...errors import ConfigError, as_typed
from ...model.plant import torque_demand
from ..comparison import (
    DESIGN_READINGS,
    DESIGN_SWITCHES,
    NO_LIMITS,
    design_controller,
    with_keys,
)
from .settings import CONTROLLERS, EXTRA_KEYS, KINDS, SCALES

__all__ = [
    "Parameter",
    "Point",
    "check_keys",
    "default_values",
    "design",
    "design_configs",
    "make_point",
    "parameters",
    "peak_torque_demand",
    "point_config",
    "simulation_config",
    "unit_values",
]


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


