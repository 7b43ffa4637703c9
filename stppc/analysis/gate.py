"""Tolerance gate: golden metrics of the paper scenario (STPPC and the baseline), recomputed
and compared on every ``make check`` and in the test suite.

The golden file (``tests/golden/paper_metrics.json``, rewritten only by ``make golden``) holds

* the status of the two main runs and of the benchmark designs' runs on the paper scenario
  (:func:`stppc.analysis.comparison.design_runs`: lcppc, awbs and its linear reading), and the seven
  claim verdicts (compared exactly);
* each claim's ``measured_value`` and ``threshold_value`` (``claim_values``: recorded, so a
  verdict's margin is visible in the file's diff; the verdicts are what is compared);
* the metrics of :data:`GOLDEN_METRICS` (main runs) and :data:`DESIGN_METRICS` (every
  design run: the headline metrics of ``designs.parquet``, per follower), each with its value
  at the scenario's step, an absolute and a relative tolerance, and the two sensitivities they
  were chosen from.

The tolerance rule and the comparison are :func:`tolerances` and :func:`drift_rows`, shared
with the scenario gate (:mod:`stppc.analysis.gate_scenarios`).

Tolerance of one metric with golden value ``g`` (``make golden``, :func:`make_golden`):

* ``delta_dt``: ``|m(dt/2) - g|``, the same RK4 run at half the step;
* ``delta_ivp``: ``|m_ivp - g|``, the run through ``solve_ivp`` (:data:`IVP`: DOP853, rtol
  1e-8, atol 1e-10, max step 10 ms), an independent integrator through the same right-hand
  side (null for a run status or singular follower when solve_ivp ends the barrier approach
  as ``diverged``, which it does as the right-hand side grows without bound there);
* ``abs_tol = max(SAFETY * max(delta_dt, delta_ivp), floor)``: twice the measured numerical
  uncertainty of the metric; the floor is ``TIME_FLOOR_SAMPLES`` sample intervals for a time
  and as many samples for a fraction of samples (an event moves by whole samples), 0
  otherwise;
* ``rel_tol = REL_TOL`` (1e-6): room for round-off of a different machine or library build,
  far below any discretisation effect;
* a metric moves too much with the step or the solver to gate anything (``max(delta_dt,
  delta_ivp) > MAX_REL_SENSITIVITY |g|``) is not gated; it is listed under ``excluded`` with
  its numbers.

A check passes when every recomputed metric satisfies ``|now - g| <= abs_tol + rel_tol |g|``
(two infinities of the same sign, or two NaN, are equal), and statuses and verdicts match.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pandas as pd

from ..config.scenario import build_problem, stack
from ..engine.simulate import solve
from ..store import io, tracking
from . import comparison

__all__ = [
    "DESIGN_METRICS",
    "GOLDEN_METRICS",
    "IVP",
    "MAIN_RUNS",
    "MAX_REL_SENSITIVITY",
    "REL_TOL",
    "SAFETY",
    "SAMPLE_FRACTIONS",
    "TIME_FLOOR_SAMPLES",
    "check",
    "drift",
    "drift_rows",
    "format_drift",
    "make_golden",
    "read_golden",
    "scenario_hash",
    "tolerances",
    "write_golden",
]

SAFETY = 2.0
REL_TOL = 1e-6
TIME_FLOOR_SAMPLES = 2
MAX_REL_SENSITIVITY = 0.05
#: Metrics that are fractions of samples (their floor is a number of samples).
SAMPLE_FRACTIONS = ("sat_fraction", "frac_within_F_inf_after_T_b")
IVP = {"method": "DOP853", "rtol": 1e-8, "atol": 1e-10, "max_step": 0.01}
#: Gated metrics per main run; per-follower metrics are gated for every follower.
GOLDEN_METRICS = {
    comparison.STPPC_RUN: ("status_code", "settling_time", "max_abs_zeta_after_T_b",
                           "rms_tracking_error_after_T_b", "bound_utilisation_max",
                           "sat_start_1", "sat_end_1", "sat_fraction", "peak_abs_v_after_T_a",
                           "control_energy", "obs_nrmse_1", "obs_nrmse_2", "peak_abs_U_1",
                           "growth_ratio_aux"),
    comparison.BASELINE_RUN: ("status_code", "event_time", "singularity_agent",
                              "max_abs_zeta_after_T_b", "rms_tracking_error_after_T_b",
                              "sat_start_1", "control_energy"),
}
MAIN_RUNS = (comparison.STPPC_RUN, comparison.BASELINE_RUN)
#: Gated metrics of every benchmark design run (:func:`stppc.analysis.comparison.design_runs`) on the
#: paper scenario: the per-follower sources of ``designs.parquet``'s headline metrics, and
#: where and when a run stopped.
DESIGN_METRICS = ("status_code", "event_time", "singularity_agent", "t_last",
                  "max_abs_zeta_after_T_b", "rms_tracking_error_after_T_b",
                  "bound_violations", "peak_abs_v_after_T_a", "sat_fraction", "control_energy")


def _gated_runs(cfg: dict, *, half_step=False, ivp=False) -> list:
    """The main runs (no variants) and the design runs of ``cfg``, simulated, optionally at
    half the step or through ``solve_ivp``."""
    c = copy.deepcopy(cfg)
    c["variants"] = False
    if half_step:
        c["solver"]["dt"] = 0.5 * float(c["solver"]["dt"])
    runs = comparison.plan(c) + (comparison.design_runs(c) if c.get("designs", True) else [])
    solver = {"name": "solve_ivp", **IVP} if ivp else {"name": "rk4"}
    for r, res in zip(runs, solve(stack([build_problem(r.cfg) for r in runs]), solver)):
        r.result = res
    return runs


def _metrics_of(comp: comparison.Comparison) -> pd.DataFrame:
    """Metrics of the main runs and of the design runs of a computed comparison."""
    tables = [comp.metrics] + ([comparison.metrics_table(comp.designs)] if comp.designs else [])
    return pd.concat(tables, ignore_index=True)


def _gated(table: pd.DataFrame) -> pd.DataFrame:
    design = table["run"].str.startswith("design[")
    mask = design & table["metric"].isin(DESIGN_METRICS)
    for run, names in GOLDEN_METRICS.items():
        mask |= (table["run"] == run) & table["metric"].isin(names)
    return table[mask].set_index(["run", "agent", "metric"])


def _delta(a: float, b: float) -> float:
    """|a - b| with equal infinities (or two NaN) at distance 0; NaN against a number is
    ``inf``."""
    if math.isnan(a) and math.isnan(b):
        return 0.0
    if math.isinf(a) or math.isinf(b):
        return 0.0 if a == b else math.inf
    if math.isnan(a) or math.isnan(b):
        return math.inf
    return abs(a - b)


def _floor(metric: str, unit: str, cfg: dict) -> float:
    """Smallest tolerance of a metric that moves in whole samples: a time by
    ``TIME_FLOOR_SAMPLES`` sample intervals, a fraction of samples by as many samples."""
    sample_dt = float(cfg["solver"]["sample_dt"])
    if unit == "s":
        return TIME_FLOOR_SAMPLES * sample_dt
    if metric in SAMPLE_FRACTIONS:
        n_samples = float(cfg["solver"]["t_end"]) / sample_dt + 1.0
        return TIME_FLOOR_SAMPLES / n_samples
    return 0.0


def tolerances(now: pd.DataFrame, half: pd.DataFrame, ivp: pd.DataFrame,
               cfg: dict) -> tuple[list, list]:
    """The gate's tolerance rule (module docstring), for every quantity of ``now``.

    Parameters
    ----------
    now, half, ivp : DataFrame
        Gated metrics indexed by ``run, agent, metric`` (with ``value``, ``unit``) at the
        scenario's step, at half the step and through ``solve_ivp``.
    cfg : dict
        A config whose ``solver.sample_dt`` and ``solver.t_end`` give the floors.

    Returns
    -------
    entries, excluded : list of dict
        The gated quantities with ``abs_tol``/``rel_tol`` and those not gated, with the reason.
    """
    entries, excluded = [], []
    for (run, agent, metric), row in now.iterrows():
        g = float(row["value"])
        key = (run, agent, metric)
        d_dt = _delta(float(half["value"].get(key, math.nan)), g)
        d_ivp = _delta(float(ivp["value"].get(key, math.nan)), g)
        if (ivp.loc[(run, 0, "status_code"), "value"] != now.loc[(run, 0, "status_code"), "value"]
                and metric in ("status_code", "singularity_agent")):
            d_ivp = None  # solve_ivp ends a barrier approach as 'diverged': not comparable
        sens = max(d for d in (d_dt, d_ivp) if d is not None)
        entry = {"run": run, "agent": int(agent), "metric": metric, "unit": row["unit"],
                 "value": g, "delta_dt": d_dt, "delta_ivp": d_ivp}
        if math.isfinite(g) and sens > MAX_REL_SENSITIVITY * abs(g):
            excluded.append({**entry, "reason": f"sensitivity {sens:.3g} > "
                             f"{MAX_REL_SENSITIVITY:g} x |value|"})
            continue
        if math.isinf(sens):
            excluded.append({**entry, "reason": "changes class (finite/infinite) with the step "
                             "or the solver"})
            continue
        entries.append({**entry, "abs_tol": max(SAFETY * sens, _floor(metric, row["unit"], cfg)),
                        "rel_tol": REL_TOL})
    return entries, excluded


def drift_rows(entries: list, values: pd.Series, prefix: str = "") -> list[tuple]:
    """``(name, golden, now, tolerance, delta, ok)`` of every golden metric entry against the
    recomputed ``values`` (indexed by ``run, agent, metric``; a missing one is NaN)."""
    rows = []
    for e in entries:
        g = float(e["value"])
        now = float(values.get((e["run"], e["agent"], e["metric"]), math.nan))
        tol = float(e["abs_tol"]) + float(e["rel_tol"]) * (abs(g) if math.isfinite(g) else 0.0)
        d = _delta(now, g)
        rows.append((f"{prefix}{e['run']}/{e['agent']}/{e['metric']}", g, now, tol, d, d <= tol))
    return rows


def scenario_hash(cfg: dict) -> str:
    """Config hash of the comparison, without the gate's own settings."""
    return tracking.config_hash({k: v for k, v in cfg.items() if k != "gate"})


