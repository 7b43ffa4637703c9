"""The paper's figures as pure functions: tables in, :class:`matplotlib.figure.Figure` out.

Every function takes tidy tables with the columns of ``trajectories.parquet`` (see
``docs/ARCHITECTURE.md``), draws with the shared style ``stppc/viz/style/stppc.mplstyle`` and
returns a figure without touching the file system or pyplot's global state; the figures stage
(:mod:`stppc.stages.figures`) renders them with :func:`render` and writes the bytes.

Artists that tests and readers look for carry a ``gid``: ``"saturation"`` for shaded
saturation intervals, ``"limit"`` for the input limits, ``"bound"`` for -P_l and P_u,
``"singularity"`` for the baseline's barrier singularity, ``"edge"`` for topology edges.

Figures (paper numbering, Section 4):

1. :func:`fig1_topology` communication topology;
2. :func:`fig2_tracking` leader output and the followers' outputs;
3. 3-5. :func:`fig_agent` control input (v, u = sat(v), eq. 2) and distributed error zeta (eq. 3)
   with its bounds -P_l, P_u (eq. 8) of one follower;
6. :func:`fig6_baseline` the baseline of ref. [30] (stand-in ``ptftc``) beside STPPC;
7. :func:`fig7_observer` composite-disturbance estimate against the true value (eq. 18);
8. :func:`fig8_auxiliary` auxiliary states L_j, U_j (eq. 9).

Extras: :func:`fig_claims` (the claim ledger), :func:`fig_ablation` (one metric across the
ablation variants), and the benchmark of saturation-handling designs: :func:`fig_designs_tracking`
(in the style of Figure 6: every design's tracking errors and own bounds on the paper scenario,
gids ``"zeta"``, ``"bound"``, ``"singularity"``) and :func:`fig_designs_rms` (the RMS tracking
error after T_b of every design across the robustness design's points, gids ``"rms_box"``,
``"rms_point"``, ``"never"``).
"""

from __future__ import annotations

import io as _bytes_io
import textwrap
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd

from . import glossary

__all__ = [
    "BOUND_COLOR",
    "CAPTIONS",
    "LEADER_COLOR",
    "LIMIT_COLOR",
    "MAX_LEGEND_ENTRIES",
    "MAX_SIDE_PX",
    "PENDULUM_UNITS",
    "SAT_COLOR",
    "SING_COLOR",
    "STYLE",
    "TRADEOFF_CAPTION",
    "VERDICT_COLORS",
    "agents_of",
    "extra_caption",
    "fig1_topology",
    "fig2_tracking",
    "fig6_baseline",
    "fig7_observer",
    "fig8_auxiliary",
    "fig_ablation",
    "fig_agent",
    "fig_claims",
    "fig_demand",
    "fig_designs_rms",
    "fig_designs_tracking",
    "fig_frontier",
    "fig_tradeoff",
    "intervals",
    "legend_right",
    "one_agent",
    "order_of",
    "pixel_size",
    "render",
    "shade",
    "style",
]

STYLE = Path(__file__).resolve().parent / "style" / "stppc.mplstyle"

#: Units of the pendulum example of Section 4 (y = angle w, x_2 = angular rate W, u = torque).
PENDULUM_UNITS = {"t": "s", "y": "rad", "u": "N m", "x_1": "rad", "x_2": "rad/s",
                  "d_1": "rad/s", "d_2": "rad/s$^2$"}

LEADER_COLOR = "0.15"
SAT_COLOR = "#E69F00"
BOUND_COLOR = "#D55E00"
LIMIT_COLOR = "0.35"
SING_COLOR = "#CC0000"

#: The paper's figure captions (Section 4), verbatim from its extracted text, by figure.
CAPTIONS = {
    "fig1": "Communication topology.",
    "fig2": "Tracking performance.",
    "fig3": "The control input and the distributed error of follower 1 under STPPC.",
    "fig4": "The control input and the distributed error of follower 2 under STPPC.",
    "fig5": "The control input and the distributed error of follower 3 under STPPC.",
    "fig6": "Input saturation occurring in the adaptive backstepping fault-tolerant control "
            "based on practical prescribed-time stability.",
    "fig7": "The NDO for d 1 and d 2 .",
    "fig8": "Auxiliary system states.",
}


#: What the ablation set varies (``stppc.analysis.ablation.STANDARD_SET``), for the captions.
_ABLATION_PARTS = ("one bar per job of the standard ablation set: each combination of "
                   "STPPC's disturbance observer, auxiliary system (eq. 9) and shift function "
                   "switched on or off, and the alternative readings R5 (auxiliary top) and R8 "
                   "(step-1 observer base)")


def extra_caption(name: str) -> str:
    """A reader's caption for a figure the paper does not have (``extra_*``): what it shows
    and what to read from it, with every metric named in words
    (:func:`stppc.viz.glossary.describe`)."""
    if name == "extra_claims":
        return ("The claim ledger at a glance: one row per claim of the paper, coloured by its "
                "verdict (reproduced, partly, not reproduced, not testable). The scorecard "
                "above gives the number behind each verdict.")
    if name.startswith("extra_ablation_"):
        metric = name[len("extra_ablation_"):]
        unit = glossary.unit_of(metric)
        return (f"Ablation: {glossary.describe(metric)} (metric {metric}"
                + (f", unit {unit}" if unit and unit != "1" else "") + f"), {_ABLATION_PARTS}; "
                "n/a where a job has no value (for example no singularity). Read which part "
                "of STPPC moves this number, and by how much.")
    return name


@contextmanager
def style():
    """Context in which the shared stppc style is active (rcParams restored afterwards)."""
    # deferred: matplotlib takes ~2 s to load; the module's constants do not need it
    import matplotlib.style as mstyle

    with mstyle.context(str(STYLE)):
        yield


def _figure(nrows=1, ncols=1, size=None, **kw):
    # deferred: matplotlib takes ~2 s to load; the module's constants do not need it
    from matplotlib.figure import Figure

    fig = Figure(figsize=size) if size else Figure()
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


