"""Figure functions on small synthetic tables: artists (lines, labels, shaded intervals,
markers), not pixels."""

import numpy as np
import pandas as pd
import pytest

from stppc.viz import figures

T = np.linspace(0.0, 2.0, 201)


def sat1(t):
    """Agent 1 saturates on [0.5, 0.8) and [1.5, 1.6); the others never."""
    return ((t >= 0.5) & (t < 0.8)) | ((t >= 1.5) & (t < 1.6))


def synthetic(n_agents=2, order=2, t=T, controller=None):
    rows = []
    for a in range(1, n_agents + 1):
        zeta = 0.5 * a * np.exp(-t)
        F = 1.0 + 0.1 * a + 0.0 * t
        v = 30.0 * np.sin(3 * t) * (a == 1)
        d = {"t": t, "agent": np.full(t.size, a, dtype=np.int32), "y": np.sin(t) + zeta,
             "y_leader": np.sin(t), "zeta": zeta, "eta": zeta, "lower": -F, "upper": F,
             "v": v, "u": np.clip(v, -20, 20), "saturated": sat1(t) if a == 1 else t < 0}
        for j in range(1, order + 1):
            d[f"x_{j}"] = np.cos(j * t)
            d[f"d_true_{j}"] = 0.1 * j * np.sin(t)
            d[f"d_hat_{j}"] = 0.1 * j * np.sin(t - 0.05)
            d[f"L_{j}"] = 0.2 * j * a * t
            d[f"U_{j}"] = 0.3 * j * a * t
        rows.append(pd.DataFrame(d))
    out = pd.concat(rows, ignore_index=True).sort_values(["t", "agent"], kind="stable")
    if controller:
        out.insert(0, "controller", controller)
    return out


def labels(ax):
    return [ln.get_label() for ln in ax.get_lines()]


def gid_count(ax, gid):
    return sum(1 for a in ax.get_children() if a.get_gid() == gid)


def test_intervals_runs_and_edges():
    t = np.arange(8) * 0.1
    m = np.array([1, 1, 0, 0, 1, 0, 0, 1], bool)
    np.testing.assert_allclose(figures.intervals(t, m), [(0.0, 0.2), (0.4, 0.5), (0.7, 0.7)],
                               atol=1e-12)
    assert figures.intervals(t, np.zeros(8, bool)) == []


def test_fig1_topology_edges_and_labels():
    adj = np.array([[0, 0, 0], [1.0, 0, 0], [0, 2.5, 0]])
    pins = [1.0, 0.0, 1.0]
    fig = figures.fig1_topology(adj, pins)
    ax = fig.axes[0]
    assert gid_count(ax, "edge") == 4  # 0->1, 0->3, 1->2, 2->3
    texts = {t.get_text() for t in ax.texts}
    assert {"0", "1", "2", "3", "leader"} <= texts
    assert "$a_{32}=2.5$" in texts and "$b_{1}=1$" in texts and "$b_{3}=1$" in texts
    assert not any("b_{2}" in s for s in texts)


def test_fig2_tracking_lines():
    fig = figures.fig2_tracking(synthetic(3))
    top, bot = fig.axes[:2]
    assert labels(top) == ["leader $y_0$", "follower $y_{1}$", "follower $y_{2}$",
                           "follower $y_{3}$"]
    assert len(bot.get_lines()) == 3
    np.testing.assert_allclose(bot.get_lines()[1].get_ydata(), 1.0 * np.exp(-T), atol=1e-12)
    assert "[s]" in bot.get_xlabel() and "[rad]" in top.get_ylabel()


def test_fig_agent_limits_bounds_and_shading():
    fig = figures.fig_agent(synthetic(), 1, u_min=-20.0, u_max=[20.0, 25.0])
    top, mid, zoom = fig.axes[:3]
    assert gid_count(top, "limit") == 2
    ys = sorted(ln.get_ydata()[0] for ln in top.get_lines() if ln.get_gid() == "limit")
    assert ys == [-20.0, 20.0]  # per-agent u_max picks agent 1's value
    for ax in (top, mid, zoom):
        assert gid_count(ax, "saturation") == 2  # two saturation intervals of agent 1
    assert gid_count(mid, "bound") == 2
    assert {"$v$", "$u = \\mathrm{sat}(v)$"} <= set(labels(top))
    assert {"$P_u$", "$-P_l$", r"$\zeta$"} <= set(labels(mid))
    lo, hi = zoom.get_ylim()
    assert lo < 0.0 and hi < 1.0  # zoom follows zeta (0..0.5), not the bounds (+-1.1)
    fig2 = figures.fig_agent(synthetic(), 2, -20.0, 20.0)
    assert gid_count(fig2.axes[0], "saturation") == 0


