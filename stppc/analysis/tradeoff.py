"""STPPC's own trade-off: the relaxation rates of the auxiliary system (eq. 9) against
completion, steady-state accuracy and bound width.

Eq. (9) is ``L_j' = -b_{j,l} L_j + L_{j+1}``, ``U_j' = -b_{j,u} U_j + U_{j+1}`` (j = 1..n), its
top ``L_{n+1}, U_{n+1} = (3/2 +- 1/2 sign(v - u)) |v - u|`` with fixed coefficients: the only
design parameters of the auxiliary system are the rates ``b_{j,l}, b_{j,u}`` (``controller.b_l``,
``controller.b_u``). There is no separate compensator gain (``r_j`` belongs to the adaptive laws,
and is one of the robustness stage's sampled unknowns). A *tuning* sets ``b_{j,l} = b_l`` and
``b_{j,u} = b_u`` for every order j (tied over j); the grid is the product of
``tradeoff.b_l`` and ``tradeoff.b_u``, and always holds the stage config's own values (the
paper's ``b = 0.5``), flagged ``paper``.

Every tuning runs at the robustness stage's design points: the same config node
(``robustness.parameters``, ``samples``, ``seed``), the same sampling
(:func:`stppc.analysis.robustness.design`, :func:`stppc.analysis.robustness.make_point`), so a
row's ``sample`` is the ``sample`` of ``robustness_design_points.parquet`` (a scrambled Sobol
design of 2^m points is the first 2^m points of any larger one with the same seed), and at the
default point (``sample = -1``, the paper scenario). The other benchmark designs (the baseline
stand-in, lcppc, awbs and its reading, funnel) do not use the auxiliary system; they run once
per point, to tell the points where every design completes (with STPPC at the paper tuning),
the set on which the robustness stage compares the designs' accuracy.

Per tuning (:func:`summarise`), over the Sobol points: (a) completion, the fraction of points
run to t_end, with a binomial interval; (b) the median RMS tracking error after T_b of the
worst follower (``rms``, as :func:`stppc.analysis.robustness.design_outcome`) over the points the
tuning completed, and over the points where every design completed; (c) the median of the
worst follower's ``max_bound_halfwidth_after_T_a`` over the completed points. Medians carry a
distribution-free interval (order statistics, :func:`scipy.stats.quantile_test`). The Pareto
front (:func:`pareto`) maximises (a) and minimises (b, completed points) and (c).

Nothing here reads or writes files: :func:`stppc.stages.tradeoff.tradeoff_stage` commits the
tables.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from ..config.scenario import build_problem, stack
from ..engine.progress import bar
from ..engine.simulate import run_rk4
from ..errors import ConfigError
from . import metrics
from .comparison import with_keys
from .robustness import (
    CI_METHODS,
    DEFAULT,
    SOBOL,
    RobustnessConfig,
    check_keys,
    design,
    design_outcome,
    make_point,
    parameters,
    proportion_ci,
    unit_values,
)
from .robustness import settings_of as robustness_settings_of

__all__ = [
    "DEFAULT_GRID",
    "FILES",
    "RUN_COLUMNS",
    "STPPC",
    "SUMMARY_COLUMNS",
    "Tradeoff",
    "TradeoffConfig",
    "TradeoffSettings",
    "common_points",
    "compute",
    "median_ci",
    "pareto",
    "points",
    "settings_of",
    "simulate",
    "summarise",
    "tunings",
]

#: Label of the swept design in ``tradeoff_runs.parquet``.
STPPC = "stppc"
#: The full grid of either rate (1/s): the 1-2-5 series from 0.1 to 20 (log-spaced, 8 values,
#: the paper's 0.5 among them).
DEFAULT_GRID = [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0]
#: The tables of the stage.
FILES = ("tradeoff_runs.parquet", "tradeoff.parquet")
#: Columns of ``tradeoff_runs.parquet`` (one row per tuning and point; tuning -1: the other
#: benchmark designs, which do not depend on the tuning).
RUN_COLUMNS = ("tuning", "controller", "b_l", "b_u", "paper", "sample", "design", "status",
               "completes", "inside_bounds", "converged", "rms", "rms_zeta", "halfwidth",
               "every_design_completes")
#: Columns of ``tradeoff.parquet`` (one row per tuning).
SUMMARY_COLUMNS = (
    "tuning", "b_l", "b_u", "paper", "n", "completed", "completion", "completion_ci_low",
    "completion_ci_high", "rms_n", "rms_median", "rms_ci_low", "rms_ci_high", "rms_common_n",
    "rms_common_median", "rms_common_ci_low", "rms_common_ci_high", "halfwidth_n",
    "halfwidth_median", "halfwidth_ci_low", "halfwidth_ci_high", "scenario_status",
    "scenario_rms", "scenario_halfwidth", "pareto", "confidence", "ci_method")


# ----------------------------------------------------------------------------- config
@dataclass
class TradeoffSettings:
    """The ``tradeoff`` node (``conf/tradeoff.yaml`` documents every field)."""

    b_l: list = field(default_factory=lambda: list(DEFAULT_GRID))
    b_u: list = field(default_factory=lambda: list(DEFAULT_GRID))
    #: closed-loop runs per kernel call (memory: the sampled trajectories of one call)
    batch_runs: int = 256


@dataclass
class TradeoffConfig(RobustnessConfig):
    """Schema of the tradeoff stage: the robustness stage's config (scenario, baseline, the
    design points' node ``robustness``) and the sweep's ``tradeoff`` node."""

    tradeoff: TradeoffSettings = field(default_factory=TradeoffSettings)


def _grid(values, key: str) -> list[float]:
    if not isinstance(values, (list, tuple)) or not values:
        raise ConfigError(key, values, "must be a non-empty list of rates > 0")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v <= 0:
            raise ConfigError(key, values, f"{v!r} is not a finite rate > 0")
        out.append(float(v))
    if len(set(out)) != len(out):
        raise ConfigError(key, values, "holds a value twice")
    return out


def settings_of(cfg: dict) -> TradeoffSettings:
    """The validated ``tradeoff`` settings of a stage config (and the robustness node the
    points come from); :class:`~stppc.errors.ConfigError` naming the key otherwise."""
    t = dict(cfg.get("tradeoff") or {})
    s = TradeoffSettings(**t)
    s.b_l, s.b_u = _grid(s.b_l, "tradeoff.b_l"), _grid(s.b_u, "tradeoff.b_u")
    if isinstance(s.batch_runs, bool) or not isinstance(s.batch_runs, int) or s.batch_runs < 1:
        raise ConfigError("tradeoff.batch_runs", s.batch_runs, "must be an integer >= 1")
    rs = robustness_settings_of(cfg)
    check_keys(cfg, parameters(rs.parameters))
    design(parameters(rs.parameters), rs.samples, rs.seed)  # samples: a power of two
    for side in ("b_l", "b_u"):
        paper = cfg["controller"][side]
        if len(set(map(float, paper))) != 1:
            raise ConfigError(f"controller.{side}", paper, "the sweep ties the rate over the "
                              "orders j; the reference tuning must be equal over j")
    return s


def tunings(cfg: dict, s: TradeoffSettings) -> pd.DataFrame:
    """The swept tunings: ``tuning, b_l, b_u, paper``, the grid ``b_l x b_u`` plus the
    config's own tuning (``controller.b_l``, ``controller.b_u``, the paper's) when it is not
    on the grid; ``paper`` marks it."""
    ref = (float(cfg["controller"]["b_l"][0]), float(cfg["controller"]["b_u"][0]))
    pairs = [(bl, bu) for bl in s.b_l for bu in s.b_u]
    if ref not in pairs:
        pairs.append(ref)
    return pd.DataFrame({"tuning": np.arange(len(pairs), dtype=np.int64),
                         "b_l": [p[0] for p in pairs], "b_u": [p[1] for p in pairs],
                         "paper": [p == ref for p in pairs]})


def points(cfg: dict) -> list:
    """The robustness stage's points (:class:`stppc.analysis.robustness.Point`): the default
    point (the paper scenario, ``sample = -1``) and the Sobol points, built as that stage
    builds them."""
    rs = robustness_settings_of(cfg)
    base = {k: copy.deepcopy(v) for k, v in cfg.items() if k != "tradeoff"}
    params = parameters(rs.parameters)
    pm = rs.point_mass_inertia
    units = design(params, rs.samples, rs.seed)
    out = [make_point(base, params, -1, DEFAULT, None, rs.sample_dt, pm)]
    out += [make_point(base, params, i, SOBOL, unit_values(params, u), rs.sample_dt, pm)
            for i, u in enumerate(units)]
    return out


def _tuned(sim: dict, b_l: float, b_u: float) -> dict:
    n = len(sim["controller"]["b_l"])
    return with_keys(sim, {"controller.b_l": [float(b_l)] * n,
                           "controller.b_u": [float(b_u)] * n})


# ----------------------------------------------------------------------------- runs
def _outcome(result, cfg: dict, run: str) -> dict:
    """Outcomes of one run (:func:`stppc.analysis.robustness.design_outcome`), the worst
    follower's bound half-width after T_a and RMS of zeta after T_b."""
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged run: its values overflow
        view = metrics.View.of(result, cfg, run)
    out = design_outcome(view, cfg["controller"])
    out["halfwidth"] = view.worst("max_bound_halfwidth_after_T_a")
    out["rms_zeta"] = math.nan
    if out["completes"]:
        after = result.t >= float(cfg["controller"]["T_b"])
        z = result.channel("zeta")[after]
        if z.size:
            out["rms_zeta"] = float(np.max(np.sqrt(np.mean(z ** 2, axis=0))))
    return out


