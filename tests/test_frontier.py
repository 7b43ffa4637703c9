"""The frontier stage: its statistics on synthetic data (a logistic fit that recovers a known
95 % margin, Wilson intervals against scipy), its bad input (one line naming the key, nothing
written), the chunked runner (a LocalCluster of two workers gives the tables of the
in-process run) and resuming (a study stopped between chunks computes only the chunks it had
not kept)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import special, stats

import stppc.analysis.frontier.runner as runner_mod
from stppc.analysis import frontier as fr
from stppc.errors import ConfigError
from stppc.store import osutil, tracking
from stppc.store.chunks import ChunkStore
from tests.stage_configs import compose_stage, run_cli

#: A small study: 16 points in 4 chunks of 4, 2 s of simulated time.
SMALL = ["frontier.samples=16", "frontier.chunk=4", "solver.t_end=2.0",
         "frontier.sample_dt=0.02", "frontier.feasibility_grid=201"]


@pytest.fixture(scope="module")
def small_cfg():
    return compose_stage("frontier", [*SMALL, "out_dir=unused"])


def _tables(out) -> dict:
    from stppc.store import commit

    rec = commit.verified_run(out)
    return {name: commit.read_table(out, name, rec) for name in fr.FILES}


# ----------------------------------------------------------------------------- statistics
@pytest.mark.unit
def test_logistic_fit_recovers_a_known_95_percent_margin():
    rng = np.random.default_rng(7)
    b1, m95 = 6.0, 1.5
    b0 = special.logit(0.95) - b1 * math.log(m95)
    m = rng.uniform(0.5, 3.0, 4000)
    y = rng.random(m.size) < special.expit(b0 + b1 * np.log(m))
    fit = fr.fit_logistic(m, y)
    assert fit.status == "ok"
    assert abs(fit.b1 - b1) < 4 * math.sqrt(fit.cov[1, 1])
    got, lo, hi = fr.margin_at(fit, 0.95)
    assert lo < m95 < hi and abs(got - m95) < 0.1
    t = fr.target_margin(m, y, 0.95, 0.5, 3.0)
    assert t["status"] == "reached" and t["margin"] == pytest.approx(got)


@pytest.mark.unit
def test_the_delta_interval_covers_the_true_margin_about_as_often_as_it_says():
    rng = np.random.default_rng(11)
    b1, m95 = 5.0, 1.3
    b0 = special.logit(0.95) - b1 * math.log(m95)
    cover = 0
    for _ in range(200):
        m = rng.uniform(0.5, 3.0, 400)
        y = rng.random(m.size) < special.expit(b0 + b1 * np.log(m))
        _, lo, hi = fr.margin_at(fr.fit_logistic(m, y), 0.95)
        cover += lo < m95 < hi
    assert 0.88 <= cover / 200 <= 0.99


@pytest.mark.unit
def test_target_margin_says_when_the_target_is_not_reached():
    m = np.linspace(0.5, 3.0, 50)
    assert fr.target_margin(m, np.ones(50, bool), 0.95, 0.5, 3.0)["status"] == "below range"
    assert fr.target_margin(m, np.zeros(50, bool), 0.95, 0.5, 3.0)["status"] == \
        "not reached in range"
    sep = fr.target_margin(m, m > 1.2, 0.95, 0.5, 3.0)
    assert sep["status"] == "separated" and sep["ci_low"] < 1.2 < sep["ci_high"]
    rng = np.random.default_rng(3)
    falling = rng.random(50) < special.expit(3 - 3 * m)  # fails more as the margin grows
    assert fr.target_margin(m, falling, 0.95, 0.5, 3.0)["status"] == "not reached in range"
    slow = rng.random(50) < special.expit(-2 + 0.5 * np.log(m))  # 95 % far beyond 3
    assert fr.target_margin(m, slow, 0.95, 0.5, 3.0)["status"] == "not reached in range"


@pytest.mark.unit
def test_binned_fractions_carry_the_wilson_interval_of_scipy():
    rng = np.random.default_rng(5)
    m = rng.uniform(0.5, 3.0, 300)
    y = rng.random(300) < 0.3 + 0.2 * (m > 1.5)
    edges = fr.bin_edges(0.5, 3.0, 5)
    rows = fr.binned(m, y, edges)
    assert sum(r["n"] for r in rows) == 300
    for r in rows:
        sel = (m >= r["margin_low"]) & ((m < r["margin_high"]) | (r["margin_high"] == 3.0))
        assert r["n"] == sel.sum() and r["holds"] == y[sel].sum()
        ci = stats.binomtest(int(r["holds"]), int(r["n"])).proportion_ci(method="wilson")
        assert (r["ci_low"], r["ci_high"]) == pytest.approx((ci.low, ci.high), abs=1e-12)


@pytest.mark.unit
@pytest.mark.parametrize("override, key", [
    ("frontier.samples=100", "frontier.samples"),
    ("frontier.runner=spark", "frontier.runner"),
    ("frontier.margin.low=-1.0", "frontier.margin.low"),
    ("frontier.scheduler=localhost", "frontier.scheduler"),
    ("frontier.chunk=0", "frontier.chunk"),
    ("frontier.target=1.5", "frontier.target"),
    ("frontier.parameters.F_inf.kind=normal", "frontier.parameters.F_inf.kind"),
    ("frontier.unknowns.mass.low=3.0", "frontier.unknowns.mass.low"),
])
def test_bad_settings_name_the_key(override, key):
    cfg = compose_stage("frontier", [override, "out_dir=unused"])
    with pytest.raises(ConfigError) as e:
        fr.frontier_parameters(cfg, fr.settings_of(cfg))
    assert e.value.key == key


@pytest.mark.cli
@pytest.mark.timeout(300)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "frontier"
    r = run_cli("pipelines.frontier", "frontier.runner=spark", f"out_dir={out}")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "frontier.runner" in lines[0] and "spark" in lines[0], r.stderr
    assert not out.exists() and not any(tmp_path.iterdir())


# ----------------------------------------------------------------------------- the study
@pytest.mark.unit
def test_points_are_every_design_at_every_point_with_their_margins(small_cfg):
    from stppc.designs import BENCHMARKED

    s = fr.settings_of(small_cfg)
    params = fr.frontier_parameters(small_cfg, s)
    assert {"d2_amplitude", "F_inf", "mass"} <= {p.name for p in params}
    assert not any(p.key in fr.LIMIT_KEYS for p in params)
    df = fr.run_chunk(small_cfg, 1)
    assert sorted(set(df["sample"])) == list(fr.chunk_samples(s, 1))
    labels = set(df["controller"])
    assert set(BENCHMARKED) <= labels
    first = df.drop_duplicates("sample")
    np.testing.assert_allclose(first["u_max"], first["margin_upper"] * first["peak_demand"])
    np.testing.assert_allclose(-first["u_min"], first["margin_lower"] * first["peak_demand"])
    np.testing.assert_allclose(first["margin"], np.minimum(first["margin_upper"],
                                                           first["margin_lower"]))
    assert first["margin"].between(s.margin.low, s.margin.high).all()
    # the peak of the leader's demand of the default pendulum (stppc.analysis.demand)
    assert first["peak_demand"].between(2.0, 200.0).all()
    assert df.loc[df["controller"] == "funnel", "funnel_feasible"].notna().all()
    assert (df["completes"] == (df["status"] == "ok")).all()


@pytest.mark.timeout(600)
def test_dask_local_cluster_gives_the_tables_of_the_in_process_run(small_cfg, tmp_path):
    from dask.distributed import Client, LocalCluster

    from stppc.stages.frontier import frontier_stage

    local = frontier_stage({**small_cfg, "out_dir": str(tmp_path / "local")},
                           tmp_path / "local")
    cfg = {**small_cfg, "frontier": {**small_cfg["frontier"], "runner": "dask",
                                     "processes": False}}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        remote = frontier_stage({**cfg, "out_dir": str(tmp_path / "dask")}, tmp_path / "dask",
                                client=client)
        assert len(client.scheduler_info()["workers"]) == 2
    assert local["chunks"]["computed"] == remote["chunks"]["computed"] == 4
    a, b = _tables(tmp_path / "local"), _tables(tmp_path / "dask")
    for name in fr.FILES:
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True)
    assert len(a[fr.POINTS_FILE]) == 16 * a[fr.POINTS_FILE]["controller"].nunique()
    # the committed run's chunks are gone
    assert not any((tmp_path / ".local.stppc").rglob("chunk-*.parquet"))


@pytest.mark.faults
@pytest.mark.timeout(600)
def test_a_study_stopped_between_chunks_resumes_without_recomputing_them(
        small_cfg, tmp_path, monkeypatch):
    from stppc.stages.frontier import chunk_key, frontier_stage

    computed = []
    real = runner_mod.run_chunk

    def counting(cfg, k, *a):
        computed.append(k)
        return real(cfg, k, *a)

    monkeypatch.setattr(runner_mod, "run_chunk", counting)
    out = tmp_path / "frontier"
    cfg = {**small_cfg, "out_dir": str(out)}
    # the third chunk's write fails (a full disk): two chunks are kept, nothing committed
    osutil.reset_fault_count()
    monkeypatch.setenv("STPPC_FAULT", "enospc@3:chunk-")
    with pytest.raises(tracking.StageFailed):
        frontier_stage(cfg, out)
    monkeypatch.delenv("STPPC_FAULT")
    assert not (out / "run.json").exists()
    kept = ChunkStore(out, chunk_key(cfg)).finished(range(4))
    assert kept == [0, 1] and computed == [0, 1, 2]
    computed.clear()
    rec = frontier_stage(cfg, out)
    assert computed == [2, 3]
    assert rec["chunks"] == {"total": 4, "computed": 2, "reused": 2, "key": chunk_key(cfg)}
    # the same tables as a study that was never stopped
    ref = tmp_path / "ref"
    frontier_stage({**cfg, "out_dir": str(ref)}, ref)
    a, b = _tables(out), _tables(ref)
    for name in fr.FILES:
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True)
    # finished: reused as a whole, nothing computed
    computed.clear()
    assert frontier_stage(cfg, out)["reused"] and computed == []


@pytest.mark.unit
def test_a_damaged_or_foreign_chunk_is_computed_again(tmp_path):
    store = ChunkStore(tmp_path / "run", "abc")
    for k in range(3):
        store.write(k, pd.DataFrame({"x": [float(k)]}))
    assert store.finished(range(4)) == [0, 1, 2]
    store.path(1).write_bytes(store.path(1).read_bytes()[:-20])  # truncated
    other = ChunkStore(tmp_path / "run", "def")
    other.write(2, pd.DataFrame({"x": [9.0]}))
    other.path(2).replace(store.path(2))  # another computation's chunk under this name
    assert store.finished(range(4)) == [0]
    assert store.read(0)["x"].tolist() == [0.0]
    assert other.dir.is_dir() and store.open() and not other.dir.exists()
    store.clear()
    assert not store.dir.exists()


def test_frontier_figure_from_the_tables(small_cfg, tmp_path):
    from stppc.stages.frontier import frontier_stage
    from stppc.viz.figures import fig_frontier

    frontier_stage({**small_cfg, "out_dir": str(tmp_path / "f")}, tmp_path / "f")
    t = _tables(tmp_path / "f")
    curves, margins = t[fr.CURVES_FILE], t[fr.MARGINS_FILE]
    fig = fig_frontier(curves, margins)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == curves["controller"].nunique()
    for ax in axes:
        gids = {a.get_gid() for a in ax.get_children()}
        assert "binned" in gids and "demand" in gids
    reached = margins[(margins["outcome"] == "completes") & (margins["status"] == "reached")]
    marked = sum(any(a.get_gid() == "target_margin" for a in ax.get_children())
                 for ax in axes)
    assert marked == len(reached)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_report_section_is_computed_from_the_frontier_tables(small_cfg, tmp_path):
    """The report's section "Where each design works": its table and sentences from
    frontier_margins.parquet and frontier_points.parquet of the result set (no figures run:
    the figure is said to be missing)."""
    import re

    from stppc.stages.frontier import frontier_stage
    from stppc.stages.report import report_stage
    from tests.stage_configs import commit_run

    res, out = tmp_path / "results", tmp_path / "build" / "report.html"
    commit_run(res / "simulate", {"stage": "simulate", "status": "ok",
                                  "config": compose_stage("config", ["out_dir=x"]),
                                  "overrides": []})
    frontier_stage({**small_cfg, "out_dir": str(res / "frontier")}, res / "frontier")
    report_stage(compose_stage("report", [
        f"results={res}", f"figures={tmp_path / 'figures'}", f"out={out}",
        f"bench={tmp_path / 'bench.parquet'}"]))
    page = out.read_text()
    assert "Where each design works" in page and 'id="frontier-margins"' in page
    text = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", page[page.index("Where each design"):]))
    t = _tables(res / "frontier")
    m = t[fr.MARGINS_FILE]
    done = m[m["outcome"] == "completes"]
    for r in done.itertuples():
        assert f"{r.holds_above_1} of {r.n_above_1}" in text, r.controller
    fu = t[fr.POINTS_FILE].query("controller == 'funnel'")
    feas = int(fu["funnel_feasible"].astype(bool).sum())
    assert f"condition holds at {feas} of {len(fu)} points" in text
    assert "16 Sobol points" in text


@pytest.mark.unit
def test_the_full_study_is_the_one_shown_when_it_is_there(tmp_path):
    from stppc.store import commit

    res = tmp_path / "results"
    assert commit.frontier_run(res) is None
    for name in ("frontier", "frontier_full"):
        staging = commit.Staging(res / name, None)
        staging.write_parquet(pd.DataFrame({"x": [1.0]}), "frontier_margins.parquet")
        staging.commit({"stage": "frontier", "status": "ok"})
    assert commit.frontier_run(res) == res / "frontier_full"
    (res / "frontier_full" / "frontier_margins.parquet").write_bytes(b"damaged")
    with pytest.raises(commit.RunDamaged):  # never passed over for the reduced one
        commit.frontier_run(res)


@pytest.mark.unit
def test_a_curve_that_levels_off_below_the_target_never_reaches_it():
    rng = np.random.default_rng(13)
    m = rng.uniform(0.5, 3.0, 4000)
    y = rng.random(m.size) < 0.75 * special.expit(-1.0 + 10.0 * np.log(m))
    fit = fr.fit_logistic(m, y)
    assert fit.ceiling_fitted and abs(fit.c - 0.75) < 0.03
    lo, hi = fit.ceiling_ci()
    assert lo < 0.75 < hi
    t = fr.target_margin(m, y, 0.95, 0.5, 3.0)
    assert t["status"] == "not reached in range" and t["ceiling"] == pytest.approx(fit.c)
    # the plain curve would claim it: it must reach 1, so it stretches to do so
    plain = fr.fit_logistic(m, y, ceiling=False)
    assert math.isfinite(fr.margin_at(plain, 0.95)[0])
    # a curve without a ceiling is not given one
    y1 = rng.random(m.size) < special.expit(-1.0 + 10.0 * np.log(m))
    assert not fr.fit_logistic(m, y1).ceiling_fitted
