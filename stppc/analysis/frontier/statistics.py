"""Probabilities as functions of the margin: binned fractions with Wilson intervals, a fitted
logistic curve, and the margin at which a design reaches a target probability.

Part of :mod:`stppc.analysis.frontier`.

The fit is the logistic curve with a ceiling, ``P(outcome | m) = c expit(b0 + b1 log m)``
(``m`` the margin, ``0 < c <= 1`` the probability the curve levels off at): a design that
fails at a share of the points whatever the margin (for reasons other than the limits) levels
off below 1, and a plain logistic curve, which must reach 1, would put its 95 % margin where
the data never are. Both the plain curve (``c = 1``, the binomial GLM) and the one with a
free ceiling (``c = expit(g)``) are fitted by maximum likelihood with
:func:`scipy.optimize.minimize` (BFGS on the negative log-likelihood and its gradient); the
ceiling is kept when the likelihood-ratio test prefers it at the 5 % level (chi-square, one
degree of freedom). The covariance is the inverse of the observed information at the optimum
(``X' W X`` for the plain curve; central differences of the gradient with the ceiling). The
margin at which the curve reaches ``p`` (only when ``c > p``) is
``m_p = exp((logit(p / c) - b0) / b1)``, its interval the delta method on ``log m_p``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize, special, stats

from ..robustness.statistics import proportion_ci

__all__ = [
    "CURVE_COLUMNS",
    "MARGIN_COLUMNS",
    "LogisticFit",
    "bin_edges",
    "binned",
    "fit_logistic",
    "fitted_curve",
    "margin_at",
    "target_margin",
]

CURVE_COLUMNS = ["controller", "outcome", "kind", "margin", "margin_low", "margin_high", "n",
                 "holds", "fraction", "ci_low", "ci_high", "confidence", "ci_method"]
MARGIN_COLUMNS = ["controller", "outcome", "target", "status", "margin", "ci_low", "ci_high",
                  "interval", "confidence", "b0", "b1", "ceiling", "ceiling_low",
                  "ceiling_high", "n", "holds", "range_low",
                  "range_high", "n_above_1", "holds_above_1", "fraction_above_1",
                  "ci_low_above_1", "ci_high_above_1"]


@dataclass
class LogisticFit:
    """A fitted ``c expit(b0 + b1 log m)``: coefficients, the ceiling ``c`` (1 unless the
    likelihood-ratio test keeps a free one; then ``ceiling_fitted`` and the covariance is of
    ``(b0, b1, g)`` with ``c = expit(g)``, else of ``(b0, b1)``) and how it ended (``ok``;
    ``constant`` when every outcome is the same, ``separated`` when a margin splits the
    outcomes completely: no finite maximum-likelihood estimate)."""

    b0: float
    b1: float
    cov: np.ndarray
    status: str
    n: int
    c: float = 1.0
    ceiling_fitted: bool = False

    def p(self, m) -> np.ndarray:
        """The fitted probability at margins ``m``."""
        return self.c * special.expit(self.b0 + self.b1 * np.log(np.asarray(m, dtype=float)))

    def ceiling_ci(self, confidence: float = 0.95) -> tuple[float, float]:
        """The ceiling's interval (delta method on its logit ``g``); NaN without a fitted
        ceiling."""
        if not self.ceiling_fitted:
            return math.nan, math.nan
        g = special.logit(self.c)
        se = math.sqrt(max(float(self.cov[2, 2]), 0.0))
        z = stats.norm.ppf(0.5 + confidence / 2)
        return float(special.expit(g - z * se)), float(special.expit(g + z * se))


def _nll(beta, X, y):
    eta = X @ beta
    # log(1 + e^eta) - y eta, stably
    return float(np.sum(np.logaddexp(0.0, eta) - y * eta))


def _grad(beta, X, y):
    return X.T @ (special.expit(X @ beta) - y)


def _nll3(theta, x, y):
    """Negative log-likelihood of ``expit(g) expit(b0 + b1 x)``, theta = (b0, b1, g)."""
    logp = special.log_expit(theta[2]) + special.log_expit(theta[0] + theta[1] * x)
    log1mp = np.log1p(-np.minimum(np.exp(logp), 1 - 1e-16))
    return float(-np.sum(y * logp + (1 - y) * log1mp))


def _grad3(theta, x, y):
    s_ = special.expit(theta[0] + theta[1] * x)
    c = special.expit(theta[2])
    p = np.clip(c * s_, 1e-300, 1 - 1e-16)
    w = (p - y) / (p * (1 - p))
    ds = c * s_ * (1 - s_)
    return np.array([np.sum(w * ds), np.sum(w * ds * x), np.sum(w * s_ * c * (1 - c))])


def _hessian(grad, theta, args, h=1e-5):
    """Central differences of the analytic gradient, symmetrised."""
    k = theta.size
    H = np.empty((k, k))
    for i in range(k):
        e = np.zeros(k)
        e[i] = h * max(1.0, abs(theta[i]))
        H[:, i] = (grad(theta + e, *args) - grad(theta - e, *args)) / (2 * e[i])
    return 0.5 * (H + H.T)


def fit_logistic(m, y, ceiling: bool = True, level: float = 0.05) -> LogisticFit:
    """Maximum-likelihood fit of ``P(y | m) = c expit(b0 + b1 log m)``.

    Parameters
    ----------
    m : array_like
        Margins (> 0).
    y : array_like of bool
        Outcomes.
    ceiling : bool
        Also fit a free ceiling ``c < 1`` and keep it when the likelihood-ratio test prefers
        it at ``level``.
    level : float
        Level of that test.

    Returns
    -------
    LogisticFit
        ``status`` ``ok`` with its covariance; ``constant`` or ``separated`` (no finite
        estimate; NaN coefficients) otherwise.
    """
    x = np.log(np.asarray(m, dtype=float))
    y = np.asarray(y, dtype=float)
    nan = np.full((2, 2), math.nan)
    if y.size == 0 or np.all(y == y[0]):
        return LogisticFit(math.nan, math.nan, nan, "constant", int(y.size))
    if x[y == 0].max() < x[y == 1].min() or x[y == 1].max() < x[y == 0].min():
        return LogisticFit(math.nan, math.nan, nan, "separated", int(y.size))
    X = np.column_stack([np.ones_like(x), x])
    p0 = y.mean()
    start = np.array([math.log(p0 / (1 - p0)), 0.0])
    res = optimize.minimize(_nll, start, args=(X, y), jac=_grad, method="BFGS",
                            options={"gtol": 1e-9, "maxiter": 500})
    beta = res.x
    p = special.expit(X @ beta)
    info = X.T @ (X * (p * (1 - p))[:, None])
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return LogisticFit(float(beta[0]), float(beta[1]), nan, "singular", int(y.size))
    plain = LogisticFit(float(beta[0]), float(beta[1]), cov, "ok", int(y.size))
    if not ceiling:
        return plain
    hi = max(y.mean(), 1e-3)
    starts = [np.array([beta[0] + 2.0, beta[1], special.logit(min(hi + 0.5 * (1 - hi),
                                                                   0.999))]),
              np.array([beta[0], beta[1], 6.0])]
    best = min((optimize.minimize(_nll3, s0, args=(x, y), jac=_grad3, method="BFGS",
                                  options={"gtol": 1e-8, "maxiter": 1000}) for s0 in starts),
               key=lambda r: r.fun)
    lr = 2.0 * (res.fun - best.fun)
    if not np.all(np.isfinite(best.x)) or lr <= stats.chi2.ppf(1 - level, 1):
        return plain
    try:
        cov3 = np.linalg.inv(_hessian(_grad3, best.x, (x, y)))
    except np.linalg.LinAlgError:
        return plain
    if not np.all(np.isfinite(cov3)) or np.any(np.diag(cov3) < 0):
        return plain
    return LogisticFit(float(best.x[0]), float(best.x[1]), cov3, "ok", int(y.size),
                       c=float(special.expit(best.x[2])), ceiling_fitted=True)


def margin_at(fit: LogisticFit, p: float, confidence: float = 0.95) -> tuple[float, float,
                                                                            float]:
    """The margin at which the fitted curve equals ``p`` and its delta-method interval:
    ``log m_p = (logit(p / c) - b0) / b1``, ``Var = g' C g`` with ``g = (-1/b1, -log m_p /
    b1)`` and, with a fitted ceiling, ``-(1 - c) / ((1 - p / c) b1)`` for its logit. NaN when
    the fit has none (not ``ok``, ``b1 <= 0``: not increasing, or its ceiling ``c <= p``)."""
    if fit.status != "ok" or not fit.b1 > 0 or not fit.c > p:
        return math.nan, math.nan, math.nan
    q = p / fit.c
    lm = (special.logit(q) - fit.b0) / fit.b1
    g = [-1.0 / fit.b1, -lm / fit.b1]
    if fit.ceiling_fitted:
        g.append(-(1 - fit.c) / ((1 - q) * fit.b1))
    g = np.array(g)
    se = math.sqrt(max(float(g @ fit.cov @ g), 0.0))
    z = stats.norm.ppf(0.5 + confidence / 2)
    return math.exp(lm), math.exp(lm - z * se), math.exp(lm + z * se)


def bin_edges(low: float, high: float, bins: int) -> np.ndarray:
    """Equal-width bin edges of the margin axis from ``low`` to ``high``."""
    return np.linspace(float(low), float(high), int(bins) + 1)


def binned(m, y, edges, confidence: float = 0.95, method: str = "wilson") -> list[dict]:
    """Per bin of ``edges`` (the last bin closed), the number of points, how many hold, the
    fraction and its binomial interval (:func:`stppc.analysis.robustness.proportion_ci`), at
    the mean margin of the bin's points (the bin's middle when it is empty)."""
    m = np.asarray(m, dtype=float)
    y = np.asarray(y, dtype=bool)
    idx = np.clip(np.searchsorted(edges, m, side="right") - 1, 0, len(edges) - 2)
    out = []
    for b in range(len(edges) - 1):
        sel = idx == b
        n, k = int(sel.sum()), int(y[sel].sum())
        f, lo, hi = proportion_ci(k, n, confidence, method)
        out.append({"margin": float(m[sel].mean()) if n else 0.5 * (edges[b] + edges[b + 1]),
                    "margin_low": float(edges[b]), "margin_high": float(edges[b + 1]),
                    "n": n, "holds": k, "fraction": f, "ci_low": lo, "ci_high": hi})
    return out


def fitted_curve(fit: LogisticFit, grid, confidence: float = 0.95) -> list[dict]:
    """The fitted probability on ``grid`` with its pointwise interval (delta method on the
    linear predictor, mapped through expit; with a fitted ceiling on the probability itself,
    clipped to [0, 1]); NaN when the fit is not ``ok``."""
    z = stats.norm.ppf(0.5 + confidence / 2)
    out = []
    for m in np.asarray(grid, dtype=float):
        if fit.status == "ok" and fit.ceiling_fitted:  # delta method on p itself
            x = math.log(m)
            s_ = float(special.expit(fit.b0 + fit.b1 * x))
            grad = np.array([fit.c * s_ * (1 - s_), fit.c * s_ * (1 - s_) * x,
                             s_ * fit.c * (1 - fit.c)])
            se = math.sqrt(max(float(grad @ fit.cov @ grad), 0.0))
            p = fit.c * s_
            lo, hi = max(p - z * se, 0.0), min(p + z * se, 1.0)
        elif fit.status == "ok":
            x = np.array([1.0, math.log(m)])
            eta = fit.b0 + fit.b1 * x[1]
            se = math.sqrt(max(float(x @ fit.cov @ x), 0.0))
            p, lo, hi = (float(special.expit(v)) for v in (eta, eta - z * se, eta + z * se))
        else:
            p = lo = hi = math.nan
        out.append({"margin": float(m), "margin_low": float(m), "margin_high": float(m),
                    "n": fit.n, "holds": 0, "fraction": p, "ci_low": lo, "ci_high": hi})
    return out


def target_margin(m, y, target: float, low: float, high: float,
                  confidence: float = 0.95) -> dict:
    """The margin at which the outcome ``y`` reaches probability ``target``.

    Returns
    -------
    dict
        ``status``: ``reached`` (the fitted curve crosses ``target`` inside ``[low, high]``:
        ``margin`` and its interval), ``below range`` (the curve is above ``target`` at
        ``low`` already; every outcome true counts so), ``not reached in range`` (the curve
        stays below ``target`` up to ``high``, levels off at or below it, or does not
        increase; every outcome false),
        or ``separated`` (a margin splits the outcomes completely: ``ci_low``/``ci_high`` are
        the largest failing and the smallest holding margin, between which it lies); the
        fit's ``b0``, ``b1`` and its ceiling (1 unless fitted) with the ceiling's interval.
    """
    m = np.asarray(m, dtype=float)
    y = np.asarray(y, dtype=bool)
    fit = fit_logistic(m, y)
    c_lo, c_hi = fit.ceiling_ci(confidence)
    out = {"b0": fit.b0, "b1": fit.b1, "ceiling": fit.c if fit.status == "ok" else math.nan,
           "ceiling_low": c_lo, "ceiling_high": c_hi, "margin": math.nan,
           "ci_low": math.nan, "ci_high": math.nan}
    if fit.status == "constant":
        out["status"] = "below range" if y.size and y[0] else "not reached in range"
    elif fit.status == "separated":
        lo, hi = float(m[~y].max()), float(m[y].min())
        if hi > lo:
            out.update(status="separated", margin=0.5 * (lo + hi), ci_low=lo, ci_high=hi)
        else:
            out["status"] = "not reached in range"
    elif fit.status != "ok" or not fit.b1 > 0:
        out["status"] = "not reached in range"
    else:
        mp, lo, hi = margin_at(fit, target, confidence)
        if not math.isfinite(mp):  # the ceiling is at or below the target
            out["status"] = "not reached in range"
        elif mp < low:  # an extrapolation below the sampled margins: no value given
            out["status"] = "below range"
        elif mp > high:
            out["status"] = "not reached in range"
        else:
            out.update(status="reached", margin=mp, ci_low=lo, ci_high=hi)
    return out
