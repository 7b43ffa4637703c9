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
    and the outcome, and the first-order Sobol index ``Var(E[Y | X_i]) / Var(Y)`` of the
    outcome with a bootstrap interval, estimated from the given design without extra runs (the
    design is a scrambled Sobol sample, not a Saltelli design): by RBD-FAST
    (:mod:`SALib.analyze.rbd_fast`, which works on any given sample) for a continuous
    parameter, and for a choice, whose levels have no order, by the bias-corrected correlation
    ratio ``eps^2 = (SS_between - (K - 1) MS_within) / SS_total`` over its K levels (the
    first-order index of a discrete factor). The parameter of rank 1 "decides" the claim when
    the lower end of its interval is at least ``min_index``. The binned correlation ratio over
    quantile bins (``first_order_binned``) is kept as a cross-check, and gives the pair
    indices;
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

Nothing here reads or writes files: the stage function
(:func:`stppc.stages.robustness.robustness_stage`) commits the tables through the run store.

The parts: :mod:`.settings` (constants, schema), :mod:`.sampling` (ranges, Sobol design, point
configs), :mod:`.simulation` (simulating the points), :mod:`.statistics` (fractions, sensitivity),
:mod:`.calibration` (calibration, sampling check) and :mod:`.study` (all of it, in memory).
"""

from __future__ import annotations

from .calibration import (
    calibrate,
    calibration_table,
    sampling_check,
)
from .sampling import (
    Parameter,
    Point,
    check_keys,
    default_values,
    design,
    design_configs,
    make_point,
    parameters,
    peak_torque_demand,
    point_config,
    simulation_config,
    unit_values,
)
from .settings import (
    CALIBRATED,
    CI_METHODS,
    CLAIM_IDS,
    CONTROLLERS,
    DEFAULT,
    DESIGN_OF_ROLE,
    DESIGN_OUTCOMES,
    EXTRA_KEYS,
    KINDS,
    ROLES,
    SCALES,
    SOBOL,
    CalibrationSettings,
    RobustnessConfig,
    RobustnessSettings,
)
from .simulation import (
    claim_outcomes,
    design_batch,
    design_outcome,
    match_errors,
    refine_claim4,
    sweep,
)
from .statistics import (
    BINNED,
    CORRELATION_RATIO,
    RBD_FAST,
    correlation_ratio,
    deciders,
    design_fractions,
    effective_bins,
    first_order_index,
    fractions,
    level_index,
    pair_bins,
    pair_index,
    proportion_ci,
    rbd_fast_index,
    rbd_harmonics,
    rbd_s1,
    sensitivity,
)
from .study import (
    DESIGN_POINT_COLUMNS,
    DESIGN_POINTS_FILE,
    DESIGNS_FILE,
    FILES,
    Robustness,
    compute,
    design_points_table,
    settings_of,
    thresholds_of,
)

__all__ = [
    "BINNED",
    "CALIBRATED",
    "CI_METHODS",
    "CLAIM_IDS",
    "CONTROLLERS",
    "CORRELATION_RATIO",
    "DEFAULT",
    "DESIGNS_FILE",
    "DESIGN_OF_ROLE",
    "DESIGN_OUTCOMES",
    "DESIGN_POINTS_FILE",
    "DESIGN_POINT_COLUMNS",
    "EXTRA_KEYS",
    "FILES",
    "KINDS",
    "RBD_FAST",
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
    "correlation_ratio",
    "deciders",
    "default_values",
    "design",
    "design_batch",
    "design_configs",
    "design_fractions",
    "design_outcome",
    "design_points_table",
    "effective_bins",
    "first_order_index",
    "fractions",
    "level_index",
    "make_point",
    "match_errors",
    "pair_bins",
    "pair_index",
    "parameters",
    "peak_torque_demand",
    "point_config",
    "proportion_ci",
    "rbd_fast_index",
    "rbd_harmonics",
    "rbd_s1",
    "refine_claim4",
    "sampling_check",
    "sensitivity",
    "settings_of",
    "simulation_config",
    "sweep",
    "thresholds_of",
    "unit_values",
]
