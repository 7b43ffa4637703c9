"""The demand envelope: the input the leader's trajectory demands of each follower, against
the input limits.

A follower that tracks the leader exactly has ``x_1 = y_0``; the chain of eq. (1) then fixes
every other state and the input: ``x_{j+1} = x_j' - h_j(xbar_j) - d_j(t)`` for j < n and
``u = (x_n' - h_n(xbar_n) - d_n(t)) / g_u``. :func:`demand_series` evaluates that inverse with
the plant functions the compiled engine integrates (:func:`stppc.model.plant.nonlinearity`,
:func:`stppc.model.plant.disturbance`, :func:`stppc.model.leader.leader_signal`), read
from the kernel arrays of a built problem (:class:`stppc.engine.problem.Problem`), so a plant
without a closed-form inverse (``plant=chain3``) needs no second copy of its equations. The
derivatives ``x_j'`` for j >= 2 are taken numerically (second-order central differences,
:func:`numpy.gradient`) on the solver's time grid; ``x_1' = y_0'`` is exact. For the pendulum
without disturbances the result is the closed form ``J y0'' + m g l sin(y0) + tau_f y0'``
(:func:`stppc.model.plant.torque_demand`) to the differencing error.

Where the demand leaves ``[u_min, u_max]`` no controller can keep the follower on the leader:
those are the unavoidable saturation intervals (:func:`exceedance_intervals`). A step or a
pulse disturbance in an order below n demands an impulse there (a jump of ``x_{j+1}``); its
peak grows as ``1/dt`` and says so.

No file I/O: the compare stage writes the tables (:func:`demand_tables`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..engine.layout import (
    A_GU,
    A_UMAX,
    A_UMIN,
    G_KCUB,
    G_KLIN,
    G_KSIN,
    NLEADER,
    S_LEADER,
    S_LKIND,
)
from ..engine.problem import Problem
from ..model.leader import leader_signal
from ..model.plant import disturbance, nonlinearity

__all__ = [
    "DEMAND_COLUMNS",
    "INTERVAL_COLUMNS",
    "SUMMARY_COLUMNS",
    "demand_series",
    "demand_tables",
    "exceedance_intervals",
    "startup_rows",
]

DEMAND_COLUMNS = ["t", "agent", "disturbances", "demand", "u_min", "u_max"]
INTERVAL_COLUMNS = ["agent", "disturbances", "limit", "start", "end", "peak"]
SUMMARY_COLUMNS = ["scope", "run", "agent", "disturbances", "metric", "value", "unit"]


def demand_series(problem: Problem, b: int = 0, disturbances: bool = True,
                  dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The input each follower needs to follow the leader exactly (inverse dynamics of eq. 1).

    Parameters
    ----------
    problem : Problem
        Kernel arrays of a built problem (:func:`stppc.config.scenario.build_problem`).
    b : int
        Batch member.
    disturbances : bool
        Include the configured disturbances d_j(t) (False: the nominal plant).
    dt : float, optional
        Step of the time grid; default the solver's ``dt``.

    Returns
    -------
    t : ndarray, shape (T,)
        The grid ``0, dt, ..., t_end``.
    u : ndarray, shape (N, T)
        The demanded plant input of each follower.
    """
    dt = float(problem.dt if dt is None else dt)
    t = np.arange(round(problem.t_end / dt) + 1) * dt
    gains, agent, scen, dist = (problem.gains[b], problem.agent[b], problem.scen[b],
                                problem.dist[b])
    n_agents, n = gains.shape[0], gains.shape[1]
    kind, lead = scen[S_LKIND], scen[S_LEADER:S_LEADER + NLEADER]
    y0 = np.array([leader_signal(tk, kind, lead, 0) for tk in t])
    y0_dot = np.array([leader_signal(tk, kind, lead, 1) for tk in t])
    u = np.empty((n_agents, t.size))
    done: dict[bytes, int] = {}  # followers with the same plant and disturbances: computed once
    for i in range(n_agents):
        same = (gains[i, :, [G_KSIN, G_KLIN, G_KCUB]].tobytes() + agent[i, A_GU].tobytes()
                + (dist[i].tobytes() if disturbances else b""))
        if same in done:
            u[i] = u[done[same]]
            continue
        done[same] = i
        x = [y0]
        rate = y0_dot  # x_j' along the leader (exact for j = 1)
        for j in range(n):
            k_sin, k_lin, k_cub = gains[i, j, G_KSIN], gains[i, j, G_KLIN], gains[i, j, G_KCUB]
            h = np.array([nonlinearity(a, c, k_sin, k_lin, k_cub) for a, c in zip(y0, x[j])])
            d = (np.array([disturbance(tk, dist[i, j]) for tk in t]) if disturbances
                 else np.zeros_like(t))
            nxt = rate - h - d
            if j < n - 1:
                x.append(nxt)
                rate = np.gradient(nxt, dt, edge_order=2)
            else:
                u[i] = nxt / agent[i, A_GU]
    return t, u