#: Largest figure side in pixels a stage renders (a figure grows with the number of
#: followers, claims or designs; past this it is unreadable and the renderer's memory grows
#: with its area).
MAX_SIDE_PX = 16384


def pixel_size(fig, dpi: int) -> tuple[int, int]:
    """(width, height) in pixels of ``fig`` rendered at ``dpi``."""
    w, h = fig.get_size_inches()
    return round(w * dpi), round(h * dpi)


def render(fig, fmt: str = "png", dpi: int = 200) -> bytes:
    """The figure encoded as ``fmt`` (png, pdf, svg) in memory, with the shared style and
    reproducible metadata (no creation date), so the same figure gives the same bytes."""
    buf = _bytes_io.BytesIO()
    meta = {"CreationDate": None} if fmt == "pdf" else None
    with style():
        fig.savefig(buf, format=fmt, dpi=dpi, metadata=meta)
    return buf.getvalue()


# --------------------------------------------------------------------------- helpers

def order_of(traj: pd.DataFrame) -> int:
    """System order n: the number of ``x_j`` columns."""
    n = 0
    while f"x_{n + 1}" in traj.columns:
        n += 1
    if n == 0:
        raise ValueError("trajectory table has no x_1 column")
    return n


def agents_of(traj: pd.DataFrame) -> list[int]:
    """The followers of a trajectories table, in order."""
    return sorted(int(a) for a in pd.unique(traj["agent"]))


def one_agent(traj: pd.DataFrame, agent: int) -> pd.DataFrame:
    """Rows of one follower, sorted by time."""
    sub = traj[traj["agent"] == agent]
    if sub.empty:
        raise ValueError(f"no rows for agent {agent} (agents present: {agents_of(traj)})")
    return sub.sort_values("t", kind="stable")


def intervals(t, mask) -> list[tuple[float, float]]:
    """Maximal runs of ``mask`` as (start, end) times; a run ends at the first sample after it
    (or at the last sample), so a run of one sample still has a positive width."""
    t = np.asarray(t, dtype=float)
    m = np.asarray(mask, dtype=bool)
    if m.size == 0 or not m.any():
        return []
    edges = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)  # index of the first sample after the run
    return [(float(t[s]), float(t[min(e, t.size - 1)])) for s, e in zip(starts, ends)]


def shade(ax, spans, label="input saturated") -> None:
    """Shade time intervals (gid ``saturation``); one legend entry."""
    for k, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color=SAT_COLOR, alpha=0.25, lw=0, gid="saturation",
                   label=label if k == 0 else "_nolegend_")


def _unit(units, key):
    u = (units or {}).get(key)
    return f" [{u}]" if u else ""


def _limit_of(limit, agent):
    """A saturation limit given as a scalar or one value per agent (1-based agent)."""
    if np.ndim(limit) == 0:
        return float(limit)
    return float(np.asarray(limit, dtype=float)[agent - 1])


#: Most entries a legend lists; past it (30 followers, say) it names the first ones and how
#: many there are, instead of a column taller than the figure (which collapses the layout).
MAX_LEGEND_ENTRIES = 8


def legend_right(ax, **kw):
    """Legend outside the axes on the right (constrained layout makes room for it), of at most
    :data:`MAX_LEGEND_ENTRIES` entries: a longer one keeps the first ones and ends with a line
    saying how many were drawn."""
    handles, labels = ax.get_legend_handles_labels()
    if len(handles) > MAX_LEGEND_ENTRIES:
        from matplotlib.lines import Line2D  # deferred: matplotlib takes ~2 s to load

        keep = MAX_LEGEND_ENTRIES - 1
        handles = handles[:keep] + [Line2D([], [], color="none")]
        labels = labels[:keep] + [f"... {len(labels)} lines in all"]
    return ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                     borderaxespad=0.0, **kw)


def _tlabel(ax, units):
    ax.set_xlabel(f"time $t${_unit(units, 't')}")


# --------------------------------------------------------------------------- figure 1

def fig1_topology(adjacency, pins, title="Communication topology"):
    """Figure 1: leader 0 and followers 1..N as a directed weighted graph.

    Parameters
    ----------
    adjacency : array-like or scipy.sparse matrix, shape (N, N)
        ``a_ij > 0``: follower i receives y_j (drawn as an arrow j -> i labelled a_ij).
    pins : array-like, shape (N,)
        ``b_i > 0``: follower i receives the leader (arrow 0 -> i labelled b_i).
    """
    # deferred: networkx takes ~0.7 s to load; only the topology figure needs it
    import networkx as nx
    import scipy.sparse as sp

    a = sp.coo_matrix(adjacency)
    b = np.asarray(pins, dtype=float)
    n = b.size
    g = nx.DiGraph()
    g.add_node(0)
    g.add_nodes_from(range(1, n + 1))
    for i in np.flatnonzero(b > 0):
        g.add_edge(0, int(i) + 1, weight=float(b[i]), kind="pin")
    for i, j, w in zip(a.row, a.col, a.data):
        if w > 0:
            g.add_edge(int(j) + 1, int(i) + 1, weight=float(w), kind="neighbour")
    depth = nx.single_source_shortest_path_length(g, 0)
    for node in g.nodes:
        g.nodes[node]["layer"] = depth.get(node, max(depth.values()) + 1)
    pos = nx.multipartite_layout(g, subset_key="layer", align="vertical")

    with style():
        size = (max(4.0, 1.4 + 1.2 * (max(depth.values()) + 1)), max(3.0, 0.9 * n))
        fig, axes = _figure(size=size)
        ax = axes[0, 0]
        ax.set_axis_off()
        ax.grid(False)
        colors = [LEADER_COLOR if v == 0 else "#0072B2" for v in g.nodes]
        nx.draw_networkx_nodes(g, pos, ax=ax, node_color=colors, node_size=700)
        nx.draw_networkx_labels(g, pos, ax=ax, font_color="white", font_size=10,
                                labels={v: str(v) for v in g.nodes})
        ax.annotate("leader", pos[0], xytext=(0, -22), textcoords="offset points",
                    ha="center", va="top", fontsize=8)
        style_ = "arc3,rad=0.18"
        arrows = nx.draw_networkx_edges(g, pos, ax=ax, arrows=True, arrowsize=16, node_size=700,
                                        connectionstyle=style_, width=1.3,
                                        edge_color=["0.2" if d["kind"] == "pin" else "#0072B2"
                                                    for *_, d in g.edges(data=True)])
        for arr in arrows:
            arr.set_gid("edge")
        labels = {(u, v): (f"$b_{{{v}}}={d['weight']:g}$" if d["kind"] == "pin"
                           else f"$a_{{{v}{u}}}={d['weight']:g}$")
                  for u, v, d in g.edges(data=True)}
        nx.draw_networkx_edge_labels(g, pos, edge_labels=labels, ax=ax, font_size=8,
                                     connectionstyle=style_, bbox={"fc": "white", "lw": 0})
        ax.set_title(title)
        ax.margins(0.15)
    return fig