def make_golden(cfg: dict) -> dict:
    """Compute the golden record of the scenario ``cfg`` (compare-stage config): metrics at
    the configured step, their sensitivity to dt/2 and to ``solve_ivp``, tolerances, the
    statuses and the claim verdicts."""
    comp = comparison.compute(cfg)
    now = _gated(_metrics_of(comp))
    half = _gated(comparison.metrics_table(_gated_runs(cfg, half_step=True)))
    ivp = _gated(comparison.metrics_table(_gated_runs(cfg, ivp=True)))
    entries, excluded = tolerances(now, half, ivp, cfg)
    return {
        "about": "Golden metrics of the paper scenario; rewritten only by `make golden`. "
                 "Tolerances: see stppc/analysis/gate.py and tests/golden/README.md.",
        "created": tracking.now_iso(),
        "code": tracking.code_version(),
        "config_hash": scenario_hash(cfg),
        "step": {"dt": float(cfg["solver"]["dt"]),
                 "sample_dt": float(cfg["solver"]["sample_dt"]),
                 "half_dt": 0.5 * float(cfg["solver"]["dt"]), "ivp": IVP},
        "rule": {"safety": SAFETY, "rel_tol": REL_TOL, "time_floor_samples": TIME_FLOOR_SAMPLES,
                 "max_rel_sensitivity": MAX_REL_SENSITIVITY},
        "statuses": {r.name: r.result.status
                     for r in [comp.run(m) for m in MAIN_RUNS] + comp.designs},
        "verdicts": {str(int(k)): v for k, v in zip(comp.claims["claim_id"],
                                                     comp.claims["verdict"])},
        # what each verdict was decided from (recorded, not gated: the verdicts are)
        "claim_values": {str(int(k)): {"measured_value": float(mv), "threshold_value": float(tv)}
                         for k, mv, tv in zip(comp.claims["claim_id"],
                                              comp.claims["measured_value"],
                                              comp.claims["threshold_value"])},
        "metrics": entries,
        "excluded": excluded,
    }


