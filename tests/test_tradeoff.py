"""Tests of stppc.analysis.tradeoff and the tradeoff stage: the Pareto front on synthetic data,
the median interval, the tunings and points, a small stage run (tables, record, the paper
tuning flagged, the points those of the robustness stage), and bad input (one line, nothing
written)."""

import math

import numpy as np
import pandas as pd
import pytest

from stppc.analysis import robustness as rob
from stppc.analysis import tradeoff as tr
from stppc.errors import ConfigError
from stppc.store import io
from tests.stage_configs import compose_stage, run_cli

pytestmark = [pytest.mark.cli]


def compose_tradeoff(overrides=()) -> dict:
    import pipelines.tradeoff  # noqa: F401  (registers tradeoff_schema)

    return compose_stage("tradeoff", overrides)


# ----------------------------------------------------------------------------- pareto
def _table(rows):
    return pd.DataFrame(rows, columns=["completion", "rms_median", "halfwidth_median"])


@pytest.mark.unit
def test_pareto_keeps_exactly_the_undominated_rows():
    t = _table([
        (1.0, 0.10, 5.0),   # 0: front (best completion, best half-width)
        (1.0, 0.20, 6.0),   # 1: dominated by 0 in every criterion
        (0.8, 0.05, 9.0),   # 2: front (best RMS)
        (0.8, 0.06, 9.0),   # 3: dominated by 2 (equal completion and half-width, worse RMS)
        (0.5, 0.05, 9.0),   # 4: dominated by 2 (worse completion, equal otherwise)
        (0.9, 0.08, 7.0),   # 5: front (a compromise none beats everywhere)
    ])
    assert tr.pareto(t).tolist() == [True, False, True, False, False, True]


@pytest.mark.unit
def test_pareto_ties_nan_and_directions():
    # equal rows do not dominate each other
    assert tr.pareto(_table([(1.0, 0.1, 1.0), (1.0, 0.1, 1.0)])).tolist() == [True, True]
    # NaN is the worst value: a tuning that never completed has no RMS and is dominated
    t = _table([(1.0, 0.1, 1.0), (0.0, math.nan, math.nan)])
    assert tr.pareto(t).tolist() == [True, False]
    # the direction matters: maximising RMS instead keeps the other row
    t = _table([(1.0, 0.1, 1.0), (1.0, 0.3, 1.0)])
    assert tr.pareto(t).tolist() == [True, False]
    assert tr.pareto(t, maximise=("completion", "rms_median"),
                     minimise=("halfwidth_median",)).tolist() == [False, True]
    # a single row and no row
    assert tr.pareto(t.iloc[:1]).tolist() == [True]
    assert tr.pareto(t.iloc[:0]).tolist() == []
    with pytest.raises(ValueError):
        tr.pareto(t, maximise=(), minimise=())


@pytest.mark.unit
def test_pareto_agrees_with_brute_force_on_random_tables():
    rng = np.random.default_rng(3)
    for _ in range(20):
        v = rng.integers(0, 4, size=(12, 3)).astype(float)  # many ties
        t = _table(v)
        got = tr.pareto(t).to_numpy()
        g = np.column_stack([-v[:, 0], v[:, 1], v[:, 2]])
        want = [not any(np.all(g[j] <= g[i]) and np.any(g[j] < g[i]) for j in range(len(g)))
                for i in range(len(g))]
        assert got.tolist() == want


@pytest.mark.unit
def test_median_interval_holds_the_median_and_is_nan_when_it_cannot():
    x = np.arange(1.0, 42.0)
    med, lo, hi = tr.median_ci(x, 0.95)
    assert med == 21.0 and lo < med < hi and lo in x and hi in x
    assert all(math.isnan(v) for v in tr.median_ci([], 0.95))
    m1 = tr.median_ci([math.nan, 2.0], 0.95)
    assert m1[0] == 2.0 and math.isnan(m1[1])