# --------------------------------------------------------------------------- figure 2

def fig2_tracking(traj: pd.DataFrame, units=PENDULUM_UNITS):
    """Figure 2: leader output y_0 and followers' outputs y_i (top), tracking errors
    y_i - y_0 (bottom)."""
    with style():
        fig, axes = _figure(2, 1, size=(7.0, 5.0), sharex=True,
                            gridspec_kw={"height_ratios": [2, 1]})
        top, bot = axes[0, 0], axes[1, 0]
        first = one_agent(traj, agents_of(traj)[0])
        top.plot(first["t"], first["y_leader"], color=LEADER_COLOR, ls="--", lw=1.6,
                 label="leader $y_0$")
        for a in agents_of(traj):
            d = one_agent(traj, a)
            top.plot(d["t"], d["y"], label=f"follower $y_{{{a}}}$")
            bot.plot(d["t"], d["y"] - d["y_leader"], label=f"$y_{{{a}}} - y_0$")
        top.set_ylabel(f"output{_unit(units, 'y')}")
        bot.set_ylabel(f"$y_i - y_0${_unit(units, 'y')}")
        top.set_title("Tracking of the leader")
        legend_right(top)
        legend_right(bot)
        _tlabel(bot, units)
    return fig


# --------------------------------------------------------------------------- figures 3-5

def _error_panel(ax, d, spans, zoom=False, title=None, units=PENDULUM_UNITS, zoom_from=None):
    """zeta between -P_l and P_u; ``zoom``: y-limits from zeta's own range (over
    t >= ``zoom_from`` when given), so the bounds may leave the axis."""
    shade(ax, spans)
    ax.plot(d["t"], d["upper"], color=BOUND_COLOR, ls="--", gid="bound", label="$P_u$")
    ax.plot(d["t"], d["lower"], color=BOUND_COLOR, ls=":", gid="bound", label="$-P_l$")
    ax.plot(d["t"], d["zeta"], color="#0072B2", label=r"$\zeta$")
    ax.set_ylabel(rf"$\zeta${_unit(units, 'y')}")
    if zoom:
        z = d["zeta"].to_numpy()
        if zoom_from is not None and (d["t"] >= zoom_from).any():
            z = z[d["t"].to_numpy() >= zoom_from]
        lo, hi = float(np.nanmin(z)), float(np.nanmax(z))
        pad = 0.25 * max(hi - lo, 1e-3)
        ax.set_ylim(lo - pad, hi + pad)
        since = f" for $t \\geq$ {zoom_from:.3g} s" if zoom_from is not None else ""
        ax.set_title(f"zoom on the error{since} (bounds may leave the axis)", fontsize=8,
                     loc="left")
    elif title:
        ax.set_title(title)


def _input_panel(ax, d, spans, u_min, u_max, units=PENDULUM_UNITS, label=""):
    shade(ax, spans)
    ax.plot(d["t"], d["v"], color="0.45", ls="--", lw=1.0, label=f"$v${label}")
    ax.plot(d["t"], d["u"], color="#0072B2", label=f"$u = \\mathrm{{sat}}(v)${label}")
    ax.axhline(u_max, color=LIMIT_COLOR, ls="-.", lw=0.9, gid="limit",
               label=f"$u_{{max}} = {u_max:g}$")
    ax.axhline(u_min, color=LIMIT_COLOR, ls=(0, (1, 1)), lw=0.9, gid="limit",
               label=f"$u_{{min}} = {u_min:g}$")
    span = u_max - u_min
    ax.set_ylim(u_min - 0.6 * span, u_max + 0.6 * span)
    v = d["v"].to_numpy()
    lo, hi = ax.get_ylim()
    off = (v < lo) | (v > hi)
    if off.any():
        k = int(np.argmax(np.abs(v)))
        ax.annotate(f"$v$ off scale: peak {v[k]:.4g} at $t$ = {d['t'].iloc[k]:.3g} s",
                    xy=(0.99, 0.04), xycoords="axes fraction", ha="right", fontsize=7,
                    color="0.3")
    ax.set_ylabel(f"control input{_unit(units, 'u')}")