def test_fig6_baseline_marks_singularity():
    st = synthetic(controller="stppc")
    cut = T <= 1.2
    base = synthetic(t=T[cut], controller="ptftc")
    fig = figures.fig6_baseline(st, base, 1, -20, 20, singularity=(1.2, 1))
    axes = fig.axes
    assert sum(gid_count(ax, "singularity") for ax in axes[0::2]) == 0  # STPPC column (left)
    marks = [a for ax in axes for a in ax.get_lines() if a.get_gid() == "singularity"]
    assert len(axes) == 6
    assert len(marks) == 5  # a vertical line in the three baseline panels, an X in two
    x_mark = next(m for m in marks if m.get_marker() == "X")
    np.testing.assert_allclose(x_mark.get_xdata(), [1.2], atol=1e-12)
    lo, hi = axes[5].get_ylim()  # zoom from t = 0.6 s: zeta of agent 1 is 0.5 e^-t there
    assert 0.0 < lo < 0.5 * np.exp(-1.2) and 0.5 * np.exp(-0.6) < hi < 1.1
    assert any("singularity" in t.get_text() for ax in axes for leg in [ax.get_legend()]
               if leg for t in leg.get_texts())
    nosing = figures.fig6_baseline(st, st, 1, -20, 20, singularity=None)
    assert sum(gid_count(ax, "singularity") for ax in nosing.axes) == 0


def test_fig7_observer_panels_per_order():
    fig = figures.fig7_observer(synthetic(2, order=3))
    assert len(fig.axes) == 6  # rows j = 1..3; signals left, estimation error right
    ax = fig.axes[2]  # j = 2: per follower, the true line thick and light, the estimate
    true = [ln for ln in ax.get_lines() if ln.get_gid() == "true"]  # dashed and drawn above
    est = [ln for ln in ax.get_lines() if ln.get_gid() == "estimate"]
    assert len(true) == len(est) == 2
    for a, b in zip(true, est):
        assert a.get_color() == b.get_color() and b.get_linestyle() == "--"
        assert a.get_linewidth() > 2 * b.get_linewidth() and a.get_alpha() < 0.5
        assert b.get_zorder() > a.get_zorder()
    # one legend for every row: the two line styles, then each follower's colour
    (leg,) = fig.legends
    texts = [t.get_text() for t in leg.get_texts()]
    assert texts == ["true $D_{i,j}$", r"estimate $\hat D_{i,j}$", "follower 1", "follower 2"]
    assert "composite disturbance" in ax.get_title("left")
    assert "(g_u - 1)" in fig.axes[4].get_title("left")
    assert "(g_u - 1)" not in ax.get_title("left")  # only the last level holds the input term
    many = figures.fig7_observer(synthetic(9, order=2))
    texts = [t.get_text() for t in many.legends[0].get_texts()]
    assert len(texts) == 2 + 6 + 1 and texts[-1].startswith("... 9 followers")
    err = fig.axes[3].get_lines()[1]  # follower 2, j = 2: 0.2 (sin(t - 0.05) - sin(t))
    np.testing.assert_allclose(err.get_ydata(), 0.2 * (np.sin(T - 0.05) - np.sin(T)),
                               atol=1e-12)


def test_fig8_auxiliary_grid():
    fig = figures.fig8_auxiliary(synthetic(3))
    assert len(fig.axes) == 4
    assert labels(fig.axes[0]) == ["$L_{1,1}$", "$L_{2,1}$", "$L_{3,1}$"]
    assert labels(fig.axes[3]) == ["$U_{1,2}$", "$U_{2,2}$", "$U_{3,2}$"]


def test_extras_and_render():
    claims = pd.DataFrame({"claim_id": ["C1", "C2"], "verdict": ["reproduced",
                                                                 "not reproduced"]})
    fig = figures.fig_claims(claims)
    assert gid_count(fig.axes[0], "verdict") == 2
    summ = pd.DataFrame({"variant": ["a", "a", "b", "c"], "metric": ["m"] * 4,
                         "value": [1.0, 3.0, 5.0, np.nan], "unit": ["s"] * 4,
                         "agent": [1, 2, 1, 1]})
    ab = figures.fig_ablation(summ, "m")
    bars = [p.get_width() for p in ab.axes[0].patches if p.get_gid() == "ablation"]
    np.testing.assert_allclose(bars, [2.0, 5.0, np.nan], atol=1e-12)
    assert [t.get_text() for t in ab.axes[0].texts] == ["2", "5", "n/a"]
    assert ab.axes[0].get_xscale() == "linear"
    wide = summ.assign(value=[1.0, 1.0, 1e6, 2.0])
    assert figures.fig_ablation(wide, "m").axes[0].get_xscale() == "log"
    png = figures.render(ab, "png", dpi=150)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    pdf1, pdf2 = figures.render(ab, "pdf"), figures.render(ab, "pdf")
    assert pdf1.startswith(b"%PDF") and pdf1 == pdf2  # no creation date: reproducible bytes


