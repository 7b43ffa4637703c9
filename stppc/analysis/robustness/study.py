"""The robustness study: every table of the stage computed in memory, no file I/O.

Part of :mod:`stppc.analysis.robustness`."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ...engine.progress import bar
from ...errors import ConfigError
from .. import claims as claimsmod
from .calibration import calibrate, calibration_table, sampling_check
from .sampling import (
    check_keys,
    default_values,
    design,
    make_point,
    parameters,
    unit_values,
)
from .settings import (
    CALIBRATED,
    CI_METHODS,
    DEFAULT,
    ROLES,
    SOBOL,
    CalibrationSettings,
    RobustnessSettings,
)
from .simulation import sweep
from .statistics import design_fractions, fractions, sensitivity

__all__ = [
    "DESIGNS_FILE",
    "DESIGN_POINTS_FILE",
    "DESIGN_POINT_COLUMNS",
    "FILES",
    "Robustness",
    "compute",
    "design_points_table",
    "settings_of",
    "thresholds_of",
]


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
    for name in ("resamples", "harmonics"):
        v = getattr(s, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"robustness.{name}", v, "must be an integer >= 1")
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
    t0 = time.perf_counter()
    sens = sensitivity(samples, params, s.bins, s.min_index, s.confidence, s.resamples,
                       s.harmonics, s.seed)
    timings["sensitivity_s"] = time.perf_counter() - t0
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