def fig_agent(traj: pd.DataFrame, agent: int, u_min, u_max, title=None,
              units=PENDULUM_UNITS):
    """Figures 3-5: one follower's control input and distributed error.

    Three panels sharing the time axis: (a) designed input v and applied input u = sat(v)
    (eq. 2) with the limits; (b) distributed error zeta (eq. 3) between -P_l and P_u (eq. 8);
    (c) the same error zoomed to its own range. Saturation intervals (``saturated``) are
    shaded in every panel.

    Parameters
    ----------
    u_min, u_max : float or sequence
        Saturation limits (scalar or one per agent, as in the config).
    """
    d = one_agent(traj, agent)
    spans = intervals(d["t"], d["saturated"])
    lo, hi = _limit_of(u_min, agent), _limit_of(u_max, agent)
    with style():
        fig, axes = _figure(3, 1, size=(7.0, 6.6), sharex=True,
                            gridspec_kw={"height_ratios": [1.2, 1.2, 1]})
        _input_panel(axes[0, 0], d, spans, lo, hi, units)
        axes[0, 0].set_title(title or f"Follower {agent} under STPPC")
        legend_right(axes[0, 0])
        _error_panel(axes[1, 0], d, spans, units=units)
        legend_right(axes[1, 0])
        _error_panel(axes[2, 0], d, spans, zoom=True, units=units)
        _tlabel(axes[2, 0], units)
    return fig


# --------------------------------------------------------------------------- figure 6

def fig6_baseline(stppc: pd.DataFrame, baseline: pd.DataFrame, agent: int, u_min, u_max,
                  singularity: tuple[float, int] | None = None, units=PENDULUM_UNITS,
                  names=("STPPC", "baseline ptftc (stand-in for ref. [30])"), zoom_from=None):
    """Figure 6: the baseline's input and error with its fixed bounds beside STPPC's, for one
    follower; the baseline's barrier singularity (time, agent) is marked where it happens.

    Parameters
    ----------
    stppc, baseline : DataFrame
        Trajectory tables of the two controllers on the same scenario.
    singularity : (time, agent) or None
        The recorded singularity of the baseline run (None when it ran to the end).
    zoom_from : float or None
        Start of the zoomed error panels (third row); default half the baseline's duration,
        after its start-up transient.
    """
    if zoom_from is None:
        zoom_from = 0.5 * float(baseline["t"].max())
    with style():
        fig, axes = _figure(3, 2, size=(10.0, 7.4), sharex=True,
                            gridspec_kw={"height_ratios": [1.2, 1.2, 1]})
        for col, (tab, name) in enumerate(zip((stppc, baseline), names)):
            d = one_agent(tab, agent)
            spans = intervals(d["t"], d["saturated"])
            _input_panel(axes[0, col], d, spans, _limit_of(u_min, agent),
                         _limit_of(u_max, agent), units)
            axes[0, col].set_title(f"{name}: follower {agent}")
            _error_panel(axes[1, col], d, spans, units=units)
            _error_panel(axes[2, col], d, spans, zoom=True, units=units, zoom_from=zoom_from)
            _tlabel(axes[2, col], units)
        legend_right(axes[0, 1], fontsize=7)
        t_end = max(stppc["t"].max(), baseline["t"].max())
        for ax in axes.ravel():
            ax.set_xlim(0.0, t_end)
        if singularity is not None:
            t_s, a_s = singularity
            last = one_agent(baseline, a_s).iloc[-1]
            for row in (0, 1, 2):
                _mark_stop(axes[row, 1], t_s, last if row else None,
                           f"singularity $t$ = {t_s:.3f} s (follower {a_s})"
                           if row == 1 else "_nolegend_")
        legend_right(axes[1, 1], fontsize=7)
    return fig


def _mark_stop(ax, t_s, last=None, label="_nolegend_"):
    """A run stopped at a bound: a vertical line at ``t_s`` and, given the stopping
    follower's last sample ``last``, a cross on its zeta there (gid ``"singularity"``)."""
    ax.axvline(t_s, color=SING_COLOR, lw=1.4, gid="singularity", label=label)
    if last is not None:
        ax.plot([last["t"]], [last["zeta"]], marker="X", ms=9, color=SING_COLOR, ls="none",
                gid="singularity", label="_nolegend_")


# --------------------------------------------------------------------------- figure 7

def fig7_observer(traj: pd.DataFrame, orders=None, units=PENDULUM_UNITS):
    """Figure 7: the composite disturbance ``D_{i,j}`` that the observer of eq. (18) estimates
    (``d_true_j``: ``h_{i,j}(x) + d_{i,j}(t)``, at the last level also ``(g_u - 1) u``) as a thick
    light line (gid ``true``), the estimate ``d_hat_j`` dashed on top of it (gid ``estimate``),
    so that both stay visible, every follower (left); the estimation error
    ``d_hat_j - d_true_j`` (right); one row per order j (default all j = 1..n). One legend
    serves every row: the line styles, then the followers' colours (the first six named)."""
    from matplotlib.lines import Line2D  # deferred: matplotlib takes ~2 s to load

    orders = list(orders or range(1, order_of(traj) + 1))
    n = order_of(traj)
    agents = agents_of(traj)
    with style():
        fig, axes = _figure(len(orders), 2, size=(10.0, 2.4 * len(orders) + 0.9), sharex=True,
                            gridspec_kw={"width_ratios": [1.6, 1]})
        for r, j in enumerate(orders):
            ax, err = axes[r, 0], axes[r, 1]
            for k, a in enumerate(agents):
                d = one_agent(traj, a)
                c = f"C{k % 8}"
                ax.plot(d["t"], d[f"d_true_{j}"], color=c, lw=2.8, alpha=0.35, zorder=2,
                        gid="true")
                ax.plot(d["t"], d[f"d_hat_{j}"], color=c, ls="--", lw=1.0, zorder=3,
                        gid="estimate")
                err.plot(d["t"], d[f"d_hat_{j}"] - d[f"d_true_{j}"], color=c, lw=0.9,
                         gid="error")
            unit = _unit(units, f"d_{j}")
            ax.set_ylabel(f"$D_{{i,{j}}}${unit}")
            lumped = (f"$h_{{i,{j}}} + d_{{i,{j}}}$" + (" $+ (g_u - 1)\\,u$" if j == n else ""))
            ax.set_title(f"level $j = {j}$: composite disturbance $D_{{i,{j}}}$ = {lumped}",
                         loc="left")
            err.set_ylabel(rf"$\hat D_{{i,{j}}} - D_{{i,{j}}}${unit}")
            err.set_title("estimation error", loc="left")
        handles = [Line2D([], [], color="0.3", lw=2.8, alpha=0.35, label="true $D_{i,j}$"),
                   Line2D([], [], color="0.3", ls="--", lw=1.0, label=r"estimate $\hat D_{i,j}$")]
        handles += [Line2D([], [], color=f"C{k % 8}", lw=1.5, label=f"follower {a}")
                    for k, a in enumerate(agents[:6])]
        if len(agents) > 6:
            handles.append(Line2D([], [], color="none",
                                  label=f"... {len(agents)} followers (colours repeat)"))
        fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5),
                   fontsize=7)
        _tlabel(axes[-1, 0], units)
        _tlabel(axes[-1, 1], units)
    return fig


