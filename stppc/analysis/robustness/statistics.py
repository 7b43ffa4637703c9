"""Fractions with binomial intervals, first-order sensitivity indices and the deciding parameters.

Part of :mod:`stppc.analysis.robustness`."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
from scipy import stats

from .. import claims as claimsmod
from .sampling import Parameter
from .settings import CI_METHODS, CLAIM_IDS, CONTROLLERS, DESIGN_OUTCOMES, SOBOL

__all__ = [
    "deciders",
    "design_fractions",
    "effective_bins",
    "first_order_index",
    "fractions",
    "pair_bins",
    "pair_index",
    "proportion_ci",
    "sensitivity",
]


# ----------------------------------------------------------------------------- statistics
def proportion_ci(k: int, n: int, confidence: float = 0.95, method: str = "wilson"):
    """Fraction k/n and its binomial confidence interval (scipy.stats.binomtest)."""
    if n == 0:
        return math.nan, math.nan, math.nan
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence,
                                                       method=CI_METHODS[method])
    return k / n, float(ci.low), float(ci.high)


def fractions(samples: pd.DataFrame, confidence: float = 0.95,
              method: str = "wilson") -> pd.DataFrame:
    """Per claim and controller, how many design points hold the claim, with the interval.
    Only the Sobol points count (not the default and calibrated points). ``holds_completed``
    counts the points where it holds and the run also reached t_end: the claim tests judge a
    run that stopped at the barrier on the samples before the stop."""
    s = samples[samples["design"] == SOBOL]
    rows = []
    text = {c.claim_id: c.claim for c in claimsmod.CLAIMS}
    for k in CLAIM_IDS:
        for ctrl in CONTROLLERS:
            d = s[(s["controller"] == ctrl) & s[f"claim{k}"].notna()]
            if d.empty:
                continue
            h = d[f"claim{k}"].astype(bool)
            n, kk = int(h.size), int(h.sum())
            f, lo, hi = proportion_ci(kk, n, confidence, method)
            rows.append({"claim": k, "controller": ctrl, "n": n, "holds": kk, "fraction": f,
                         "ci_low": lo, "ci_high": hi, "confidence": confidence,
                         "ci_method": method,
                         "holds_completed": int((h & (d["status"] == "ok")).sum()),
                         "claim_text": text[k]})
    df = pd.DataFrame(rows)
    df[["claim", "n", "holds", "holds_completed"]] = df[
        ["claim", "n", "holds", "holds_completed"]].astype(np.int64)
    return df


def design_fractions(rows: pd.DataFrame, confidence: float = 0.95,
                     method: str = "wilson") -> pd.DataFrame:
    """``robustness_designs.parquet``: per benchmark design (in the order of
    :data:`stppc.engine.layout.DESIGNS`, readings after their design) and outcome of
    :data:`DESIGN_OUTCOMES`, the fraction of Sobol points where it holds with its binomial
    interval (:func:`proportion_ci`), and a row ``rms_tracking_error_after_T_b`` with the
    median and 90th percentile of the worst follower's RMS tracking error after T_b over the
    points where the design completed (``n`` of them), and a row
    ``rms_tracking_error_after_T_b_all_completed`` with the same over the points where every
    design completed (the like-for-like comparison: each design's own completed points are
    different sets)."""
    s = rows[rows["design"] == SOBOL]
    # the points where every design completed: the like-for-like RMS comparison
    every = s.groupby("sample")["completes"].all()
    common = set(every.index[every])
    out = []

    def rms_row(ctrl, outcome, r):
        return {"controller": ctrl, "outcome": outcome, "n": int(r.size), "holds": 0,
                "fraction": math.nan, "ci_low": math.nan, "ci_high": math.nan,
                "confidence": confidence, "ci_method": method,
                "median": float(np.median(r)) if r.size else math.nan,
                "p90": float(np.percentile(r, 90)) if r.size else math.nan}

    for ctrl in dict.fromkeys(s["controller"]):
        d = s[s["controller"] == ctrl]
        n = len(d)
        for o in DESIGN_OUTCOMES:
            k = int(d[o].sum())
            f, lo, hi = proportion_ci(k, n, confidence, method)
            out.append({"controller": ctrl, "outcome": o, "n": n, "holds": k, "fraction": f,
                        "ci_low": lo, "ci_high": hi, "confidence": confidence,
                        "ci_method": method, "median": math.nan, "p90": math.nan})
        out.append(rms_row(ctrl, "rms_tracking_error_after_T_b",
                           d.loc[d["completes"], "rms"].to_numpy(float)))
        out.append(rms_row(ctrl, "rms_tracking_error_after_T_b_all_completed",
                           d.loc[d["sample"].isin(common), "rms"].to_numpy(float)))
    df = pd.DataFrame(out)
    df[["n", "holds"]] = df[["n", "holds"]].astype(np.int64)
    return df


def first_order_index(x, y, bins: int = 8, categorical: bool = False) -> float:
    """Bias-corrected correlation ratio of ``y`` over the groups of ``x`` (its categories,
    or ``bins`` quantile bins): an estimate of the first-order Sobol index
    Var(E[y | x]) / Var(y). NaN when y is constant."""
    y = np.asarray(y, dtype=float)
    n = y.size
    if n < 3 or np.all(y == y[0]):
        return math.nan
    groups = _groups(x, bins, categorical)
    labels, inv = np.unique(groups, return_inverse=True)
    k = labels.size
    if k < 2 or n <= k:
        return math.nan
    ybar = y.mean()
    ss_tot = float(np.sum((y - ybar) ** 2))
    counts = np.bincount(inv)
    means = np.bincount(inv, weights=y) / counts
    ss_b = float(np.sum(counts * (means - ybar) ** 2))
    ms_w = (ss_tot - ss_b) / (n - k)
    return (ss_b - (k - 1) * ms_w) / ss_tot


def effective_bins(n: int, bins: int) -> int:
    """Quantile bins actually used for n points: at most ``bins``, at least 16 points a bin
    (the correction of the index grows with the number of bins over n), at least 2."""
    return max(2, min(int(bins), n // 16))


def _groups(x, bins, categorical):
    x = np.asarray(x)
    bins = effective_bins(x.size, bins)
    if categorical or np.unique(x).size <= bins:
        return x
    r = stats.rankdata(x, method="ordinal")
    return np.minimum(((r - 1) * bins) // x.size, bins - 1)


def _bin_extremes(x, y, bins, categorical, p: Parameter):
    """(lowest, highest) fraction holding over the groups of x, each with its group."""
    g = _groups(x, bins, categorical)
    bins = effective_bins(len(x), bins)
    d = pd.DataFrame({"g": g, "x": x, "y": y}).groupby("g")
    frac = d["y"].mean()
    lo_g, hi_g = frac.idxmin(), frac.idxmax()

    def name(gid):
        xs = d.get_group(gid)["x"]
        if categorical or np.unique(x).size <= bins:
            return f"{p.name} = {xs.iloc[0] if categorical else f'{xs.iloc[0]:.4g}'}"
        return f"{p.name} in [{xs.min():.4g}, {xs.max():.4g}]"

    return (float(frac[lo_g]), name(lo_g)), (float(frac[hi_g]), name(hi_g))


def _spearman(x, y):
    """Spearman's rho and p-value over the pairs where both are finite (NaN if constant)."""
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.all(y[ok] == y[ok][0]) or np.all(x[ok] == x[ok][0]):
        return math.nan, math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", stats.ConstantInputWarning)
        r = stats.spearmanr(x[ok], y[ok])
    return float(r.statistic), float(r.pvalue)


