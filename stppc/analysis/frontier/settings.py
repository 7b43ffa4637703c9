"""Settings of the frontier stage: constants, its config schema and the settings read from a
config.

Part of :mod:`stppc.analysis.frontier`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ...config.schema import ControllerConfig, StppcConfig
from ...errors import ConfigError
from ..robustness.settings import CI_METHODS

__all__ = [
    "INTERVALS",
    "OUTCOMES",
    "RUNNERS",
    "FrontierConfig",
    "FrontierSettings",
    "Range",
    "settings_of",
]

#: Outcomes of every run, as functions of the margin (``frontier_curves.parquet``).
OUTCOMES = ("completes", "inside_bounds", "converged")
#: Where the chunks run: in this process, or on a Dask cluster.
RUNNERS = ("local", "dask")
#: Interval of the 95 % margin: delta method on log(margin) from the fit's covariance.
INTERVALS = ("delta",)


@dataclass
class Range:
    """A sampled axis of the frontier (uniform between ``low`` and ``high``)."""

    low: float = 0.5
    high: float = 3.0


@dataclass
class FrontierSettings:
    """The ``frontier`` node (``conf/frontier.yaml`` documents every field)."""

    samples: int = 4096
    seed: int = 20250817
    chunk: int = 64
    sample_dt: float = 0.01
    margin: Range = field(default_factory=Range)
    initial_error_scale: Range = field(default_factory=lambda: Range(0.25, 2.0))
    point_mass_inertia: bool = True
    unknowns: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    bins: int = 10
    target: float = 0.95
    confidence: float = 0.95
    ci_method: str = "wilson"
    interval: str = "delta"
    feasibility_grid: int = 2001
    runner: str = "local"
    scheduler: str | None = None
    workers: int = 2
    processes: bool = True


@dataclass
class FrontierConfig(StppcConfig):
    """Schema of the frontier stage: the simulation config (its ``controller`` is STPPC), the
    baseline's controller and the ``frontier`` node (its ``unknowns``: the robustness design's
    table of unknowns, ``conf/unknowns/robustness.yaml``)."""

    baseline: ControllerConfig = field(default_factory=ControllerConfig)  # conf: ptftc
    frontier: FrontierSettings = field(default_factory=FrontierSettings)


def _int(key: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(key, value, f"must be an integer >= {low}")
    return value


def _range(key: str, r, positive: bool = True) -> Range:
    r = r if isinstance(r, Range) else Range(**(r or {}))
    lo, hi = r.low, r.high
    ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
             for v in (lo, hi))
    if not ok or not lo < hi or (positive and lo <= 0):
        raise ConfigError(f"{key}.low", (lo, hi),
                          "needs finite numbers 0 < low < high" if positive
                          else "needs finite numbers low < high")
    return Range(float(lo), float(hi))


def settings_of(cfg: dict) -> FrontierSettings:
    """The validated frontier settings of a stage config.

    Parameters
    ----------
    cfg : dict
        The plain stage config (``conf/frontier.yaml`` composed).

    Returns
    -------
    FrontierSettings

    Raises
    ------
    ConfigError
        Naming the key and its value: a sample count that is not a power of two >= 16, a
        chunk, bin or worker count below its minimum, an empty or inverted range, a level
        outside (0, 1), an unknown runner, interval or interval method, a Dask runner without
        a usable scheduler address.
    """
    f = dict(cfg.get("frontier") or {})
    s = FrontierSettings(**{k: v for k, v in f.items() if k not in ("margin",
                                                                    "initial_error_scale")})
    s.margin = _range("frontier.margin", f.get("margin"))
    s.initial_error_scale = _range("frontier.initial_error_scale",
                                   f.get("initial_error_scale"))
    n = s.samples
    if isinstance(n, bool) or not isinstance(n, int) or n < 16 or n & (n - 1):
        raise ConfigError("frontier.samples", n,
                          "must be a power of two >= 16 (balance of the Sobol sequence)")
    _int("frontier.chunk", s.chunk, 1)
    _int("frontier.bins", s.bins, 2)
    _int("frontier.workers", s.workers, 1)
    _int("frontier.feasibility_grid", s.feasibility_grid, 101)
    if isinstance(s.seed, bool) or not isinstance(s.seed, int) or s.seed < 0:
        raise ConfigError("frontier.seed", s.seed, "must be an integer >= 0")
    for key in ("target", "confidence"):
        v = getattr(s, key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1:
            raise ConfigError(f"frontier.{key}", v, "must be in (0, 1)")
    if not isinstance(s.sample_dt, (int, float)) or isinstance(s.sample_dt, bool) \
            or not s.sample_dt > 0:
        raise ConfigError("frontier.sample_dt", s.sample_dt, "must be a number > 0")
    if s.ci_method not in CI_METHODS:
        raise ConfigError("frontier.ci_method", s.ci_method,
                          f"choose one of {list(CI_METHODS)}")
    if s.interval not in INTERVALS:
        raise ConfigError("frontier.interval", s.interval, f"choose one of {list(INTERVALS)}")
    if s.runner not in RUNNERS:
        raise ConfigError("frontier.runner", s.runner, f"choose one of {list(RUNNERS)}")
    if s.scheduler is not None and (not isinstance(s.scheduler, str)
                                    or "://" not in s.scheduler):
        raise ConfigError("frontier.scheduler", s.scheduler,
                          "must be a scheduler address such as tcp://host:8786, or null")
    if s.scheduler is not None and s.runner != "dask":
        raise ConfigError("frontier.scheduler", s.scheduler,
                          "is only used with frontier.runner=dask")
    for key in ("unknowns", "parameters"):
        if not isinstance(getattr(s, key), dict):
            raise ConfigError(f"frontier.{key}", getattr(s, key), "must be a mapping")
    return s