# ----------------------------------------------------------------------------- config
def test_tunings_hold_the_paper_tuning_once_flagged():
    cfg = compose_tradeoff(["tradeoff.b_l=[0.5,2.0]", "tradeoff.b_u=[2.0]"])
    t = tr.tunings(cfg, tr.settings_of(cfg))
    # the grid 0.5/2, 2/2 and the config's own 0.5/0.5 (the paper's), added and flagged
    assert list(zip(t["b_l"], t["b_u"])) == [(0.5, 2.0), (2.0, 2.0), (0.5, 0.5)]
    assert t["paper"].tolist() == [False, False, True]
    cfg = compose_tradeoff()
    t = tr.tunings(cfg, tr.settings_of(cfg))
    assert len(t) == len(tr.DEFAULT_GRID) ** 2 and int(t["paper"].sum()) == 1
    assert t.loc[t["paper"], ["b_l", "b_u"]].to_numpy().tolist() == [[0.5, 0.5]]


def test_the_points_are_the_robustness_stages():
    """Same sampling and seed: the tradeoff's points are the robustness stage's, and a
    smaller design is the first points of a larger one (the report joins on ``sample``)."""
    cfg = compose_tradeoff(["robustness.samples=8"])
    rcfg = compose_stage("robustness", ["robustness.samples=8"])
    s = rob.settings_of(rcfg)
    params = rob.parameters(s.parameters)
    pts = tr.points(cfg)
    assert [p.sample for p in pts] == [-1, *range(8)]
    for p in pts[1:]:
        q = rob.make_point(rcfg, params, p.sample, rob.SOBOL,
                           rob.unit_values(params, rob.design(params, 8, s.seed)[p.sample]),
                           s.sample_dt, s.point_mass_inertia)
        assert p.stppc == q.stppc and p.baseline == q.baseline and p.designs == q.designs
    assert np.array_equal(rob.design(params, 8, s.seed), rob.design(params, 64, s.seed)[:8])


@pytest.mark.parametrize("override, key", [
    ("tradeoff.b_l=[0.0,1.0]", "tradeoff.b_l"),
    ("tradeoff.b_u=[]", "tradeoff.b_u"),
    ("tradeoff.b_u=[1.0,1.0]", "tradeoff.b_u"),
    ("tradeoff.batch_runs=0", "tradeoff.batch_runs"),
    ("robustness.samples=6", "robustness.samples"),
    ("controller.b_l=[0.5,0.7]", "controller.b_l"),
])
def test_bad_settings_raise_a_config_error_naming_the_key(override, key):
    with pytest.raises(ConfigError) as e:
        tr.settings_of(compose_tradeoff([override]))
    assert e.value.key == key


# ----------------------------------------------------------------------------- the stage
SMALL = ["tradeoff.b_l=[0.5,5.0]", "tradeoff.b_u=[0.5]", "robustness.samples=2",
         "solver.t_end=2.0"]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tradeoff") / "run"
    r = run_cli("pipelines.tradeoff", f"out_dir={out}", *SMALL)
    assert r.returncode == 0, r.stderr
    return out, r


def test_stage_writes_the_tables_and_its_record(small_run):
    out, r = small_run
    assert r.stdout.strip().splitlines()[-1] == f"tradeoff: ok -> {out}"
    rec = io.read_json(out / "run.json")
    assert rec["stage"] == "tradeoff" and rec["status"] == "ok"
    assert set(rec["files"]) == set(tr.FILES)
    runs = pd.read_parquet(out / "tradeoff_runs.parquet")
    summ = pd.read_parquet(out / "tradeoff.parquet")
    assert list(runs.columns) == list(tr.RUN_COLUMNS)
    assert list(summ.columns) == list(tr.SUMMARY_COLUMNS)
    # 2 tunings + the other designs (tuning -1) at the default point and 2 Sobol points
    assert sorted(runs["sample"].unique()) == [-1, 0, 1]
    n_designs = runs.loc[runs["tuning"] == -1, "controller"].nunique()
    assert n_designs >= 4 and "stppc" not in set(runs.loc[runs["tuning"] == -1, "controller"])
    assert len(runs) == 3 * (2 + n_designs)
    assert rec["n_runs"] == len(runs) and rec["n_tunings"] == 2 and rec["n_points"] == 3
    # every run's outcome is recorded, numerical failures as statuses
    assert set(runs["status"]) <= {"ok", "singular", "diverged"}
    assert (runs["completes"] == (runs["status"] == "ok")).all()
    # the criteria: completion over the 2 Sobol points, Wilson interval around it
    assert summ["n"].tolist() == [2, 2]
    for row in summ.itertuples():
        k = int(runs[(runs["tuning"] == row.tuning) & (runs["design"] == "sobol")
                     ]["completes"].sum())
        f, lo, hi = rob.proportion_ci(k, 2, 0.95, "wilson")
        assert (row.completed, row.completion) == (k, f)
        assert (row.completion_ci_low, row.completion_ci_high) == pytest.approx((lo, hi))
    assert summ["pareto"].any()
    assert rec["pareto"] and len(rec["pareto"]) == int(summ["pareto"].sum())