# --------------------------------------------------------------------------- figure 8

def fig8_auxiliary(traj: pd.DataFrame, units=PENDULUM_UNITS):
    """Figure 8: auxiliary states L_j (left) and U_j (right) of eq. (9), j = 1..n, one line
    per follower."""
    n = order_of(traj)
    with style():
        fig, axes = _figure(n, 2, size=(9.0, 2.3 * n + 0.6), sharex=True)
        for j in range(1, n + 1):
            for col, name in enumerate(("L", "U")):
                ax = axes[j - 1, col]
                for a in agents_of(traj):
                    d = one_agent(traj, a)
                    ax.plot(d["t"], d[f"{name}_{j}"], label=f"${name}_{{{a},{j}}}$")
                ax.set_ylabel(f"${name}_{{{j}}}${_unit(units, f'x_{j}')}")
                legend_right(ax, fontsize=7)
        axes[0, 0].set_title("lower-bound states $L_j$", loc="left")
        axes[0, 1].set_title("upper-bound states $U_j$", loc="left")
        for col in (0, 1):
            _tlabel(axes[-1, col], units)
    return fig


# --------------------------------------------------------------------------- extras

VERDICT_COLORS = {"reproduced": "#009E73", "reproduced under assumption": "#E69F00",
                  "not reproduced": "#D55E00"}


def fig_claims(claims: pd.DataFrame):
    """The claim ledger as a chart: one row per claim, coloured by verdict."""
    with style():
        n = len(claims)
        fig, axes = _figure(size=(5.5, 0.3 * n + 0.8))
        ax = axes[0, 0]
        ax.grid(False)
        for k, row in enumerate(claims.itertuples(index=False)):
            y = n - 1 - k
            ax.barh(y, 1.0, color=VERDICT_COLORS.get(row.verdict, "0.6"), gid="verdict")
            ax.text(0.02, y, f"{row.claim_id}: {row.verdict}", va="center", fontsize=8)
        ax.set_yticks(range(n))
        ax.set_yticklabels([str(c) for c in claims["claim_id"]][::-1])
        ax.set_xticks([])
        ax.set_xlim(0, 1)
        ax.set_title("Claim ledger (claims.parquet)")
    return fig


def fig_demand(series: pd.DataFrame, spans: pd.DataFrame, agent: int = 1,
               units=PENDULUM_UNITS):
    """What the limits allow: the input the leader demands of one follower (inverse dynamics,
    ``demand.parquet``), with and without the disturbances, against both limits; the
    intervals in which the demand with disturbances is beyond a limit shaded (gid
    ``unavoidable``): there no controller can keep the follower on the leader."""
    d = series[series["agent"] == agent].sort_values("t", kind="stable")
    if d.empty:
        raise ValueError(f"no demand rows for agent {agent}")
    with style():
        fig, axes = _figure(size=(7.0, 3.2))
        ax = axes[0, 0]
        for with_d, ls, lab in ((True, "-", "demand"), (False, "--", "demand, no disturbances")):
            sub = d[d["disturbances"] == with_d]
            if not sub.empty:
                ax.plot(sub["t"], sub["demand"], ls, color=LEADER_COLOR, lw=1.2, label=lab,
                        gid="demand" if with_d else "demand_nominal")
        for col, lab in (("u_max", "u_max"), ("u_min", "u_min")):
            ax.axhline(float(d[col].iloc[0]), color=LIMIT_COLOR, ls=":", lw=1.0, gid="limit",
                       label=lab)
        mine = spans[(spans["agent"] == agent) & spans["disturbances"]]
        for k, r in enumerate(mine.itertuples(index=False)):
            ax.axvspan(r.start, r.end, color=SAT_COLOR, alpha=0.25, lw=0, gid="unavoidable",
                       label="beyond a limit" if k == 0 else "_nolegend_")
        _tlabel(ax, units)
        ax.set_ylabel(f"u{_unit(units, 'u')}")
        ax.set_title(f"What the limits allow: the input follower {agent} needs to follow the "
                     "leader exactly", fontsize=9)
        legend_right(ax, fontsize=7)
    return fig


def fig_ablation(summary: pd.DataFrame, metric: str, label_col: str = "variant",
                 value_col: str = "value", agent=None):
    """One metric across the ablation jobs: a bar per job (the mean of its rows: with one row
    per job and metric, its value). Jobs without a value (NaN, e.g. no singularity) are
    labelled ``n/a``; a log axis is used when the values span more than three decades."""
    d = summary[summary["metric"] == metric]
    if agent is not None and "agent" in d.columns:
        d = d[d["agent"] == agent]
    vals = d.groupby(label_col, sort=True)[value_col].mean()
    with style():
        fig, axes = _figure(size=(7.0, 0.35 * len(vals) + 1.2))
        ax = axes[0, 0]
        y = np.arange(len(vals))
        x = vals.to_numpy(dtype=float)
        ax.barh(y, x, color="#9ecae1", gid="ablation")  # NaN: no bar
        pos = x[np.isfinite(x) & (x > 0)]
        if pos.size and pos.max() / pos.min() > 1e3:
            ax.set_xscale("log")
        for k in range(len(x)):  # every value written at the axis start (0 on a log axis)
            ax.text(0.01, y[k], "n/a" if not np.isfinite(x[k]) else f"{x[k]:.3g}",
                    transform=ax.get_yaxis_transform(), va="center", fontsize=7,
                    color="0.1", gid="value")
        ax.set_yticks(y)
        ax.set_yticklabels(vals.index.astype(str), fontsize=7)
        unit = d["unit"].iloc[0] if "unit" in d.columns and len(d) else ""
        ax.set_xlabel(f"{metric}" + (f" [{unit}]" if unit else ""))
        ax.set_title("\n".join(textwrap.wrap(f"Ablation: {glossary.describe(metric)}", 80)),
                     fontsize=9)
    return fig


