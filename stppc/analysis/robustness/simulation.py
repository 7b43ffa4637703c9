"""Simulating design points: every design and claim outcome of each point, in kernel batches.

Part of :mod:`stppc.analysis.robustness`."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ...config.scenario import build_problem, stack
from ...engine.simulate import run_rk4
from .. import claims as claimsmod
from .. import metrics
from ..comparison import (
    with_keys,
)
from .sampling import Point, peak_torque_demand
from .settings import CLAIM_IDS, DESIGN_OF_ROLE, ROLES, SOBOL, CalibrationSettings

__all__ = [
    "claim_outcomes",
    "design_batch",
    "design_outcome",
    "match_errors",
    "refine_claim4",
    "sweep",
]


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


def design_batch(points: list[Point], parallel: bool = True) -> list[dict]:
    """Simulate every benchmark design of each point (the STPPC and baseline runs and
    :attr:`Point.designs`; not the claims' unsaturated baseline) in one kernel batch.

    Parameters
    ----------
    points : list of Point
        Design points (:func:`stppc.analysis.robustness.make_point`).
    parallel : bool
        Members of the batch in parallel (numba prange) or on one thread (the same results).

    Returns
    -------
    list of dict
        Per point, design label (``stppc``, ``ptftc``, the labels of :attr:`Point.designs`)
        -> ``(Result, config)``.
    """
    per = [[(ctrl, role) for role, ctrl in DESIGN_OF_ROLE.items()]
           + [(label, label) for label in p.designs] for p in points]
    results = iter(run_rk4(stack([p.problem(role) for p, runs in zip(points, per)
                                  for _, role in runs]), parallel=parallel))
    return [{label: (next(results), p.config(role)) for label, role in runs}
            for p, runs in zip(points, per)]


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
    return metrics.View.of(result, cfg, run)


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


