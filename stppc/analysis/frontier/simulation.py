"""Simulating one chunk of the frontier: every design at every point of the chunk, in one
kernel batch, and the per-run rows of ``frontier_points.parquet``.

Part of :mod:`stppc.analysis.frontier`. :func:`run_chunk` takes only the plain stage config
and the chunk's index, so that any process (a Dask worker) computes a chunk from the config
alone, the same rows as this process would.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ...designs import funnel
from .. import metrics
from ..robustness.simulation import design_batch, design_outcome
from .sampling import FrontierPoint, frontier_parameters, frontier_point, unit_design
from .settings import FrontierSettings, settings_of

__all__ = ["POINT_COLUMNS", "chunk_count", "chunk_samples", "point_rows", "points_frame",
           "run_chunk"]

#: Columns of ``frontier_points.parquet`` before the sampled unknowns (which follow, one
#: column each, by parameter name).
POINT_COLUMNS = ("sample", "controller", "status", "event_time", "completes", "inside_bounds",
                 "converged", "rms", "max_bound_halfwidth_after_T_a", "margin",
                 "margin_upper", "margin_lower", "u_max", "u_min", "peak_demand",
                 "peak_demand_disturbed", "initial_error_scale", "F_inf", "funnel_feasible",
                 "funnel_required_ratio")


def chunk_count(s: FrontierSettings) -> int:
    """How many chunks the study has (``ceil(samples / chunk)``)."""
    return -(-int(s.samples) // int(s.chunk))


def chunk_samples(s: FrontierSettings, k: int) -> range:
    """The sample indices of chunk ``k``."""
    return range(k * s.chunk, min((k + 1) * s.chunk, s.samples))


def _feasibility(fp: FrontierPoint, grid: int) -> tuple[bool | None, float]:
    """The funnel design's published feasibility condition at the point
    (:func:`stppc.designs.funnel.feasibility`): every follower feasible, and the largest
    required input level as a multiple of the peak demand; (None, NaN) without a funnel
    run."""
    if "funnel" not in fp.point.designs:
        return None, math.nan
    f = funnel.feasibility(fp.point.config("funnel"), n_grid=grid)
    return bool(np.all(f["feasible"])), float(np.max(f["required"])) / fp.peak


def point_rows(fp: FrontierPoint, runs: dict, params, grid: int) -> list[dict]:
    """The rows of one simulated point: one per design label of ``runs`` (label ->
    ``(Result, config)``, :func:`stppc.analysis.robustness.design_batch`)."""
    feasible, required = _feasibility(fp, grid)
    sat = fp.point.stppc["saturation"]
    common = {"sample": fp.point.sample, "margin": min(fp.values["margin_upper"],
                                                       fp.values["margin_lower"]),
              "margin_upper": fp.values["margin_upper"],
              "margin_lower": fp.values["margin_lower"],
              "u_max": float(sat["u_max"]), "u_min": float(sat["u_min"]),
              "peak_demand": fp.peak, "peak_demand_disturbed": fp.peak_disturbed,
              "initial_error_scale": fp.values["initial_error_scale"],
              "F_inf": float(fp.point.stppc["controller"]["F_inf"]),
              "funnel_feasible": feasible, "funnel_required_ratio": required}
    for p in params:
        v = fp.values[p.name]
        common[p.name] = p.label(v) if p.categorical else float(v)
    rows = []
    for label, (res, cfg) in runs.items():
        view = metrics.View.of(res, cfg, label)
        rows.append({**common, "controller": label, "status": res.status,
                     "event_time": math.nan if res.event_time is None else res.event_time,
                     **design_outcome(view, cfg["controller"]),
                     "max_bound_halfwidth_after_T_a": view.worst("max_bound_halfwidth_after_T_a")})
    return rows


def points_frame(rows: list[dict], params) -> pd.DataFrame:
    """Rows as ``frontier_points.parquet`` holds them: :data:`POINT_COLUMNS`, then one
    column per sampled unknown, fixed column types."""
    cols = list(POINT_COLUMNS) + [p.name for p in params if p.name not in POINT_COLUMNS]
    df = pd.DataFrame(rows, columns=cols)
    types = {"sample": np.int64, "controller": str, "status": str, "completes": bool,
             "inside_bounds": bool, "converged": bool, "funnel_feasible": "boolean"}
    types.update({c: np.float64 for c in cols if c not in types
                  and c not in {p.name for p in params if p.categorical}})
    return df.astype(types)


def run_chunk(cfg: dict, k: int, parallel: bool = True) -> pd.DataFrame:
    """Chunk ``k`` of the study of the plain stage config ``cfg``: its points
    (:func:`stppc.analysis.frontier.sampling.frontier_point`), every design at every point in
    one kernel batch, and their rows (:func:`points_frame`), in sample and design order.

    Parameters
    ----------
    cfg : dict
        The plain frontier stage config.
    k : int
        Chunk index, ``0 <= k < chunk_count``.
    parallel : bool
        The kernel batch on numba's threads or on one thread (a Dask worker is one thread:
        numba's thread pool must not be entered from two threads at once); the same rows.

    Returns
    -------
    DataFrame
        The chunk's rows of ``frontier_points.parquet``.
    """
    s = settings_of(cfg)
    params = frontier_parameters(cfg, s)
    units = unit_design(params, s)
    pts = [frontier_point(cfg, params, s, i, units[i]) for i in chunk_samples(s, k)]
    rows = []
    for fp, runs in zip(pts, design_batch([fp.point for fp in pts], parallel=parallel)):
        rows += point_rows(fp, runs, params, s.feasibility_grid)
    return points_frame(rows, params)