# --------------------------------------------------------------------------- designs

def _last_stop_agent(d: pd.DataFrame):
    """The follower nearest its bound at a run's last sample (smallest ``margin``): the one
    that met it when the run stopped singular; None without a ``margin`` column."""
    if "margin" not in d.columns or d.empty:
        return None
    last = d[d["t"] == d["t"].max()]
    m = last["margin"].to_numpy(dtype=float)
    if not np.isfinite(m).any():
        return None
    return int(last["agent"].to_numpy()[int(np.nanargmin(m))])


def fig_designs_tracking(trajs: dict, singular: dict | None = None, units=PENDULUM_UNITS,
                         t_end: float | None = None):
    """The benchmark of saturation-handling designs in the style of Figure 6: one panel per
    design, each follower's distributed error zeta_i (solid) between that design's own bounds
    -P_l,i and P_u,i (dashed, same colour), and a run that stopped at a bound marked.

    Parameters
    ----------
    trajs : dict
        Design label -> its trajectory table (columns of ``trajectories.parquet``), in panel
        order.
    singular : dict or None
        Design label -> the time its run stopped singular (a barrier met), absent or None for
        a run that completed. Marked by a vertical line (gid ``"singularity"``) and a cross on
        the follower nearest its bound at the last sample.
    t_end : float or None
        Right end of the shared time axis (default the longest run's last sample), so an early
        stop shows as such.

    Returns
    -------
    matplotlib.figure.Figure
        ``len(trajs)`` axes; per axes one line per follower with gid ``"zeta"`` and two with
        gid ``"bound"``.
    """
    singular = singular or {}
    names = list(trajs)
    if not names:
        raise ValueError("no design trajectories to draw")
    if t_end is None:
        t_end = max(float(tab["t"].max()) for tab in trajs.values())
    with style():
        fig, axes = _figure(len(names), 1, size=(8.0, 1.9 * len(names) + 0.9), sharex=True)
        for row, name in enumerate(names):
            ax, tab = axes[row, 0], trajs[name]
            zs = []
            for k, a in enumerate(agents_of(tab)):
                d = one_agent(tab, a)
                c = f"C{k}"
                ax.plot(d["t"], d["upper"], color=c, ls="--", lw=0.8, alpha=0.7, gid="bound",
                        label=f"$P_{{u,{a}}}$, $-P_{{l,{a}}}$" if row == 0 else "_nolegend_")
                ax.plot(d["t"], d["lower"], color=c, ls="--", lw=0.8, alpha=0.7, gid="bound",
                        label="_nolegend_")
                ax.plot(d["t"], d["zeta"], color=c, lw=1.2, gid="zeta",
                        label=rf"$\zeta_{{{a}}}$" if row == 0 else "_nolegend_")
                zs.append(d[["zeta", "lower", "upper"]].to_numpy(dtype=float))
            # y-range: the errors and the bounds, but bounds far beyond the errors are cut
            z = np.concatenate(zs)
            zlo, zhi = float(np.nanmin(z[:, 0])), float(np.nanmax(z[:, 0]))
            span = max(zhi - zlo, 1e-3)
            blo = float(np.nanmin(z[:, 1])) if np.isfinite(z[:, 1]).any() else zlo
            bhi = float(np.nanmax(z[:, 2])) if np.isfinite(z[:, 2]).any() else zhi
            ax.set_ylim(max(min(blo, zlo), zlo - 2.0 * span) - 0.05 * span,
                        min(max(bhi, zhi), zhi + 2.0 * span) + 0.05 * span)
            t_s = singular.get(name)
            status = "completed" if t_s is None else f"stopped singular at $t$ = {t_s:.4f} s"
            ax.set_title(f"{name}: {status}", loc="left")
            if t_s is not None:
                a_s = _last_stop_agent(tab)
                _mark_stop(ax, t_s, None if a_s is None else one_agent(tab, a_s).iloc[-1],
                           "singularity (run stopped)")
            ax.set_ylabel(rf"$\zeta_i${_unit(units, 'y')}")
            ax.set_xlim(0.0, t_end)
        handles, labels_ = [], []
        for ax in axes[:, 0]:
            h, lab = ax.get_legend_handles_labels()
            for hh, ll in zip(h, lab):
                if ll not in labels_:
                    handles.append(hh)
                    labels_.append(ll)
        fig.legend(handles, labels_, loc="outside right upper", fontsize=7)
        _tlabel(axes[-1, 0], units)
    return fig