def exceedance_intervals(t: np.ndarray, u: np.ndarray, limit: float,
                         above: bool = True) -> list[tuple[float, float, float]]:
    """The intervals in which ``u`` is beyond ``limit``: ``(start, end, peak)``, start and end
    the first and last grid times beyond it, peak the extreme value inside."""
    beyond = u > limit if above else u < limit
    if not beyond.any():
        return []
    edges = np.flatnonzero(np.diff(np.r_[0, beyond.astype(np.int8), 0]))
    out = []
    for a, z in zip(edges[::2], edges[1::2]):
        seg = u[a:z]
        out.append((float(t[a]), float(t[z - 1]), float(seg.max() if above else seg.min())))
    return out


def demand_tables(problem: Problem, b: int = 0,
                  sample_dt: float | None = None) -> tuple[pd.DataFrame, pd.DataFrame,
                                                           pd.DataFrame]:
    """The demand envelope of batch member ``b``, with and without the disturbances.

    Parameters
    ----------
    problem : Problem
        Kernel arrays of the scenario.
    b : int
        Batch member.
    sample_dt : float, optional
        Spacing of the rows of the series table (default the problem's ``sample_dt``); the
        intervals and peaks come from the full solver grid.

    Returns
    -------
    series : DataFrame
        :data:`DEMAND_COLUMNS`, one row per sample, follower and reading (``disturbances``).
    intervals : DataFrame
        :data:`INTERVAL_COLUMNS`: every interval in which a follower's demand exceeds
        ``u_max`` (``limit = "u_max"``) or falls below ``u_min``.
    summary : DataFrame
        :data:`SUMMARY_COLUMNS` with ``scope = "demand"``: per follower and reading the peak
        and lowest demand, the time beyond each limit and the peak as a multiple of
        ``u_max`` (``peak_over_u_max``) and the lowest as a multiple of ``u_min``.
    """
    sample_dt = float(problem.sample_dt if sample_dt is None else sample_dt)
    dt = float(problem.dt)
    stride = max(1, round(sample_dt / dt))
    series, intervals, summary = [], [], []
    for with_d in (True, False):
        t, u = demand_series(problem, b, disturbances=with_d)
        for i in range(u.shape[0]):
            lo, hi = float(problem.agent[b, i, A_UMIN]), float(problem.agent[b, i, A_UMAX])
            series.append(pd.DataFrame({
                "t": t[::stride], "agent": np.int32(i + 1), "disturbances": with_d,
                "demand": u[i, ::stride], "u_min": lo, "u_max": hi}))
            spans = {"u_max": exceedance_intervals(t, u[i], hi, above=True),
                     "u_min": exceedance_intervals(t, u[i], lo, above=False)}
            for limit, found in spans.items():
                intervals += [(i + 1, with_d, limit, a, z, p) for a, z, p in found]
            beyond = {k: float(sum(z - a + dt for a, z, _ in v)) for k, v in spans.items()}
            for metric, value, unit in (
                    ("peak_demand", float(u[i].max()), "input"),
                    ("lowest_demand", float(u[i].min()), "input"),
                    ("time_above_u_max", beyond["u_max"], "s"),
                    ("time_below_u_min", beyond["u_min"], "s"),
                    ("peak_over_u_max", float(u[i].max()) / hi, "1"),
                    ("lowest_over_u_min", float(u[i].min()) / lo, "1")):
                summary.append(("demand", "", i + 1, with_d, metric, value, unit))
    series_df = pd.concat(series, ignore_index=True)[DEMAND_COLUMNS]
    intervals_df = pd.DataFrame(intervals, columns=INTERVAL_COLUMNS).astype(
        {"agent": np.int32, "disturbances": bool, "limit": str, "start": np.float64,
         "end": np.float64, "peak": np.float64})
    summary_df = pd.DataFrame(summary, columns=SUMMARY_COLUMNS)
    return series_df, intervals_df, summary_df


def startup_rows(run: str, v0: np.ndarray, u_min: np.ndarray,
                 u_max: np.ndarray) -> list[tuple]:
    """Summary rows (:data:`SUMMARY_COLUMNS`, ``scope = "startup"``) of the start-up demand of
    a run's configured gains: its unsaturated control ``v(0)`` per follower and ``v(0)`` as a
    multiple of the limit on its side."""
    rows = []
    for i, v in enumerate(np.asarray(v0, dtype=float)):
        side = u_max[i] if v >= 0 else u_min[i]
        rows.append(("startup", run, i + 1, True, "startup_v", float(v), "input"))
        rows.append(("startup", run, i + 1, True, "startup_over_limit", float(v / side), "1"))
    return rows
