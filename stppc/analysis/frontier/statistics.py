"""Probabilities as functions of the margin: binned fractions with Wilson intervals, a fitted
logistic curve, and the margin at which a design reaches a target probability.

Part of :mod:`stppc.analysis.frontier`.

The fit is the binomial GLM ``P(outcome | m) = expit(b0 + b1 log m)`` (``m`` the margin),
fitted by maximum likelihood with :func:`scipy.optimize.minimize` (BFGS on the negative
log-likelihood and its gradient); its covariance is the inverse of the observed information
``X' W X`` at the optimum. The margin at which the curve reaches ``p`` is
``m_p = exp((logit p - b0) / b1)``, its interval the delta method on ``log m_p``.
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
                  "interval", "confidence", "b0", "b1", "n", "holds", "range_low",
                  "range_high", "n_above_1", "holds_above_1", "fraction_above_1",
                  "ci_low_above_1", "ci_high_above_1"]


@dataclass
class LogisticFit:
    """A fitted ``expit(b0 + b1 log m)``: coefficients, covariance and how it ended
    (``ok``; ``constant`` when every outcome is the same, ``separated`` when a margin
    splits the outcomes completely: no finite maximum-likelihood estimate)."""

    b0: float
    b1: float
    cov: np.ndarray
    status: str
    n: int

    def p(self, m) -> np.ndarray:
        """The fitted probability at margins ``m``."""
        return special.expit(self.b0 + self.b1 * np.log(np.asarray(m, dtype=float)))


def _nll(beta, X, y):
    eta = X @ beta
    # log(1 + e^eta) - y eta, stably
    return float(np.sum(np.logaddexp(0.0, eta) - y * eta))


def _grad(beta, X, y):
    return X.T @ (special.expit(X @ beta) - y)


def fit_logistic(m, y) -> LogisticFit:
    """Maximum-likelihood fit of ``P(y | m) = expit(b0 + b1 log m)``.

    Parameters
    ----------
    m : array_like
        Margins (> 0).
    y : array_like of bool
        Outcomes.

    Returns
    -------
    LogisticFit
        ``status`` ``ok`` with the covariance ``inv(X' W X)``; ``constant`` or
        ``separated`` (no finite estimate; NaN coefficients) otherwise.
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
    return LogisticFit(float(beta[0]), float(beta[1]), cov, "ok", int(y.size))


def margin_at(fit: LogisticFit, p: float, confidence: float = 0.95) -> tuple[float, float,
                                                                            float]:
    """The margin at which the fitted curve equals ``p`` and its delta-method interval:
    ``log m_p = (logit p - b0) / b1``, ``Var = g' C g`` with ``g = (-1/b1, -log m_p / b1)``.
    NaN when the fit has none (not ``ok``, or ``b1 <= 0``: not increasing)."""
    if fit.status != "ok" or not fit.b1 > 0:
        return math.nan, math.nan, math.nan
    lm = (special.logit(p) - fit.b0) / fit.b1
    g = np.array([-1.0 / fit.b1, -lm / fit.b1])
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
    linear predictor, mapped through expit); NaN when the fit is not ``ok``."""
    z = stats.norm.ppf(0.5 + confidence / 2)
    out = []
    for m in np.asarray(grid, dtype=float):
        if fit.status == "ok":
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
        stays below ``target`` up to ``high``, or does not increase; every outcome false),
        or ``separated`` (a margin splits the outcomes completely: ``ci_low``/``ci_high`` are
        the largest failing and the smallest holding margin, between which it lies); and the
        fit's ``b0``, ``b1``.
    """
    m = np.asarray(m, dtype=float)
    y = np.asarray(y, dtype=bool)
    fit = fit_logistic(m, y)
    out = {"b0": fit.b0, "b1": fit.b1, "margin": math.nan, "ci_low": math.nan,
           "ci_high": math.nan}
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
        if mp < low:
            out.update(status="below range", margin=mp, ci_low=lo, ci_high=hi)
        elif mp > high:
            out["status"] = "not reached in range"
        else:
            out.update(status="reached", margin=mp, ci_low=lo, ci_high=hi)
    return out
