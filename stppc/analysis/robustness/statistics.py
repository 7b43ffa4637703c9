"""Fractions with binomial intervals, first-order sensitivity indices (RBD-FAST of SALib, the
correlation ratio of a choice) with bootstrap intervals and the deciding parameters.

Part of :mod:`stppc.analysis.robustness`."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
from scipy import signal, stats

from .. import claims as claimsmod
from .sampling import Parameter
from .settings import CI_METHODS, CLAIM_IDS, CONTROLLERS, DESIGN_OUTCOMES, SOBOL

__all__ = [
    "BINNED",
    "CORRELATION_RATIO",
    "RBD_FAST",
    "correlation_ratio",
    "deciders",
    "design_fractions",
    "effective_bins",
    "first_order_index",
    "fractions",
    "level_index",
    "pair_bins",
    "pair_index",
    "proportion_ci",
    "rbd_fast_index",
    "rbd_harmonics",
    "rbd_s1",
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


def correlation_ratio(codes, y, axis: int = -1):
    """Bias-corrected correlation ratio ``eps^2 = (SS_between - (K - 1) MS_within) / SS_total``
    of ``y`` over the groups ``codes`` (integers 0..k-1), along ``axis`` (vectorised: the
    statistic of :func:`scipy.stats.bootstrap`). K counts the groups present. For a discrete
    factor it estimates the first-order index Var(E[y | x]) / Var(y) exactly, level by level;
    the correction removes the (K - 1) / (n - 1) that plain eta^2 gains from noise alone. 0
    where y does not vary (nothing to explain: a bootstrap resample of a rare outcome)."""
    codes = np.moveaxis(np.asarray(codes, dtype=np.int64), axis, -1)
    y = np.moveaxis(np.asarray(y, dtype=float), axis, -1)
    shape, n = y.shape[:-1], y.shape[-1]
    codes, y = codes.reshape(-1, n), y.reshape(-1, n)
    b, k = y.shape[0], int(codes.max()) + 1
    cell = (np.arange(b)[:, None] * k + codes).ravel()
    counts = np.bincount(cell, minlength=b * k).reshape(b, k)
    sums = np.bincount(cell, weights=y.ravel(), minlength=b * k).reshape(b, k)
    ybar = y.mean(axis=1)
    ss_tot = np.sum((y - ybar[:, None]) ** 2, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ss_b = np.sum(np.where(counts > 0, sums ** 2 / counts, 0.0), axis=1) - n * ybar ** 2
        kk = (counts > 0).sum(axis=1)
        ms_w = (ss_tot - ss_b) / (n - kk)
        eps = np.where(ss_tot > 1e-12 * n, (ss_b - (kk - 1) * ms_w) / ss_tot, 0.0)
    return eps.reshape(shape)


def first_order_index(x, y, bins: int = 8, categorical: bool = False) -> float:
    """The binned first-order index, kept as the cross-check of the estimators of
    :func:`sensitivity`: :func:`correlation_ratio` of ``y`` over the groups of ``x`` (its
    categories, or ``bins`` quantile bins, :func:`effective_bins`). An estimate of
    Var(E[y | x]) / Var(y) that averages E[y | x] over each bin. NaN when y is constant."""
    y = np.asarray(y, dtype=float)
    n = y.size
    if n < 3 or np.all(y == y[0]):
        return math.nan
    codes = pd.factorize(_groups(x, bins, categorical), sort=True)[0]
    k = int(codes.max()) + 1
    if k < 2 or n <= k:
        return math.nan
    return float(correlation_ratio(codes, y))


def rbd_harmonics(n: int, harmonics: int = 10) -> int:
    """Harmonics M of RBD-FAST for n points: at most ``harmonics`` and at most n // 16, at
    least 1. SALib's bootstrap estimates on half-samples of n / 2 points, whose bias correction
    (Tissot and Prieur) subtracts lambda / (1 - lambda) (1 - S1) with lambda = 2 M / (n / 2):
    n // 16 keeps lambda <= 1/4 there (1/8 on the whole sample)."""
    return max(1, min(int(harmonics), int(n) // 16))


def rbd_s1(x, y, m: int, axis: int = -1):
    """SALib's RBD-FAST first-order index of y on x, bias-corrected, along ``axis``, for
    every other index at once (a bootstrap's resamples in one call): SALib's own steps
    (:func:`SALib.analyze.rbd_fast.permute_outputs`, ``compute_first_order``, ``unskew_S1``)
    written over the leading axes, each sample reordered, its periodogram taken and reduced
    as SALib does for one, so the values equal SALib's sample by sample (tested); 0 where y
    does not vary (a bootstrap resample of a rare outcome)."""
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    y = np.moveaxis(np.asarray(y, dtype=float), axis, -1)
    order = np.argsort(x, axis=-1)
    order = np.concatenate([order[..., ::2], order[..., 1::2][..., ::-1]], axis=-1)
    _, pxx = signal.periodogram(np.take_along_axis(y, order, axis=-1), axis=-1)
    n = y.shape[-1]
    lamb = (2 * m) / n
    with np.errstate(divide="ignore", invalid="ignore"):
        s1 = np.sum(pxx[..., 1:m + 1], axis=-1) / np.sum(pxx[..., 1:], axis=-1)
        s1 = s1 - lamb / (1 - lamb) * (1 - s1)
    return np.where(np.all(y == y[..., :1], axis=-1), 0.0, s1)


def rbd_fast_index(X, y, harmonics: int = 10, resamples: int = 200,
                   confidence: float = 0.95, seed: int = 0):
    """First-order indices of ``y`` on each column of ``X`` by RBD-FAST on the given sample
    (:func:`SALib.analyze.rbd_fast.analyze`; any sample, here the stage's scrambled Sobol
    design): the outputs reordered along each input, the share of their spectrum in the
    first M harmonics (:func:`rbd_harmonics`), bias-corrected. Returns (S1, low, high) arrays.

    The interval is SALib's convention, S1 -+ z se, with se the standard error of SALib's
    estimator over bootstrap resamples of the (x, y) pairs (:func:`scipy.stats.bootstrap`), but
    full-size resamples instead of SALib's ``S1_conf`` half-samples: for a claim that holds (or
    fails) at a few points most half-samples have a constant outcome, and SALib's interval is
    undefined. Centred on the estimate (a percentile interval is not: resampling with
    replacement breaks the Sobol design's balance, which shifts the resampled estimates). NaN
    where y is constant."""
    from SALib.analyze import rbd_fast  # deferred: SALib loads its samplers and plotting

    X = np.asarray(X, dtype=float)
    y = np.asarray(y, dtype=float)
    d = X.shape[1]
    out = np.full((3, d), math.nan)
    if d == 0 or y.size < 16 or np.all(y == y[0]):
        return out[0], out[1], out[2]
    m = rbd_harmonics(y.size, harmonics)
    problem = {"num_vars": d, "names": [f"x{i}" for i in range(d)], "bounds": [[0.0, 1.0]] * d}
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
        warnings.simplefilter("ignore")
        si = rbd_fast.analyze(problem, X, y, M=m, num_resamples=2, conf_level=confidence,
                              seed=int(seed))  # its S1; its own interval is not used (above)
        out[0] = np.asarray(si["S1"], dtype=float)
        for i in range(d):
            se = stats.bootstrap((X[:, i], y), lambda a, b, axis=-1: rbd_s1(a, b, m, axis),
                                 paired=True, vectorized=True, n_resamples=int(resamples),
                                 confidence_level=confidence, method="percentile",
                                 rng=rng).standard_error
            out[1, i], out[2, i] = out[0, i] - _z(confidence) * se, out[0, i] + _z(confidence) * se
    return out[0], out[1], out[2]


def _z(confidence: float) -> float:
    """The normal quantile of a two-sided interval of ``confidence``."""
    return float(stats.norm.ppf(0.5 + confidence / 2))


def level_index(x, y, resamples: int = 200, confidence: float = 0.95, seed: int = 0):
    """First-order index of ``y`` on a discrete parameter ``x`` (a choice: its levels have no
    order RBD-FAST could follow): the :func:`correlation_ratio` over its levels, with the
    interval index -+ z se, se its bootstrap standard error over resamples of the pairs
    (:func:`scipy.stats.bootstrap`), as :func:`rbd_fast_index`. Returns
    (index, low, high); NaN when y is constant or x has one level."""
    y = np.asarray(y, dtype=float)
    codes = pd.factorize(np.asarray(x), sort=True)[0]
    if y.size < 3 or np.all(y == y[0]) or codes.max() < 1 or y.size <= codes.max() + 1:
        return math.nan, math.nan, math.nan
    est = float(correlation_ratio(codes, y))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        se = stats.bootstrap((codes, y), correlation_ratio, paired=True, vectorized=True,
                             n_resamples=int(resamples), confidence_level=confidence,
                             method="percentile", rng=np.random.default_rng(seed)).standard_error
    half = _z(confidence) * float(se)
    return est, est - half, est + half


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


#: ``estimator`` of ``sensitivity.parquet``: RBD-FAST for a continuous parameter, the
#: correlation ratio over the levels for a choice, the binned correlation ratio for a pair.
RBD_FAST, CORRELATION_RATIO, BINNED = "rbd_fast", "correlation_ratio", "binned_correlation_ratio"


def sensitivity(samples: pd.DataFrame, params: list[Parameter], bins: int = 8,
                min_index: float = 0.05, confidence: float = 0.95, resamples: int = 200,
                harmonics: int = 10, seed: int = 0) -> pd.DataFrame:
    """Which unknown decides each claim.

    Rows of ``kind = main``, per claim, controller and parameter: the first-order index of
    the outcome (holds 0/1) ``first_order`` with its interval ``first_order_low`` ..
    ``first_order_high`` (``confidence``, ``resamples`` bootstrap resamples) and the
    ``estimator``: RBD-FAST (:func:`rbd_fast_index`, SALib, on the given Sobol sample, M =
    :func:`rbd_harmonics`) for a uniform or log-uniform parameter; for a choice the correlation
    ratio over its levels (:func:`level_index`), which for a discrete factor is the first-order
    index itself. ``first_order_binned`` is the binned cross-check (:func:`first_order_index`).
    Then its rank (by the point estimate), ``decides``: **rank 1 and the lower end of its
    interval >= min_index** (the interval, not the point estimate, must clear the threshold),
    and the binned cross-check >= min_index (:func:`_rank` says why),
    Spearman's rho (and p-value) between the parameter and the outcome (NaN for a categorical
    one), the fraction holding in the worst and best bin of the parameter, and ``value_rho``,
    Spearman's rho between the parameter and the claim's measured value (informative also when
    the outcome never changes). Rows of ``kind = pair``: the binned joint index of two
    parameters (``parameter = "a*b"``, first order of each plus their interaction) on a coarser
    grid (:func:`pair_bins`), for the pairs of the parameters that change the controller's
    runs: a point estimate without interval (RBD-FAST gives first order only), ranked, never
    deciding. Parameters that cannot change a controller's runs, and claims whose outcome never
    changes, get NaN indices."""
    s = samples[samples["design"] == SOBOL]
    rows = []
    for k in CLAIM_IDS:
        for ctrl in CONTROLLERS:
            d = s[(s["controller"] == ctrl) & s[f"claim{k}"].notna()]
            if d.empty:
                continue
            y = d[f"claim{k}"].astype(float).to_numpy()
            varies = not np.all(y == y[0])
            head = {"claim": k, "controller": ctrl, "n": int(y.size), "fraction": float(y.mean()),
                    "min_index": float(min_index), "confidence": float(confidence)}
            active = [p for p in params if ctrl in p.controllers]
            cont = [p for p in active if p.kind != "choice"]
            rbd = dict(zip([p.name for p in cont], zip(*rbd_fast_index(
                np.column_stack([d[p.name].to_numpy(float) for p in cont]) if cont
                else np.empty((y.size, 0)), y, harmonics, resamples, confidence, seed + k))))
            part = []
            for p in params:
                x = d[p.name].to_numpy()
                affects = ctrl in p.controllers
                vrho = rho = pv = fo = lo_ = hi_ = fb = math.nan
                if affects and not p.categorical:
                    vrho = _spearman(x.astype(float), d[f"claim{k}_value"].to_numpy(float))[0]
                if affects and varies:
                    fo, lo_, hi_ = (level_index(x, y, resamples, confidence, seed + k)
                                    if p.kind == "choice" else rbd[p.name])
                    fb = first_order_index(x, y, bins, p.categorical)
                    if not p.categorical:
                        rho, pv = _spearman(x.astype(float), y)
                (lo, lo_at), (hi, hi_at) = _bin_extremes(x, y, bins, p.categorical, p)
                part.append({**head, "kind": "main", "parameter": p.name,
                             "register": p.register, "key": p.key,
                             "estimator": CORRELATION_RATIO if p.kind == "choice" else RBD_FAST,
                             "first_order": float(fo), "first_order_low": float(lo_),
                             "first_order_high": float(hi_), "first_order_binned": fb,
                             "spearman_rho": rho, "spearman_p": pv,
                             "value_rho": vrho, "worst_bin": lo,
                             "worst_bin_at": lo_at, "best_bin": hi, "best_bin_at": hi_at})
            _rank(part, min_index)
            pairs = []
            nb = pair_bins(y.size, bins)
            for i, a in enumerate(active):
                for b in active[i + 1:]:
                    v = (pair_index(d[a.name].to_numpy(), d[b.name].to_numpy(), y, nb,
                                    a.categorical, b.categorical) if varies else math.nan)
                    pairs.append({**head, "kind": "pair", "parameter": f"{a.name}*{b.name}",
                                  "register": f"{a.register}*{b.register}",
                                  "key": f"{a.key}*{b.key}", "estimator": BINNED,
                                  "first_order": v, "first_order_low": math.nan,
                                  "first_order_high": math.nan, "first_order_binned": v})
            _rank(pairs, min_index)
            rows += part + pairs
    df = pd.DataFrame(rows)
    df[["claim", "n", "rank"]] = df[["claim", "n", "rank"]].astype(np.int64)
    return df


def _rank(part: list[dict], min_index: float) -> None:
    """Rank by the point estimate; the rule of ``decides``: rank 1, the interval's lower end
    at least ``min_index`` (so a row without interval, a pair, never decides), and the binned
    cross-check at least ``min_index`` too. The last because RBD-FAST reads the outputs in the
    order of one input, and the coordinates of a Sobol design are not independent random
    permutations (the random balance RBD-FAST assumes): an output decided by other inputs
    can show as low-frequency power along an irrelevant one, which no bootstrap of the points
    reveals; the binned index averages the outcome within bins and has no such bias."""
    order = sorted(range(len(part)), key=lambda i: -np.nan_to_num(
        part[i]["first_order"], nan=-np.inf))
    for rank, i in enumerate(order, 1):
        low, fb = part[i]["first_order_low"], part[i]["first_order_binned"]
        part[i]["rank"] = rank
        part[i]["decides"] = bool(rank == 1 and np.isfinite(low) and low >= min_index
                                  and np.isfinite(fb) and fb >= min_index)


def deciders(sens: pd.DataFrame) -> pd.DataFrame:
    """One row per claim and controller: the deciding parameter (or None; ``top_parameter`` is
    the one of rank 1 whether or not it decides) with its index, interval and estimator,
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
                     "key": top.get("key") if top["decides"] else None,
                     "top_parameter": top["parameter"] if np.isfinite(top["first_order"])
                     else None, "estimator": top.get("estimator"),
                     "first_order": float(top["first_order"]),
                     # NaN for a table written before the intervals (older runs)
                     "first_order_low": float(top.get("first_order_low", math.nan)),
                     "first_order_high": float(top.get("first_order_high", math.nan)),
                     "min_index": float(top.get("min_index", math.nan)),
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