def test_paper_tuning_present_and_flagged(small_run):
    out, _ = small_run
    summ = pd.read_parquet(out / "tradeoff.parquet")
    runs = pd.read_parquet(out / "tradeoff_runs.parquet")
    paper = summ[summ["paper"]]
    assert len(paper) == 1 and (paper["b_l"].iloc[0], paper["b_u"].iloc[0]) == (0.5, 0.5)
    assert runs.loc[runs["paper"], "tuning"].unique().tolist() == [int(paper["tuning"].iloc[0])]
    rec = io.read_json(out / "run.json")
    assert rec["paper"]["b_l"] == 0.5 and rec["paper"]["b_u"] == 0.5
    # the paper scenario (the default point) is in every tuning's row
    assert summ["scenario_status"].notna().all()


def test_rerun_is_reused(small_run):
    out, _ = small_run
    r = run_cli("pipelines.tradeoff", f"out_dir={out}", *SMALL)
    assert r.returncode == 0 and "(reused)" in r.stdout


@pytest.mark.parametrize("override", ["tradeoff.b_l=[0.0,1.0]", "tradeoff.batch_runs=-1",
                                      "robustness.samples=3"])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, override):
    out = tmp_path / "run"
    r = run_cli("pipelines.tradeoff", f"out_dir={out}", *SMALL, override)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    assert override.split("=")[0] in lines[0]
    assert not out.exists() and not any(tmp_path.iterdir())


# ----------------------------------------------------------------------------- the report
def _synthetic_runs() -> tuple[pd.DataFrame, pd.DataFrame]:
    """runs of two tunings (the paper's completes 3 of 4 points, 2/2 all 4 and more
    accurately) and two other designs (lcppc completes points 0 and 1 only)."""
    tune = pd.DataFrame({"tuning": [0, 1], "b_l": [0.5, 2.0], "b_u": [0.5, 2.0],
                         "paper": [True, False]})
    rms = {0: [0.06, 0.05, 0.07, None], 1: [0.03, 0.02, 0.04, 0.05]}
    other = {"awbs": [0.02, 0.022, 0.024, 0.026], "lcppc": [0.025, 0.027, None, None]}
    rows = []

    def row(tuning, ctrl, b, paper, sample, value):
        done = value is not None
        rows.append({"tuning": tuning, "controller": ctrl, "b_l": b, "b_u": b, "paper": paper,
                     "sample": sample, "design": "default" if sample < 0 else "sobol",
                     "status": "ok" if done else "singular", "completes": done,
                     "inside_bounds": done, "converged": False,
                     "rms": value if done else math.nan, "rms_zeta": math.nan,
                     "halfwidth": 10.0 / (2 + tuning) if done else math.nan})

    for t in tune.itertuples():
        for s, v in zip([-1, 0, 1, 2, 3], [0.1, *rms[t.tuning]]):
            row(t.tuning, "stppc", t.b_l, t.paper, s, v)
    for ctrl, vals in other.items():
        for s, v in zip([-1, 0, 1, 2, 3], [0.02, *vals]):
            row(-1, ctrl, math.nan, False, s, v)
    runs = pd.DataFrame(rows)
    runs["every_design_completes"] = runs["sample"].map(tr.common_points(runs))
    return runs[list(tr.RUN_COLUMNS)], tr.summarise(runs, tune)


