"""The frontier study's tables, in memory: the per-run rows merged from the chunks, the
curves and the target margins. No file I/O.

Part of :mod:`stppc.analysis.frontier`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..robustness.statistics import proportion_ci
from .runner import run_chunks
from .settings import OUTCOMES, FrontierSettings, settings_of
from .simulation import chunk_count
from .statistics import (
    CURVE_COLUMNS,
    MARGIN_COLUMNS,
    bin_edges,
    binned,
    fit_logistic,
    fitted_curve,
    target_margin,
)

__all__ = [
    "CURVES_FILE",
    "FEASIBILITY_OUTCOMES",
    "FILES",
    "FIT_POINTS",
    "MARGINS_FILE",
    "POINTS_FILE",
    "Frontier",
    "compute",
    "curves_table",
    "margins_table",
    "merge_chunks",
    "tables",
]

POINTS_FILE = "frontier_points.parquet"
CURVES_FILE = "frontier_curves.parquet"
MARGINS_FILE = "frontier_margins.parquet"
FILES = (POINTS_FILE, CURVES_FILE, MARGINS_FILE)
#: Margins of the fitted curve (log-spaced over the sampled range).
FIT_POINTS = 61
#: The funnel design's extra rows of ``frontier_curves.parquet``: the fraction of points that
#: satisfy its feasibility condition, and its completion where the condition holds and where
#: it does not.
FEASIBILITY_OUTCOMES = ("feasible", "completes_if_feasible", "completes_if_infeasible")


@dataclass
class Frontier:
    """The frontier stage's tables."""

    points: pd.DataFrame
    curves: pd.DataFrame
    margins: pd.DataFrame


def merge_chunks(frames) -> pd.DataFrame:
    """The chunks' rows as one table, in sample order (each chunk keeps its design order)."""
    df = pd.concat(list(frames), ignore_index=True)
    return df.sort_values("sample", kind="stable").reset_index(drop=True)


def _series(points: pd.DataFrame) -> dict:
    """(controller, outcome) -> (margins, outcomes) of every curve of the study."""
    out = {}
    for ctrl in dict.fromkeys(points["controller"]):
        d = points[points["controller"] == ctrl]
        m = d["margin"].to_numpy(float)
        for o in OUTCOMES:
            out[(ctrl, o)] = (m, d[o].to_numpy(bool))
        feas = d["funnel_feasible"]
        if ctrl == "funnel" and feas.notna().all():
            f = feas.to_numpy(bool)
            done = d["completes"].to_numpy(bool)
            out[(ctrl, "feasible")] = (m, f)
            out[(ctrl, "completes_if_feasible")] = (m[f], done[f])
            out[(ctrl, "completes_if_infeasible")] = (m[~f], done[~f])
    return out


def curves_table(points: pd.DataFrame, s: FrontierSettings) -> pd.DataFrame:
    """``frontier_curves.parquet``: per design and outcome, the binned fractions
    (``kind = binned``, ``frontier.bins`` equal-width bins of the margin, Wilson or exact
    intervals) and the fitted logistic curve (``kind = fitted``, :data:`FIT_POINTS` margins,
    pointwise intervals); for the funnel design also :data:`FEASIBILITY_OUTCOMES` (the
    conditional completions binned only)."""
    edges = bin_edges(s.margin.low, s.margin.high, s.bins)
    grid = np.geomspace(s.margin.low, s.margin.high, FIT_POINTS)
    rows = []
    for (ctrl, o), (m, y) in _series(points).items():
        head = {"controller": ctrl, "outcome": o, "confidence": s.confidence,
                "ci_method": s.ci_method}
        rows += [{**head, "kind": "binned", **r}
                 for r in binned(m, y, edges, s.confidence, s.ci_method)]
        if not o.startswith("completes_if"):
            rows += [{**head, "kind": "fitted", **r}
                     for r in fitted_curve(fit_logistic(m, y), grid, s.confidence)]
    df = pd.DataFrame(rows, columns=CURVE_COLUMNS)
    return df.astype({"n": np.int64, "holds": np.int64})


def margins_table(points: pd.DataFrame, s: FrontierSettings) -> pd.DataFrame:
    """``frontier_margins.parquet``: per design and outcome (and the funnel's ``feasible``),
    the margin at which the fitted curve reaches ``frontier.target``
    (:func:`stppc.analysis.frontier.statistics.target_margin`, ``status`` saying whether it
    is reached in the sampled range) with its interval, and the fraction of points with
    margin above 1 (both limits beyond the peak demand) where the outcome holds."""
    rows = []
    for (ctrl, o), (m, y) in _series(points).items():
        if o.startswith("completes_if"):
            continue
        t = target_margin(m, y, s.target, s.margin.low, s.margin.high, s.confidence)
        above = m > 1.0
        k, n = int(y[above].sum()), int(above.sum())
        f, lo, hi = proportion_ci(k, n, s.confidence, s.ci_method)
        rows.append({"controller": ctrl, "outcome": o, "target": s.target, **t,
                     "interval": ("separation" if t["status"] == "separated" else
                                  s.interval if np.isfinite(t["margin"]) else "none"),
                     "confidence": s.confidence, "n": int(y.size), "holds": int(y.sum()),
                     "range_low": s.margin.low, "range_high": s.margin.high,
                     "n_above_1": n, "holds_above_1": k, "fraction_above_1": f,
                     "ci_low_above_1": lo, "ci_high_above_1": hi})
    df = pd.DataFrame(rows, columns=MARGIN_COLUMNS)
    return df.astype({"n": np.int64, "holds": np.int64, "n_above_1": np.int64,
                      "holds_above_1": np.int64})


def tables(points: pd.DataFrame, s: FrontierSettings) -> Frontier:
    """Every table of the stage from the merged per-run rows."""
    return Frontier(points, curves_table(points, s), margins_table(points, s))


def compute(cfg: dict, progress=None) -> Frontier:
    """The whole study in this process (``frontier.runner`` as configured), no file I/O and
    no resuming: every chunk computed, merged and summarised.

    Parameters
    ----------
    cfg : dict
        The plain frontier stage config.
    progress : object, optional
        A progress bar (``update(n)`` per finished chunk, in points).
    """
    s = settings_of(cfg)
    frames = {}
    run_chunks(cfg, range(chunk_count(s)), frames.__setitem__, progress=progress)
    return tables(merge_chunks(frames[k] for k in sorted(frames)), s)