def test_missing_agent_is_an_error():
    with pytest.raises(ValueError, match="agent 7"):
        figures.fig_agent(synthetic(), 7, -1, 1)


@pytest.mark.slow
def test_figures_stage_draws_what_its_inputs_allow(tmp_path):
    from stppc.errors import ConfigError
    from stppc.stages.figures import figures_stage
    from stppc.store import commit as store

    res, out = tmp_path / "results", tmp_path / "figs"
    staging = store.Staging(res / "simulate", None)  # a committed run of synthetic tables
    staging.write_parquet(synthetic(3), "trajectories.parquet")
    staging.commit({"config": {"plant": {"kind": "pendulum"},
                               "saturation": {"u_min": -20.0, "u_max": 17.5},
                               "topology": {"kind": "edges", "n_agents": 3,
                                            "edges": [[2, 1, 1.0], [3, 2, 1.0]],
                                            "pins": [1.0, 0.0, 1.0]}}})
    cfg = {"results": str(res), "out_dir": str(out), "dpi": 150, "formats": ["png"]}
    rec = figures_stage(cfg)
    assert rec["status"] == "partial" and not rec["reused"]
    assert rec["figures"] == ["fig1", "fig2", "fig3", "fig4", "fig5", "fig7", "fig8"]
    assert "compare/trajectories.parquet" in rec["missing"]["fig6"]
    assert sorted(p.name for p in out.glob("*.png")) == [f"{f}.png" for f in rec["figures"]]
    assert figures_stage(cfg)["reused"]
    (res / "simulate/trajectories.parquet").write_bytes(b"damaged")  # not the recorded bytes
    with pytest.raises(ConfigError, match="simulate run does not verify"):
        figures_stage(cfg)
    with pytest.raises(ConfigError, match="dpi"):
        figures_stage({**cfg, "dpi": 100})
    with pytest.raises(ConfigError, match="results"):
        figures_stage({**cfg, "results": str(tmp_path / "nothing")})


def test_baseline_singularity_from_metrics_or_record():
    from stppc.stages.figures import baseline_singularity

    m = pd.DataFrame({"run": ["baseline"] * 2 + ["baseline[saturation=none]"],
                      "controller": ["ptftc"] * 3,
                      "variant": ["default", "default", "saturation=none"], "agent": [0] * 3,
                      "metric": ["singularity_time", "singularity_agent", "singularity_time"],
                      "value": [6.9085, 3.0, 1.0]})
    assert baseline_singularity(m) == (6.9085, 3)  # the diagnostic run's 1.0 is not the main
    rec = {"runs": {"baseline": {"controller": "ptftc", "variant": "default",
                                 "status": "singular", "event_time": 6.9, "event_agent": 1}}}
    assert baseline_singularity(None, rec) == (6.9, 1)
    ok = {"runs": {"baseline": {"controller": "ptftc", "variant": "default", "status": "ok"}}}
    assert baseline_singularity(m.iloc[:0], ok) is None


# --------------------------------------------------------------------------- designs

DESIGNS = ["stppc", "ptftc", "lcppc", "awbs", "awbs[lambda_form=linear]"]


def design_tracks():
    """Five designs on 3 followers: stppc and awbs complete, the others stop at 1.2, 0.4 and
    1.6 s with follower 2 nearest its bound (smallest margin) at the stop."""
    stops = {"ptftc": 1.2, "lcppc": 0.4, "awbs[lambda_form=linear]": 1.6}
    tracks = {}
    for name in DESIGNS:
        tab = synthetic(3, t=T[T <= stops.get(name, T[-1]) + 1e-12])
        tab["margin"] = np.where(tab["agent"] == 2, 0.01, 0.5)
        tracks[name] = tab
    return tracks, {n: stops.get(n) for n in DESIGNS}


def test_fig_designs_tracking_panel_per_design_with_singularities():
    tracks, sing = design_tracks()
    fig = figures.fig_designs_tracking(tracks, sing, t_end=2.0)
    assert len(fig.axes) == len(DESIGNS)
    for ax, name in zip(fig.axes, DESIGNS):
        assert ax.get_title(loc="left").startswith(f"{name}: ")
        assert gid_count(ax, "zeta") == 3 and gid_count(ax, "bound") == 6  # per follower
        zeta = [ln for ln in ax.get_lines() if ln.get_gid() == "zeta"]
        np.testing.assert_allclose(zeta[1].get_ydata(), one(tracks[name], 2)["zeta"],
                                   atol=0)
        marks = [ln for ln in ax.get_lines() if ln.get_gid() == "singularity"]
        if sing[name] is None:
            assert not marks and "completed" in ax.get_title(loc="left")
        else:  # a vertical line at the stop and a cross on follower 2's last error
            assert len(marks) == 2 and f"{sing[name]:.4f}" in ax.get_title(loc="left")
            line = next(m for m in marks if m.get_marker() != "X")
            np.testing.assert_allclose(line.get_xdata(), [sing[name]] * 2, atol=1e-12)
            x = next(m for m in marks if m.get_marker() == "X")
            last = one(tracks[name], 2).iloc[-1]
            np.testing.assert_allclose([x.get_xdata()[0], x.get_ydata()[0]],
                                       [last["t"], last["zeta"]], atol=0)
        assert ax.get_xlim() == (0.0, 2.0)  # an early stop shows as such
    legend = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert legend.count("singularity (run stopped)") == 1 and r"$\zeta_{3}$" in legend