def pair_index(xa, xb, y, n_bins: int, cat_a: bool = False, cat_b: bool = False) -> float:
    """Bias-corrected correlation ratio of ``y`` over the cells of two parameters (their
    joint effect, first order of each plus their interaction)."""
    ga = pd.factorize(_groups(xa, n_bins, cat_a))[0]
    gb = pd.factorize(_groups(xb, n_bins, cat_b))[0]
    return first_order_index(ga * (gb.max() + 1) + gb, y, 0, categorical=True)


def pair_bins(n: int, bins: int) -> int:
    """Bins per axis of a pair: about 16 points a cell, at most ``bins // 2``, at least 2."""
    return max(2, min(int(bins) // 2, int(math.sqrt(n / 16))))


def sensitivity(samples: pd.DataFrame, params: list[Parameter], bins: int = 8,
                min_index: float = 0.05) -> pd.DataFrame:
    """Which unknown decides each claim.

    Rows of ``kind = main``, per claim, controller and parameter: Spearman's rho (and
    p-value) between the parameter and the outcome (NaN for a categorical one), the
    first-order index, its rank, whether it decides the claim (rank 1 and index >=
    ``min_index``), the fraction holding in the worst and best bin of the parameter, and
    ``value_rho``, Spearman's rho between the parameter and the claim's measured value
    (informative also when the outcome never changes). Rows of ``kind = pair``: the joint
    index of the pair of parameters (``parameter = "a*b"``) on a coarser grid
    (:func:`pair_bins`), for the pairs of the parameters that change the controller's runs.
    Parameters that cannot change a controller's runs, and claims whose outcome never changes,
    get NaN indices."""
    s = samples[samples["design"] == SOBOL]
    rows = []
    for k in CLAIM_IDS:
        for ctrl in CONTROLLERS:
            d = s[(s["controller"] == ctrl) & s[f"claim{k}"].notna()]
            if d.empty:
                continue
            y = d[f"claim{k}"].astype(float).to_numpy()
            varies = not np.all(y == y[0])
            head = {"claim": k, "controller": ctrl, "n": int(y.size), "fraction": float(y.mean())}
            part = []
            for p in params:
                x = d[p.name].to_numpy()
                affects = ctrl in p.controllers
                vrho = rho = pv = fo = math.nan
                if affects and not p.categorical:
                    vrho = _spearman(x.astype(float), d[f"claim{k}_value"].to_numpy(float))[0]
                if affects and varies:
                    fo = first_order_index(x, y, bins, p.categorical)
                    if not p.categorical:
                        rho, pv = _spearman(x.astype(float), y)
                (lo, lo_at), (hi, hi_at) = _bin_extremes(x, y, bins, p.categorical, p)
                part.append({**head, "kind": "main", "parameter": p.name,
                             "register": p.register, "spearman_rho": rho, "spearman_p": pv,
                             "first_order": fo, "value_rho": vrho, "worst_bin": lo,
                             "worst_bin_at": lo_at, "best_bin": hi, "best_bin_at": hi_at})
            _rank(part, min_index)
            pairs = []
            active = [p for p in params if ctrl in p.controllers]
            nb = pair_bins(y.size, bins)
            for i, a in enumerate(active):
                for b in active[i + 1:]:
                    v = (pair_index(d[a.name].to_numpy(), d[b.name].to_numpy(), y, nb,
                                    a.categorical, b.categorical) if varies else math.nan)
                    pairs.append({**head, "kind": "pair", "parameter": f"{a.name}*{b.name}",
                                  "register": f"{a.register}*{b.register}", "first_order": v})
            _rank(pairs, min_index)
            rows += part + pairs
    df = pd.DataFrame(rows)
    df[["claim", "n", "rank"]] = df[["claim", "n", "rank"]].astype(np.int64)
    return df


def _rank(part: list[dict], min_index: float) -> None:
    order = sorted(range(len(part)), key=lambda i: -np.nan_to_num(
        part[i]["first_order"], nan=-np.inf))
    for rank, i in enumerate(order, 1):
        fo = part[i]["first_order"]
        part[i]["rank"] = rank
        part[i]["decides"] = bool(rank == 1 and np.isfinite(fo) and fo >= min_index)


def deciders(sens: pd.DataFrame) -> pd.DataFrame:
    """One row per claim and controller: the deciding parameter (or None) with its index,
    the fraction holding in its worst and best bin, the sum of the first-order indices (well
    below 1: the outcome rests on interactions), the pair with the largest joint index, and
    the parameter that moves the claim's measured value most (largest |value_rho|)."""
    rows = []
    for (k, ctrl), d in sens.groupby(["claim", "controller"], sort=True):
        main, pairs = d[d["kind"] == "main"], d[d["kind"] == "pair"]
        top = main.sort_values("rank").iloc[0]
        tp = pairs.sort_values("rank").iloc[0] if len(pairs) else None
        vr = main["value_rho"].abs()
        vtop = main.loc[vr.idxmax()] if vr.notna().any() else None
        rows.append({"claim": int(k), "controller": ctrl, "fraction": float(top["fraction"]),
                     "decides": top["parameter"] if top["decides"] else None,
                     "register": top["register"] if top["decides"] else None,
                     "first_order": float(top["first_order"]),
                     "spearman_rho": float(top["spearman_rho"]),
                     "worst_bin": float(top["worst_bin"]), "worst_bin_at": top["worst_bin_at"],
                     "best_bin": float(top["best_bin"]), "best_bin_at": top["best_bin_at"],
                     "first_order_sum": float(np.nansum(main["first_order"].clip(lower=0))),
                     "top_pair": None if tp is None or not np.isfinite(tp["first_order"])
                     else tp["parameter"],
                     "top_pair_index": math.nan if tp is None else float(tp["first_order"]),
                     "moves_value": None if vtop is None else vtop["parameter"],
                     "value_rho": math.nan if vtop is None else float(vtop["value_rho"])})
    return pd.DataFrame(rows)