def _jobs(pts: list, tune: pd.DataFrame) -> list[tuple]:
    """(point, tuning row or None, label, config, problem builder) of every run."""
    jobs = []
    for p in pts:
        for t in tune.itertuples():
            jobs.append((p, t, STPPC, _tuned(p.stppc, t.b_l, t.b_u)))
        for label in ("baseline", *p.designs):
            jobs.append((p, None, label, p.config(label)))
    return jobs


def _problem(p, label: str, cfg: dict):
    """The kernel problem of one run: a tuned STPPC config, or a design run of the point."""
    return build_problem(cfg) if label == STPPC else p.problem(label)


def simulate(pts: list, tune: pd.DataFrame, batch_runs: int = 256, progress=None) -> pd.DataFrame:
    """Run every tuning and every other benchmark design at every point, ``batch_runs`` runs
    per kernel call; the rows of ``tradeoff_runs.parquet``. A run that stops (``singular``,
    ``diverged``) is a recorded outcome."""
    jobs = _jobs(pts, tune)
    problems = [_problem(p, label, c) for p, _, label, c in jobs]  # every config first
    rows = []
    for i in range(0, len(jobs), max(1, int(batch_runs))):
        part = jobs[i:i + batch_runs]
        results = run_rk4(stack(problems[i:i + batch_runs]))
        for (p, t, label, c), res in zip(part, results):
            ctrl = "ptftc" if label == "baseline" else label
            rows.append({"tuning": -1 if t is None else int(t.tuning), "controller": ctrl,
                         "b_l": math.nan if t is None else float(t.b_l),
                         "b_u": math.nan if t is None else float(t.b_u),
                         "paper": False if t is None else bool(t.paper),
                         "sample": int(p.sample), "design": p.design, "status": res.status,
                         **_outcome(res, c, label)})
        if progress is not None:
            progress.update(len(part))
    df = pd.DataFrame(rows)
    df["every_design_completes"] = df["sample"].map(common_points(df))
    return df.reindex(columns=list(RUN_COLUMNS)).astype(
        {"tuning": np.int64, "controller": str, "b_l": np.float64, "b_u": np.float64,
         "paper": bool, "sample": np.int64, "design": str, "status": str, "completes": bool,
         "inside_bounds": bool, "converged": bool, "rms": np.float64, "rms_zeta": np.float64,
         "halfwidth": np.float64, "every_design_completes": bool})


