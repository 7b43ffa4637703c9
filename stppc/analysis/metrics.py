"""Figure metrics of one closed-loop run, as a tidy table.

Every metric is a number computed from the sampled trajectories of a
:class:`~stppc.engine.simulate.Result` (nothing is read from files). The table has the columns
``run, controller, variant, agent, metric, value, unit``; ``agent = 0`` holds run-level metrics,
``agent = 1..N`` the per-follower ones.

Windows and conventions (``T_a``, ``T_b``, ``F_inf`` are the controller's):

* "inside the bounds" means ``lower < zeta < upper`` with ``lower = -P_l``, ``upper = P_u``
  (eq. 8) on the error ``zeta`` itself, not on ``eta = T zeta``;
* "after T_b" is ``t >= T_b`` up to the last sample (a run that stopped at the barrier is
  measured up to its last good sample; a window with no sample gives NaN);
* a time that never comes (never inside the bounds, never settled) is ``+inf``, so that the
  worst agent is the largest value;
* a saturation episode is a maximal run of samples with ``v`` outside ``[u_min, u_max]``
  (the engine's ``saturated`` channel); episodes that start before ``T_a`` are the start-up
  (``|v(0)|`` is in the thousands with the paper's gains) and are summarised by
  ``sat_startup_end``; the later ones are numbered ``k = 1, 2, ...`` in time order;
* the observer is judged after ``T_a`` (17 to 28 observer time constants ``1/k_d``);
* boundedness over a finite horizon is read as "no growth": the growth ratio of a signal is
  ``sup |x|`` over the second half of the run divided by ``sup |x|`` over the first half.

Metric names, units and meanings: :data:`stppc.viz.glossary.METRICS` (a table a
reader of the report and of ``runs list`` sees too; ``tests/test_metrics.py`` checks that
every metric computed here has its entry).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:  # annotations only: readers of tables (the report's kernel) need no numba
    from ..engine.simulate import Result

__all__ = [
    "COLUMNS",
    "EPISODE_METRICS",
    "EPISODE_TAIL_S",
    "SIGNAL_BLOCKS",
    "SIGNAL_CHANNELS",
    "SMALLER_IS_WORSE",
    "STATUS_CODES",
    "View",
    "compute",
    "episodes",
    "first_time_staying",
    "growth_ratio",
    "growth_ratios",
    "units",
    "worst_over_agents",
]

COLUMNS = ["run", "controller", "variant", "agent", "metric", "value", "unit"]
STATUS_CODES = {"ok": 0, "singular": 1, "diverged": 2}
#: Window after the end of a saturation episode over which its effect on zeta is measured.
EPISODE_TAIL_S = 1.0
#: Channels whose boundedness is judged by ``growth_ratio_signals`` (per order j: x, d_hat,
#: L, U, theta, Q, alpha).
SIGNAL_CHANNELS = ("zeta", "eta", "s", "v", "u")
SIGNAL_BLOCKS = ("x", "d_hat", "L", "U", "theta", "Q", "alpha")

_PENDULUM_UNITS = {"y": "rad", "u": "N m", "x_1": "rad", "x_2": "rad/s", "d_1": "rad/s",
                   "d_2": "rad/s^2"}


def units(plant_kind: str, order: int) -> dict:
    """Unit strings of the output ``y``, input ``u``, states ``x_j`` and disturbances ``d_j``
    (the pendulum's physical units; ``""`` for the dimensionless chain)."""
    base = _PENDULUM_UNITS if plant_kind == "pendulum" else {}
    out = {"y": base.get("y", ""), "u": base.get("u", "")}
    for j in range(1, order + 1):
        out[f"x_{j}"] = base.get(f"x_{j}", "")
        out[f"d_{j}"] = base.get(f"d_{j}", "")
    return out


def episodes(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True in a 1-D boolean array, as (first, last) sample indices."""
    m = np.asarray(mask, dtype=np.int8)
    d = np.diff(np.concatenate(([0], m, [0])))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist()))


def first_time_staying(t: np.ndarray, ok: np.ndarray) -> float:
    """First sample time from which ``ok`` holds to the last sample; ``inf`` if it does not
    hold at the last sample (or there is no sample)."""
    if ok.size == 0 or not ok[-1]:
        return math.inf
    bad = np.flatnonzero(~ok)
    return float(t[0]) if bad.size == 0 else float(t[bad[-1] + 1])


def growth_ratio(t: np.ndarray, x: np.ndarray) -> float:
    """``sup |x|`` over the second half of ``[t_0, t_last]`` over ``sup |x|`` over the first
    half (``x`` of shape (samples, ...)); 1 for a signal that is zero throughout, ``inf`` for
    a non-finite one."""
    if t.size < 2:
        return math.nan
    x = np.abs(np.asarray(x, dtype=float)).reshape(len(x), -1)
    # one column, the largest |x| of each sample (NaN where any is): the sups over all of x
    return float(growth_ratios(t, x.max(axis=1, keepdims=True))[0])


def growth_ratios(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """:func:`growth_ratio` of each column of ``x`` (samples, K) at once."""
    x = np.asarray(x, dtype=float)
    if t.size < 2:
        return np.full(x.shape[1], math.nan)
    half = t <= 0.5 * (t[0] + t[-1])
    ax = np.abs(x)
    first = ax[half].max(axis=0) if half.any() else np.zeros(x.shape[1])
    second = ax[~half].max(axis=0) if (~half).any() else np.zeros(x.shape[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(first == 0.0, np.where(second == 0.0, 1.0, math.inf), second / first)
    return np.where(np.all(np.isfinite(x), axis=0), out, math.inf)


def _max(x) -> float:
    return float(np.max(x)) if x.size else math.nan


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def _utilisation(zeta, lower, upper):
    """How much of the bound on its side the error uses: zeta/P_u or -zeta/P_l."""
    return np.where(zeta >= 0.0, zeta / upper, zeta / lower)


class _Rows:
    def __init__(self, run, controller, variant):
        self.key = (run, controller, variant)
        self.rows = []

    def add(self, agent, metric, value, unit=""):
        v = math.nan if value is None else float(value)
        self.rows.append((*self.key, int(agent), metric, v, unit))

    def frame(self) -> pd.DataFrame:
        df = pd.DataFrame(self.rows, columns=COLUMNS)
        df["agent"] = df["agent"].astype(np.int32)
        return df


def compute(result: Result, cfg: dict, run: str, variant: str = "paper",
            controller: str | None = None) -> pd.DataFrame:
    """All metrics of one run.

    Parameters
    ----------
    result : Result
        The simulated run (possibly stopped at the barrier).
    cfg : dict
        Its resolved configuration (controller times and bounds, limits, plant kind).
    run, variant : str
        Labels written into the table.
    controller : str, optional
        Default ``cfg["controller"]["name"]``.

    Returns
    -------
    DataFrame
        Tidy metrics, columns :data:`COLUMNS`.
    """
    return _rows(result, cfg, run, variant, controller).frame()


def _rows(result: Result, cfg: dict, run: str, variant: str = "paper",
          controller: str | None = None) -> _Rows:
    """The rows of :func:`compute`, before they become a table."""
    ctl = cfg["controller"]
    controller = controller or ctl["name"]
    t_a, t_b, f_inf = float(ctl["T_a"]), float(ctl["T_b"]), float(ctl["F_inf"])
    n = result.order
    un = units(cfg["plant"].get("kind", ""), n)
    yu, uu = un["y"], un["u"]
    t = result.t
    dt_s = float(cfg["solver"]["sample_dt"])
    t_end = float(cfg["solver"]["t_end"])
    rows = _Rows(run, controller, variant)

    singular = result.status == "singular"
    rows.add(0, "status_code", STATUS_CODES.get(result.status, math.nan), "code")
    rows.add(0, "event_time", math.nan if result.event_time is None else result.event_time,
             "s")
    rows.add(0, "singularity_time", result.event_time if singular else math.nan, "s")
    rows.add(0, "singularity_agent", result.event_agent if singular else math.nan, "index")
    rows.add(0, "t_last", t[-1] if t.size else math.nan, "s")
    rows.add(0, "completed", float(result.status == "ok" and t.size > 0
                                   and t[-1] >= t_end - 0.5 * dt_s), "1")
    if t.size == 0:
        return rows

    ch = result.channel
    zeta, lower, upper = ch("zeta"), ch("lower"), ch("upper")
    y, y0 = ch("y"), ch("y_leader")
    v, u, sat = ch("v"), ch("u"), ch("saturated") > 0.5
    after_a, after_b = t >= t_a, t >= t_b
    signals = np.stack([ch(c) for c in SIGNAL_CHANNELS]
                       + [ch(f"{b}_{j}") for b in SIGNAL_BLOCKS for j in range(1, n + 1)],
                       axis=-1)  # (samples, N, K)
    aux = np.stack([ch(f"{b}_{j}") for b in ("L", "U") for j in range(1, n + 1)], axis=-1)

    for i in range(result.obs.shape[1]):
        a = i + 1
        z, lo, up = zeta[:, i], lower[:, i], upper[:, i]
        inside = (z > lo) & (z < up)
        util = _utilisation(z, lo, up)
        rows.add(a, "zeta0_utilisation", util[0], "1")
        rows.add(a, "t_enter_bounds", first_time_staying(t, inside), "s")
        viol = episodes(~inside & after_a)
        rows.add(a, "bound_violations", len(viol), "count")
        rows.add(a, "first_violation_time", t[viol[0][0]] if viol else math.nan, "s")
        rows.add(a, "bound_utilisation_max", _max(util[after_a]), "1")
        # how wide the bounds the error is kept inside became (a widening bound bounds less)
        rows.add(a, "max_bound_halfwidth_after_T_a", _max(0.5 * (up - lo)[after_a]), yu)
        az = np.abs(z)
        rows.add(a, "settling_time", first_time_staying(t, az <= f_inf), "s")
        rows.add(a, "abs_zeta_at_T_b", az[after_b][0] if after_b.any() else math.nan, yu)
        rows.add(a, "max_abs_zeta_after_T_b", _max(az[after_b]), yu)
        rows.add(a, "frac_within_F_inf_after_T_b",
                 np.mean(az[after_b] <= f_inf) if after_b.any() else math.nan, "1")
        err = (y[:, i] - y0[:, i])[after_b]
        rows.add(a, "rms_tracking_error_after_T_b", _rms(err), yu)
        rows.add(a, "max_tracking_error_after_T_b", _max(np.abs(err)), yu)

        # saturation episodes
        eps = episodes(sat[:, i])
        rows.add(a, "sat_episodes", len(eps), "count")
        startup = [e for e in eps if t[e[0]] < t_a]
        later = [e for e in eps if t[e[0]] >= t_a]
        rows.add(a, "sat_episodes_after_T_a", len(later), "count")
        rows.add(a, "sat_startup_end", t[startup[-1][1]] if startup else math.nan, "s")
        rows.add(a, "sat_fraction", np.mean(sat[:, i]), "1")
        rows.add(a, "sat_time", np.count_nonzero(sat[:, i]) * dt_s, "s")
        half_width = 0.5 * (up - lo)
        for k, (s0, s1) in enumerate(later, 1):
            win = (t >= t[s0]) & (t <= t[s1] + EPISODE_TAIL_S)
            rows.add(a, f"sat_start_{k}", t[s0], "s")
            rows.add(a, f"sat_end_{k}", t[s1], "s")
            rows.add(a, f"sat_zeta_start_{k}", az[s0], yu)
            rows.add(a, f"sat_zeta_peak_{k}", _max(az[win]), yu)
            rows.add(a, f"sat_widening_{k}", _max(half_width[win]) - half_width[s0], yu)
            rows.add(a, f"sat_utilisation_{k}", _max(util[win]), "1")

        # input
        rows.add(a, "peak_abs_v", _max(np.abs(v[:, i])), uu)
        rows.add(a, "peak_abs_u", _max(np.abs(u[:, i])), uu)
        rows.add(a, "peak_abs_v_after_T_a", _max(np.abs(v[after_a, i])), uu)
        energy = float(np.trapezoid(u[:, i] ** 2, t)) if t.size > 1 else 0.0
        rows.add(a, "control_energy", energy, f"({uu})^2 s" if uu else "s")

        # observer, after T_a
        for j in range(1, n + 1):
            dh, dtrue = ch(f"d_hat_{j}")[after_a, i], ch(f"d_true_{j}")[after_a, i]
            e = dh - dtrue
            rmse, scale = _rms(e), _rms(dtrue)
            rows.add(a, f"obs_rmse_{j}", rmse, un[f"d_{j}"])
            rows.add(a, f"obs_max_error_{j}", _max(np.abs(e)), un[f"d_{j}"])
            rows.add(a, f"obs_nrmse_{j}", rmse / scale if scale > 0 else math.nan, "1")

        # auxiliary states and adaptive parameters
        for j in range(1, n + 1):
            for name, unit in (("L", un[f"x_{j}"]), ("U", un[f"x_{j}"]), ("theta", "1")):
                x = ch(f"{name}_{j}")[:, i]
                rows.add(a, f"peak_abs_{name}_{j}", _max(np.abs(x)), unit)
                rows.add(a, f"final_{name}_{j}", x[-1], unit)

        # boundedness
        rows.add(a, "growth_ratio_aux", growth_ratio(t, aux[:, i]), "1")
        rows.add(a, "growth_ratio_signals", np.max(growth_ratios(t, signals[:, i])), "1")
        rows.add(a, "nonfinite_samples",
                 np.count_nonzero(~np.all(np.isfinite(signals[:, i]), axis=-1)), "count")
    return rows


#: Per-follower metrics for which the smallest value is the worst.
SMALLER_IS_WORSE = ("frac_within_F_inf_after_T_b", "first_violation_time")
#: Per-episode metrics (numbered k = 1, 2, ...), not comparable across runs.
EPISODE_METRICS = ("sat_start_", "sat_end_", "sat_zeta_start_", "sat_zeta_peak_",
                   "sat_widening_", "sat_utilisation_")


def worst_over_agents(table: pd.DataFrame) -> pd.DataFrame:
    """One row per metric of one run: run-level metrics as they are, per-follower metrics
    reduced to the worst follower (largest value, or smallest for :data:`SMALLER_IS_WORSE`;
    NaN followers ignored); per-episode metrics left out.

    Returns
    -------
    DataFrame
        Columns ``metric, value, unit, worst_agent`` (0 for run-level metrics).
    """
    rows = []
    for metric, d in table.groupby("metric", sort=False):
        if metric.startswith(EPISODE_METRICS):
            continue
        unit = d["unit"].iloc[0]
        if (d["agent"] == 0).all():
            rows.append((metric, float(d["value"].iloc[0]), unit, 0))
            continue
        vals = d["value"].to_numpy(dtype=float)
        if np.all(np.isnan(vals)):
            rows.append((metric, math.nan, unit, 0))
            continue
        k = int(np.nanargmin(vals) if metric in SMALLER_IS_WORSE else np.nanargmax(vals))
        rows.append((metric, float(vals[k]), unit, int(d["agent"].iloc[k])))
    return pd.DataFrame(rows, columns=["metric", "value", "unit", "worst_agent"])


class View:
    """Look-up of one run's metrics: ``view("settling_time", agent)`` or
    ``view.agents("settling_time")`` (array over followers 1..N)."""

    def __init__(self, metrics: pd.DataFrame, run: str):
        d = metrics[metrics["run"] == run]
        if d.empty:
            raise KeyError(f"no metrics for run {run!r}")
        self._fill(run, zip(d["agent"], d["metric"], d["value"]))

    @classmethod
    def of(cls, result: Result, cfg: dict, run: str) -> View:
        """The view of :func:`compute`'s metrics of one run, without building the table
        (a sweep looks up a few metrics of thousands of runs): the same values."""
        view = cls.__new__(cls)
        view._fill(run, (r[3:6] for r in _rows(result, cfg, run).rows))
        return view

    def _fill(self, run: str, triples) -> None:
        """Set the look-up from (agent, metric, value) triples."""
        self.run = run
        self._v = {(int(a), m): float(x) for a, m, x in triples}
        self.n_agents = max(a for a, _ in self._v)

    def __call__(self, metric: str, agent: int = 0, default=math.nan) -> float:
        return self._v.get((agent, metric), default)

    def has(self, metric: str, agent: int = 0) -> bool:
        return (agent, metric) in self._v

    def agents(self, metric: str) -> np.ndarray:
        return np.array([self(metric, a) for a in range(1, self.n_agents + 1)])

    def worst(self, metric: str) -> float:
        """The largest value of a per-follower metric over the followers, NaN followers
        ignored; NaN when no follower has a value."""
        v = self.agents(metric)
        return float(np.nanmax(v)) if np.any(np.isfinite(v)) else math.nan

    def status(self) -> str:
        """The run's status name (ok, singular, diverged)."""
        code = self("status_code")
        return next((k for k, c in STATUS_CODES.items() if c == code), "unknown")

    def orders(self, prefix: str) -> list[int]:
        """The orders j = 1, 2, ... for which ``<prefix>_j`` exists (follower 1)."""
        j = 1
        while self.has(f"{prefix}_{j}", 1):
            j += 1
        return list(range(1, j))

    def episodes(self, agent: int) -> list[tuple[float, float]]:
        """(start, end) of the saturation episodes after T_a of one follower."""
        out, k = [], 1
        while self.has(f"sat_start_{k}", agent):
            out.append((self(f"sat_start_{k}", agent), self(f"sat_end_{k}", agent)))
            k += 1
        return out