def fig_designs_rms(points: pd.DataFrame, order=None, value_col: str = "rms",
                    unit: str = "rad"):
    """The RMS tracking error after T_b of each design across the robustness design's points:
    a box (median, quartiles, whiskers to 1.5 IQR) and every value (dots) over the points
    where the design completed, one row per design, labelled with n of N points. A design that
    never completed has no box but the text "never completed" (gid ``"never"``).

    Parameters
    ----------
    points : DataFrame
        Rows of ``robustness_design_points.parquet`` (``controller`` the design label,
        ``completes``, ``rms``); rows whose ``design`` is not ``sobol`` (the default point) are
        left out when that column is present.
    order : sequence of str or None
        Design labels in row order (top first); default their order in ``points``.

    Returns
    -------
    matplotlib.figure.Figure
        One axes; y tick labels ``<design> (n=<k> of <N>)``.
    """
    s = points[points["design"] == "sobol"] if "design" in points.columns else points
    names = list(order) if order is not None else list(dict.fromkeys(s["controller"]))
    with style():
        fig, axes = _figure(size=(7.0, 0.55 * len(names) + 1.3))
        ax = axes[0, 0]
        ticks, vals_all = [], []
        for k, name in enumerate(names):
            y = len(names) - 1 - k
            d = s[s["controller"] == name]
            r = d.loc[d["completes"].astype(bool), value_col].to_numpy(dtype=float)
            r = r[np.isfinite(r)]
            ticks.append(f"{name} (n={r.size} of {len(d)})")
            if r.size == 0:
                ax.text(0.02, y, f"never completed ({len(d)} points)", va="center",
                        transform=ax.get_yaxis_transform(), fontsize=8, color=SING_COLOR,
                        gid="never")
                continue
            vals_all.append(r)
            bp = ax.boxplot([r], positions=[y], orientation="horizontal", widths=0.5,
                            patch_artist=True, showfliers=False, manage_ticks=False)
            for b in bp["boxes"]:
                b.set(facecolor="#9ecae1", alpha=0.8, gid="rms_box")
            for med in bp["medians"]:
                med.set(color="0.1", lw=1.6)
            jitter = (np.arange(r.size) % 5 - 2) * 0.05
            ax.plot(r, y + jitter, ls="none", marker="o", ms=3, color="#0072B2", alpha=0.7,
                    gid="rms_point", label="_nolegend_")
        if vals_all:
            v = np.concatenate(vals_all)
            pos = v[v > 0]
            if pos.size and pos.max() / pos.min() > 10:
                ax.set_xscale("log")
        ax.set_yticks(range(len(names)))
        ax.set_yticklabels(ticks[::-1], fontsize=8)
        ax.set_ylim(-0.6, len(names) - 0.4)
        ax.set_xlabel(f"RMS tracking error after $T_b$, worst follower [{unit}]")
        ax.set_title("Designs across the robustness points where each completed")
    return fig


#: Caption of :func:`fig_tradeoff` (the report shows it under the figure).
TRADEOFF_CAPTION = (
    "STPPC's own trade-off: each tuning of the auxiliary system's rates (b_l, b_u of eq. 9, "
    "each the same for every order j) at the robustness design's points. x: fraction of the "
    "points it runs to the end; y: median RMS tracking error after T_b (worst follower) over "
    "the points it completed; colour: median of the widest bound half-width after T_a (log "
    "scale). Right: the tunings that complete at least as many points as the paper's, RMS "
    "against half-width. Line and rings: the Pareto front (more completion, less RMS error "
    "and half-width); star: the paper's tuning (tradeoff.parquet).")


def fig_tradeoff(table: pd.DataFrame, unit: str = "rad"):
    """RMS tracking error after T_b against completion, one marker per tuning of
    ``tradeoff.parquet`` (left): colour the median half-width (log colour scale), the Pareto
    front joined by a line (gid ``"pareto"``), the paper's tuning a star (gid ``"paper"``),
    each tuning labelled with its ``b_l/b_u``. Right: the tunings that complete at least as
    many points as the paper's, RMS against half-width (where they crowd at the left panel's
    right edge). Tunings that never completed have no RMS value and are counted in the title.

    Parameters
    ----------
    table : DataFrame
        ``tradeoff.parquet`` (``b_l``, ``b_u``, ``completed``, ``completion``,
        ``rms_median``, ``halfwidth_median``, ``pareto``, ``paper``).

    Returns
    -------
    matplotlib.figure.Figure
        Two axes and a colour bar.
    """
    # deferred: matplotlib takes ~2 s to load; the module's constants do not need it
    from matplotlib.colors import LogNorm

    ok = table[np.isfinite(table["rms_median"].to_numpy(float))]
    never = len(table) - len(ok)
    paper = ok[ok["paper"].astype(bool)]
    keep = ok[ok["completed"] >= paper["completed"].iloc[0]] if len(paper) else ok
    with style():
        fig, axes = _figure(1, 2, size=(11.0, 4.8), width_ratios=[1.0, 1.0])
        hw = ok["halfwidth_median"].to_numpy(float)
        pos = hw[np.isfinite(hw) & (hw > 0)]
        norm = LogNorm(vmin=pos.min(), vmax=max(pos.max(), pos.min() * 1.01)) if pos.size \
            else None
        panels = ((axes[0, 0], ok, "completion", ("completion (fraction of the points run "
                   "to the end)")),
                  (axes[0, 1], keep, "halfwidth_median", (f"median widest half-width after "
                   f"$T_a$ [{unit}]")))
        sc = None
        for ax, d, xcol, xlabel in panels:
            front = d[d["pareto"].astype(bool)].sort_values([xcol, "rms_median"])
            pd_ = d[d["paper"].astype(bool)]
            col = d["halfwidth_median"].to_numpy(float)
            s_ = ax.scatter(d[xcol], d["rms_median"], c=col, norm=norm, cmap="viridis", s=36,
                            edgecolors="0.2", linewidths=0.5, zorder=3, gid="tuning")
            sc = s_ if ax is axes[0, 0] else sc
            if len(front):
                ax.plot(front[xcol], front["rms_median"], color="0.2", lw=1.2, ls="--",
                        marker="o", ms=11, mfc="none", mec="0.2", zorder=2, gid="pareto",
                        label="Pareto front")
            if len(pd_):
                ax.plot(pd_[xcol], pd_["rms_median"], ls="none", marker="*", ms=16,
                        mfc="none", mec="#D55E00", mew=1.6, zorder=4, gid="paper",
                        label="paper's tuning")
            for r in d.itertuples():
                ax.annotate(f"{r.b_l:g}/{r.b_u:g}", (getattr(r, xcol), r.rms_median),
                            fontsize=6, xytext=(3, 3), textcoords="offset points", color="0.3")
            v = d["rms_median"].to_numpy(float)
            if v.size and v.min() > 0 and v.max() / v.min() > 10:
                ax.set_yscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(f"median RMS tracking error after $T_b$ [{unit}]")
            if len(front) or len(pd_):
                ax.legend(loc="best", fontsize=8)
        axes[0, 0].set_xlim(-0.03, 1.03)
        if pos.size and pos.max() / pos.min() > 10:
            axes[0, 1].set_xscale("log")
        axes[0, 0].set_title("every tuning (labels b_l/b_u)"
                             + (f"; {never} never completed" if never else ""), fontsize=9)
        axes[0, 1].set_title("tunings completing at least as many points as the paper's",
                             fontsize=9)
        if norm is not None and sc is not None:
            cb = fig.colorbar(sc, ax=axes[0, 0])
            cb.set_label(f"median widest half-width after $T_a$ [{unit}]")
    return fig


