"""Calibration of the unknowns against the numbers the paper reports, and the sampling check.

Part of :mod:`stppc.analysis.robustness`."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import optimize

from .sampling import Parameter, default_values, make_point, unit_values
from .settings import (
    CALIBRATED,
    CLAIM_IDS,
    CONTROLLERS,
    DEFAULT,
    SOBOL,
    CalibrationSettings,
    RobustnessSettings,
)
from .simulation import _run_point_batch, _view, match_errors, sweep

__all__ = [
    "calibrate",
    "calibration_table",
    "sampling_check",
]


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