def one(tab, agent):
    return tab[tab["agent"] == agent].sort_values("t")


def test_fig_designs_rms_counts_and_a_design_that_never_completes():
    pts = pd.DataFrame({
        "sample": [0, 1, 2, 3] * 2 + [-1], "design": ["sobol"] * 8 + ["default"],
        "controller": ["a"] * 4 + ["b"] * 4 + ["a"],
        "completes": [True, True, False, True] + [False] * 4 + [True],
        "rms": [0.1, 0.2, np.nan, 0.4] + [np.nan] * 4 + [9.0]})
    fig = figures.fig_designs_rms(pts)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["b (n=0 of 4)", "a (n=3 of 4)"]
    assert sum(1 for p in ax.patches if p.get_gid() == "rms_box") == 1
    dots = [ln for ln in ax.get_lines() if ln.get_gid() == "rms_point"]
    assert len(dots) == 1 and sorted(dots[0].get_xdata()) == [0.1, 0.2, 0.4]  # not the default
    never = [t for t in ax.texts if t.get_gid() == "never"]
    assert len(never) == 1 and "never completed" in never[0].get_text()
    assert ax.get_xscale() == "linear"
    assert figures.fig_designs_rms(pts, order=["b", "a"]).axes[0].get_yticklabels()[0] \
        .get_text() == "a (n=3 of 4)"


def _commit(run_dir, tables: dict, record: dict):
    from stppc.store import commit as store

    staging = store.Staging(run_dir, None)
    for name, df in tables.items():
        staging.write_parquet(df, name)
    staging.commit(record)


def test_designs_figures_drawn_from_parquet_or_skipped(tmp_path):
    """The figures stage draws both designs figures from the compare and robustness tables
    (each design's run found by its ``run`` in designs.parquet) and skips them, with a reason,
    when a table is absent."""
    from stppc.stages.figures import draw

    _, missing = draw(tmp_path / "empty")
    assert "compare/design_trajectories.parquet" in missing["extra_designs_tracking"]
    assert "robustness_design_points" in missing["extra_designs_rms"]

    res = tmp_path / "results"
    tracks, sing = design_tracks()
    runs = {"stppc": "stppc", "ptftc": "baseline"}
    rows, main, extra = [], [], []
    for name in DESIGNS:
        run = runs.get(name, f"design[{name}]")
        ctrl, _, var = name.partition("[")
        tab = tracks[name].copy()
        tab.insert(0, "run", run)
        tab.insert(1, "controller", ctrl)
        tab.insert(2, "variant", var.rstrip("]") or ("default" if name in runs else "design"))
        (main if name in runs else extra).append(tab)
        rows.append({"design": ctrl, "label": name, "run": run, "metric": "singularity_time",
                     "value": np.nan if sing[name] is None else sing[name], "unit": "s",
                     "aggregate": "run"})
    _commit(res / "compare", {"trajectories.parquet": pd.concat(main),
                              "design_trajectories.parquet": pd.concat(extra),
                              "designs.parquet": pd.DataFrame(rows)},
            {"config": {"plant": {"kind": "pendulum"}, "solver": {"t_end": 2.0},
                        "saturation": {"u_min": -20.0, "u_max": 20.0}}})
    pts = pd.DataFrame({"sample": [0, 0], "design": ["sobol"] * 2, "controller": ["awbs", "stppc"],
                        "completes": [False, True], "rms": [np.nan, 0.1]})
    _commit(res / "robustness", {"robustness_design_points.parquet": pts}, {})
    figs, missing = draw(res)
    assert "extra_designs_tracking" not in missing and "extra_designs_rms" not in missing
    tr = figs["extra_designs_tracking"]
    assert [ax.get_title(loc="left").split(":")[0] for ax in tr.axes] == DESIGNS
    assert [gid_count(a, "singularity") > 0 for a in tr.axes] == \
        [sing[n] is not None for n in DESIGNS]
    ticks = [t.get_text() for t in figs["extra_designs_rms"].axes[0].get_yticklabels()]
    assert ticks == ["awbs (n=0 of 1)", "stppc (n=1 of 1)"]  # DESIGNS order, top first