FRONTIER_COLOR = "#0072B2"
FEASIBLE_COLOR = "#009E73"


def fig_frontier(curves: pd.DataFrame, margins: pd.DataFrame, order=None,
                 outcome: str = "completes", ncols: int = 3):
    """Probability of ``outcome`` against the limit margin ``min(u_max, |u_min|) / peak
    demand``, one panel per design: the binned fractions with their binomial intervals
    (gid ``binned``), the fitted logistic curve and its pointwise band (gid ``fitted``), the
    target probability (dotted), margin 1 (the limits equal to the peak demand, grey) and,
    where the target is reached, its margin with its interval (gid ``target_margin``; the
    panel's title says "not reached" otherwise, and where the fitted curve levels off). The funnel panel adds the fraction of points
    satisfying its feasibility condition (gid ``feasible``).

    Parameters
    ----------
    curves : DataFrame
        Rows of ``frontier_curves.parquet``.
    margins : DataFrame
        Rows of ``frontier_margins.parquet``.
    order : sequence of str or None
        Design labels in panel order; default their order in ``curves``.
    outcome : str
        ``completes``, ``inside_bounds`` or ``converged``.
    ncols : int
        Panels per row.

    Returns
    -------
    matplotlib.figure.Figure
    """
    names = list(order) if order is not None else list(dict.fromkeys(curves["controller"]))
    nrows = max(1, -(-len(names) // ncols))
    with style():
        fig, axes = _figure(nrows, ncols, size=(3.3 * ncols, 2.7 * nrows + 0.6),
                            sharex=True, sharey=True)
        for ax in axes.ravel()[len(names):]:
            ax.set_visible(False)
        for ax, name in zip(axes.ravel(), names):
            c = curves[(curves["controller"] == name) & (curves["outcome"] == outcome)]
            b = c[(c["kind"] == "binned") & (c["n"] > 0)]
            f = c[c["kind"] == "fitted"]
            if len(f) and np.isfinite(f["fraction"]).any():
                ax.fill_between(f["margin"], f["ci_low"], f["ci_high"], color=FRONTIER_COLOR,
                                alpha=0.18, lw=0, gid="fitted_band")
                ax.plot(f["margin"], f["fraction"], color=FRONTIER_COLOR, lw=1.5,
                        gid="fitted", label="logistic fit")
            err = np.vstack([b["fraction"] - b["ci_low"], b["ci_high"] - b["fraction"]])
            ax.errorbar(b["margin"], b["fraction"], yerr=err, ls="none", marker="o", ms=3.5,
                        color="0.15", capsize=2, lw=0.9, gid="binned",
                        label="binned (Wilson)")
            fe = curves[(curves["controller"] == name) & (curves["outcome"] == "feasible")
                        & (curves["kind"] == "binned") & (curves["n"] > 0)]
            if len(fe):
                ax.plot(fe["margin"], fe["fraction"], ls="--", marker="s", ms=3,
                        color=FEASIBLE_COLOR, lw=1.0, gid="feasible",
                        label="feasibility condition holds")
            m = margins[(margins["controller"] == name) & (margins["outcome"] == outcome)]
            title = name
            if len(m):
                r = m.iloc[0]
                ax.axhline(r["target"], color="0.4", ls=":", lw=0.9)
                if r["status"] == "reached":
                    ax.axvspan(r["ci_low"], r["ci_high"], color=SAT_COLOR, alpha=0.25, lw=0)
                    ax.axvline(r["margin"], color=SAT_COLOR, lw=1.4, gid="target_margin")
                    title += f"\n{r['target']:.0%} at {r['margin']:.2f}"
                elif r["status"] == "not reached in range" and r.get("ceiling", 1.0) < 1.0:
                    title += f"\n{r['target']:.0%}: not reached (levels off at {r['ceiling']:.2f})"
                else:
                    title += f"\n{r['target']:.0%}: {r['status']}"
            ax.axvline(1.0, color=LIMIT_COLOR, lw=0.9, ls="-.", gid="demand")
            ax.set_xscale("log")
            ticks = [t for t in (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0)
                     if len(c) and c["margin_low"].min() <= t <= c["margin_high"].max()]
            ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
            ax.set_xticks([], minor=True)
            if len(c):
                ax.set_xlim(0.95 * c["margin_low"].min(), 1.05 * c["margin_high"].max())
            ax.set_ylim(-0.03, 1.03)
            ax.set_title(title, fontsize=9)
        for ax in axes[-1]:
            ax.set_xlabel("margin min($u_{max}$, $|u_{min}|$) / peak demand")
        for ax in axes[:, 0]:
            ax.set_ylabel(f"P({outcome.replace('_', ' ')})")
        handles, labels = axes.ravel()[0].get_legend_handles_labels()
        for ax in axes.ravel()[:len(names)]:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        if handles:
            fig.legend(handles, labels, loc="outside lower center", ncol=len(labels),
                       fontsize=8, frameon=False)
        fig.suptitle(f"Where each design works: P({outcome.replace('_', ' ')}) against the "
                     "limit margin", fontsize=10)
    return fig