def drift(golden: dict, comp: comparison.Comparison) -> pd.DataFrame:
    """Compare a recomputed comparison with the golden record.

    Returns
    -------
    DataFrame
        One row per gated quantity: ``metric, golden, now, tolerance, delta, ok``.
    """
    rows = []
    for run, status in golden["statuses"].items():
        try:
            now = comp.run(run).result.status
        except StopIteration:  # a design run the comparison no longer has
            now = "missing"
        rows.append((f"{run} status", status, now, "exact", "" if now == status else "changed",
                     now == status))
    verdicts = dict(zip(comp.claims["claim_id"].astype(int).astype(str),
                        comp.claims["verdict"]))
    for cid, v in golden["verdicts"].items():
        now = verdicts.get(cid, "missing")
        rows.append((f"claim {cid} verdict", v, now, "exact", "" if now == v else "changed",
                     now == v))
    table = _metrics_of(comp).set_index(["run", "agent", "metric"])["value"]
    rows += drift_rows(golden["metrics"], table)
    return pd.DataFrame(rows, columns=["metric", "golden", "now", "tolerance", "delta", "ok"])


def read_golden(path) -> dict:
    """The golden file of the paper scenario."""
    return io.read_json(path)


def check(cfg: dict, golden_path) -> pd.DataFrame:
    """Recompute the comparison of ``cfg`` and compare it with the golden file."""
    return drift(read_golden(golden_path), comparison.compute(cfg))


def write_golden(cfg: dict, golden_path) -> dict:
    """Compute the golden quantities of ``cfg`` and write them to ``golden_path``."""
    gold = make_golden(cfg)
    io.write_json(gold, Path(golden_path))
    return gold


def format_drift(table: pd.DataFrame, only_failing: bool = True) -> str:
    """The drift table as text (failing rows only by default)."""
    d = table[~table["ok"]] if only_failing else table

    def cell(x):
        if isinstance(x, float):
            return f"{x:.6g}"
        return str(x)

    cols = ["metric", "golden", "now", "tolerance", "delta"]
    return d[cols].map(cell).to_string(index=False)
