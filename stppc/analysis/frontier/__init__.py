"""Feasibility frontiers: where each controller design works, as a function of how far the
input limits exceed the torque the leader demands.

A scrambled, seeded Sobol design (:func:`stppc.analysis.robustness.design`) over the two limit
margins (``u_max`` and ``|u_min|`` as multiples of the peak demand of the point's plant,
:func:`stppc.analysis.demand.demand_series` without disturbances), the initial-error scale,
and the unknowns of the robustness design (``frontier.unknowns``, its table, the same ranges,
``frontier.parameters`` replacing the disturbance amplitudes' and adding F_inf). At every
point every design of the registry runs (:func:`stppc.analysis.robustness.design_batch`, one
kernel batch per chunk of points), and each run records whether it completed, stayed inside
its own bounds after T_a, converged (max |zeta| <= F_inf after T_b), and the widest half-width
of its bounds after T_a; the funnel design's published feasibility condition
(:func:`stppc.designs.funnel.feasibility`) is evaluated at every point.

Results
-------
``points`` (``frontier_points.parquet``)
    one row per point and design (:data:`POINT_COLUMNS` and the sampled unknowns);
``curves`` (``frontier_curves.parquet``)
    per design and outcome, as functions of the margin ``min(u_max, |u_min|) / peak
    demand``: binned fractions with binomial (Wilson) intervals and the fitted logistic
    curve ``expit(b0 + b1 log m)`` (:mod:`.statistics`);
``margins`` (``frontier_margins.parquet``)
    per design and outcome, the margin at which the fitted curve reaches
    ``frontier.target`` (95 %) with its delta-method interval, or that it is not reached in
    the sampled range, and the fraction holding above margin 1.

The study runs chunk by chunk (:mod:`.runner`: in this process or on Dask); nothing here
reads or writes files: the stage (:func:`stppc.stages.frontier.frontier_stage`) keeps each
finished chunk in the run store and commits the tables.

The parts: :mod:`.settings` (constants, schema), :mod:`.sampling` (axes, points),
:mod:`.simulation` (one chunk), :mod:`.statistics` (fits, intervals), :mod:`.runner`
(local and Dask) and :mod:`.study` (the tables).
"""

from __future__ import annotations

from .runner import dask_client, run_chunks
from .sampling import (
    AXES,
    LIMIT_KEYS,
    FrontierPoint,
    axes,
    frontier_parameters,
    frontier_point,
    peak_demand,
    scaled_initial_states,
    unit_design,
)
from .settings import (
    INTERVALS,
    OUTCOMES,
    RUNNERS,
    FrontierConfig,
    FrontierSettings,
    Range,
    settings_of,
)
from .simulation import (
    POINT_COLUMNS,
    chunk_count,
    chunk_samples,
    point_rows,
    points_frame,
    run_chunk,
)
from .statistics import (
    CURVE_COLUMNS,
    MARGIN_COLUMNS,
    LogisticFit,
    bin_edges,
    binned,
    fit_logistic,
    fitted_curve,
    margin_at,
    target_margin,
)
from .study import (
    CURVES_FILE,
    FEASIBILITY_OUTCOMES,
    FILES,
    FIT_POINTS,
    MARGINS_FILE,
    POINTS_FILE,
    Frontier,
    compute,
    curves_table,
    margins_table,
    merge_chunks,
    tables,
)

__all__ = [
    "AXES",
    "CURVES_FILE",
    "CURVE_COLUMNS",
    "FEASIBILITY_OUTCOMES",
    "FILES",
    "FIT_POINTS",
    "INTERVALS",
    "LIMIT_KEYS",
    "MARGINS_FILE",
    "MARGIN_COLUMNS",
    "OUTCOMES",
    "POINTS_FILE",
    "POINT_COLUMNS",
    "RUNNERS",
    "Frontier",
    "FrontierConfig",
    "FrontierPoint",
    "FrontierSettings",
    "LogisticFit",
    "Range",
    "axes",
    "bin_edges",
    "binned",
    "chunk_count",
    "chunk_samples",
    "compute",
    "curves_table",
    "dask_client",
    "fit_logistic",
    "fitted_curve",
    "frontier_parameters",
    "frontier_point",
    "margin_at",
    "margins_table",
    "merge_chunks",
    "peak_demand",
    "point_rows",
    "points_frame",
    "run_chunk",
    "run_chunks",
    "scaled_initial_states",
    "settings_of",
    "tables",
    "target_margin",
    "unit_design",
]