def common_points(runs: pd.DataFrame) -> pd.Series:
    """Per point (``sample``), whether every benchmark design completed there, STPPC at the
    paper tuning: the robustness stage's like-for-like set
    (:func:`stppc.analysis.robustness.design_fractions`)."""
    ref = runs[(runs["tuning"] == -1) | runs["paper"].astype(bool)]
    return ref.groupby("sample")["completes"].all()


# ----------------------------------------------------------------------------- criteria
def median_ci(x, confidence: float = 0.95) -> tuple[float, float, float]:
    """(median, low, high): the sample median and a distribution-free interval for the
    population median from order statistics (:func:`scipy.stats.quantile_test`); NaN for an
    empty sample, and NaN bounds where the sample is too small for the confidence."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    med = float(np.median(x))
    if x.size < 2:
        return med, math.nan, math.nan
    ci = stats.quantile_test(x, q=med, p=0.5).confidence_interval(confidence_level=confidence)
    lo, hi = float(ci.low), float(ci.high)
    return med, (lo if math.isfinite(lo) else math.nan), (hi if math.isfinite(hi) else math.nan)


def pareto(table: pd.DataFrame, maximise=("completion",),
           minimise=("rms_median", "halfwidth_median")) -> pd.Series:
    """Which rows are not dominated: no other row is at least as good in every criterion and
    better in one (``maximise`` larger, ``minimise`` smaller is better; NaN is the worst
    value). Rows with equal criteria do not dominate each other. Returns a boolean Series on
    ``table``'s index."""
    cols = [*maximise, *minimise]
    if not cols:
        raise ValueError("pareto needs at least one criterion")
    v = np.column_stack([-table[c].to_numpy(float) for c in maximise]
                        + [table[c].to_numpy(float) for c in minimise]) \
        if len(table) else np.empty((0, len(cols)))
    v = np.where(np.isnan(v), np.inf, v)  # smaller is better in every column now
    n = v.shape[0]
    keep = np.ones(n, dtype=bool)
    for i in range(n):
        no_worse = np.all(v <= v[i], axis=1)
        better = np.any(v < v[i], axis=1)
        keep[i] = not np.any(no_worse & better)
    return pd.Series(keep, index=table.index, name="pareto")