def test_summarise_counts_the_common_points_and_flags_the_front():
    runs, summ = _synthetic_runs()
    assert sorted(s for s, ok in tr.common_points(runs).items() if ok) == [-1, 0, 1]
    p, r = summ.iloc[0], summ.iloc[1]
    assert (p.completed, r.completed, p.n) == (3, 4, 4)
    assert p.rms_median == pytest.approx(0.06) and r.rms_median == pytest.approx(0.035)
    assert p.rms_common_median == pytest.approx(0.055) and r.rms_common_n == 2
    assert summ["pareto"].tolist() == [False, True] and summ["paper"].tolist() == [True, False]
    assert p.scenario_status == "ok" and p.scenario_rms == pytest.approx(0.1)


def test_report_subsection_is_computed_from_the_tables(tmp_path):
    import re

    from pipelines import reproduce
    from stppc.stages.report import report_stage
    from tests.stage_configs import commit_run

    runs, summ = _synthetic_runs()
    res, out = tmp_path / "results", tmp_path / "build" / "report.html"
    commit_run(res / "tradeoff", {"stage": "tradeoff", "status": "ok"},
               {"tradeoff_runs.parquet": runs, "tradeoff.parquet": summ})
    with reproduce.hydra_session():
        sim = reproduce.reference_config("simulate")
    commit_run(res / "simulate", {"stage": "simulate", "status": "ok", "config": sim,
                                  "overrides": []})
    report_stage(compose_stage("report", [
        f"results={res}", f"figures={tmp_path / 'figures'}", f"out={out}",
        f"bench={tmp_path / 'bench.parquet'}"]))
    page = out.read_text()
    text = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", page))
    sec = text[text.index("STPPC's own trade-off"):]
    assert 'id="tradeoff-front"' in page
    assert "2 tunings at 4 Sobol points of `tradeoff/`" in sec or \
        "2 tunings at 4 Sobol points of tradeoff/" in sec
    assert "Retuned to b_l = 2, b_u = 2, STPPC completes 4 of 4 points (the paper's tuning 3)" \
        in sec
    assert "median RMS of 0.035 against 0.06, 0.58 times the paper's" in sec
    assert "On the 2 points where every design completed" in sec
    assert "awbs 0.021" in sec.replace("`", "") and "lcppc 0.026" in sec.replace("`", "")
    assert "STPPC's is 0.055 at the paper's tuning and 0.025 retuned (on 2 of those points)" \
        in sec
    assert "the paper's not among them" in sec


def test_figures_stage_draws_the_tradeoff_figure_from_the_shown_run(tmp_path):
    """``extra_tradeoff`` from tradeoff.parquet only: the reduced run, or the full grid of
    ``make tradeoff`` when that is there; the Pareto front and the paper's tuning drawn."""
    from stppc.stages import figures as figstage
    from tests.stage_configs import commit_run

    runs, summ = _synthetic_runs()
    res = tmp_path / "results"
    figs, missing = figstage.draw(res)
    assert "extra_tradeoff" not in figs and "tradeoff" in missing["extra_tradeoff"]
    commit_run(res / "tradeoff", {"stage": "tradeoff", "status": "ok"},
               {"tradeoff.parquet": summ, "tradeoff_runs.parquet": runs})
    figs, missing = figstage.draw(res)
    assert "extra_tradeoff" in figs and "extra_tradeoff" not in missing
    gids = {a.get_gid() for ax in figs["extra_tradeoff"].axes for a in ax.get_children()}
    assert {"pareto", "paper", "tuning"} <= gids
    full = summ.assign(b_l=summ["b_l"] * 10)  # another grid in tradeoff_full/
    commit_run(res / "tradeoff_full", {"stage": "tradeoff", "status": "ok"},
               {"tradeoff.parquet": full, "tradeoff_runs.parquet": runs})
    figs, _ = figstage.draw(res)
    labels = {t.get_text() for t in figs["extra_tradeoff"].axes[0].texts}
    assert "20/2" in labels and "2/2" not in labels