def summarise(runs: pd.DataFrame, tune: pd.DataFrame, confidence: float = 0.95,
              method: str = "wilson") -> pd.DataFrame:
    """``tradeoff.parquet``: per tuning the three criteria over the Sobol points, with their
    intervals, the paper scenario's outcome (``scenario_*``, the default point), the Pareto
    flag and the paper flag."""
    common = {s for s, ok in common_points(runs).items() if ok}
    rows = []
    for t in tune.itertuples():
        r = runs[(runs["tuning"] == t.tuning) & (runs["controller"] == STPPC)]
        sob, dflt = r[r["design"] == SOBOL], r[r["design"] == DEFAULT]
        n, k = len(sob), int(sob["completes"].sum())
        f, lo, hi = proportion_ci(k, n, confidence, method)
        done = sob[sob["completes"]]
        rms = median_ci(done["rms"], confidence)
        rmsc = done.loc[done["sample"].isin(common), "rms"]
        rmsc_ci = median_ci(rmsc, confidence)
        hw = median_ci(done["halfwidth"], confidence)
        sc = dflt.iloc[0] if len(dflt) else None
        rows.append({
            "tuning": int(t.tuning), "b_l": float(t.b_l), "b_u": float(t.b_u),
            "paper": bool(t.paper), "n": n, "completed": k, "completion": f,
            "completion_ci_low": lo, "completion_ci_high": hi,
            "rms_n": int(np.isfinite(done["rms"]).sum()), "rms_median": rms[0],
            "rms_ci_low": rms[1], "rms_ci_high": rms[2],
            "rms_common_n": int(np.isfinite(rmsc).sum()), "rms_common_median": rmsc_ci[0],
            "rms_common_ci_low": rmsc_ci[1], "rms_common_ci_high": rmsc_ci[2],
            "halfwidth_n": int(np.isfinite(done["halfwidth"]).sum()),
            "halfwidth_median": hw[0], "halfwidth_ci_low": hw[1], "halfwidth_ci_high": hw[2],
            "scenario_status": None if sc is None else str(sc["status"]),
            "scenario_rms": math.nan if sc is None else float(sc["rms"]),
            "scenario_halfwidth": math.nan if sc is None else float(sc["halfwidth"]),
            "pareto": False, "confidence": float(confidence), "ci_method": method})
    df = pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))
    df["pareto"] = pareto(df).to_numpy(bool)
    return df.astype({"tuning": np.int64, "n": np.int64, "completed": np.int64,
                      "rms_n": np.int64, "rms_common_n": np.int64, "halfwidth_n": np.int64,
                      "paper": bool, "pareto": bool})


# ----------------------------------------------------------------------------- the study
@dataclass
class Tradeoff:
    """The tradeoff stage's tables and timings."""

    runs: pd.DataFrame
    summary: pd.DataFrame
    timings: dict


def compute(cfg: dict) -> Tradeoff:
    """The whole sweep, no file I/O: validate, build every config, simulate, summarise."""
    s = settings_of(cfg)
    rs = robustness_settings_of(cfg)
    if rs.ci_method not in CI_METHODS:
        raise ConfigError("robustness.ci_method", rs.ci_method,
                          f"choose one of {list(CI_METHODS)}")
    t0 = time.perf_counter()
    tune = tunings(cfg, s)
    pts = points(cfg)
    n_runs = len(pts) * (len(tune) + 1 + len(pts[0].designs))
    timings = {"build_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    with bar(total=n_runs, desc="tradeoff", unit="run") as b:
        runs = simulate(pts, tune, s.batch_runs, progress=b)
    timings["sweep_s"] = time.perf_counter() - t0
    summary = summarise(runs, tune, rs.confidence, rs.ci_method)
    return Tradeoff(runs, summary, timings)
