
import pandas as pd
import pytest

from stppc.analysis import claims, comparison
from stppc.errors import ConfigError
from stppc.stages.compare import compare_stage
from stppc.store import io, tracking
from tests.stage_configs import compose_stage, run_cli

pytestmark = [pytest.mark.cli]


@pytest.fixture(scope="module")
def compare_cfg():
    return compose_stage("compare")


@pytest.fixture(scope="module")
def stage_dir(compare_cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    rec = compare_stage({**compare_cfg, "out_dir": str(out)}, out)
    return out, rec


def test_plan_same_scenario_for_both_controllers(compare_cfg):
    runs = comparison.plan(compare_cfg)
    stppc, base = runs[0], runs[1]
    assert (stppc.name, stppc.controller) == ("stppc", "stppc")
    assert (base.name, base.controller) == ("baseline", "ptftc")
    for key in ("plant", "topology", "leader", "disturbance", "saturation", "solver",
                "scenario"):
        assert stppc.cfg[key] == base.cfg[key], key
    assert not base.cfg["controller"]["aux"] and not base.cfg["controller"]["observer"]
    assert {r.variant for r in runs[2:]} == {v.name for v in comparison.VARIANTS}
    only_main = comparison.plan({**compare_cfg, "variants": False})
    assert [r.name for r in only_main] == ["stppc", "baseline"]
    # a baseline override changes the baseline only
    tp = compose_stage("compare", ["baseline.T_p=2.0"])
    assert tp["baseline"]["T_p"] == 2.0 and tp["controller"]["T_p"] == compare_cfg["controller"]["T_p"]


def test_with_keys_sets_dotted_keys_on_a_copy(compare_cfg):
    c = comparison.with_keys(compare_cfg, {"controller.beta": 0.5, "saturation.u_max": 9.0})
    assert c["controller"]["beta"] == 0.5 and c["saturation"]["u_max"] == 9.0
    assert compare_cfg["controller"]["beta"] == 1.0


def test_stage_writes_both_controllers_metrics_and_claims(stage_dir):
    out, rec = stage_dir
    traj = io.read_parquet(out / "trajectories.parquet")
    assert list(traj.columns[:4]) == ["run", "controller", "variant", "t"]
    assert set(traj["controller"]) == {"stppc", "ptftc"}
    m = io.read_parquet(out / "metrics.parquet")
    assert list(m.columns) == ["run", "controller", "variant", "agent", "metric", "value",
                               "unit"]
    c = io.read_parquet(out / "claims.parquet")
    assert list(c.columns) == claims.COLUMNS and len(c) == 7
    # what the baseline does under the paper's saturation is recorded, whatever it is
    base = m[(m["run"] == "baseline") & (m["agent"] == 0)].set_index("metric")["value"]
    if rec["baseline_status"] == "singular":
        assert base["singularity_time"] == pytest.approx(rec["singularity_time"])
        assert base["singularity_agent"] == rec["singularity_agent"]
        t_last = traj.loc[traj["run"] == "baseline", "t"].max()
        assert t_last <= rec["singularity_time"] < t_last + 2e-3
    else:
        assert pd.isna(base["singularity_time"])
    assert rec["stppc_status"] == "ok"
    assert set(rec["verdicts"]) == {str(k) for k in range(1, 8)}


def test_record_written_last_and_reused(stage_dir, compare_cfg):
    out, rec = stage_dir
    rec_mtime = (out / tracking.RECORD_NAME).stat().st_mtime_ns
    for f in rec["files"]:
        assert (out / f).stat().st_mtime_ns <= rec_mtime
    again = compare_stage({**compare_cfg, "out_dir": str(out)}, out)
    assert again.get("reused") is True


def test_bad_input_raises_before_simulating(compare_cfg, tmp_path):
    bad = comparison.with_keys(compare_cfg, {"baseline.g_pt": 1.5})
    with pytest.raises(ConfigError, match="g_pt"):
        compare_stage(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cli_writes_stage_and_rejects_bad_input(tmp_path):
    out = tmp_path / "cmp"
    p = run_cli("pipelines.compare", f"out_dir={out}", "variants=false", "solver.t_end=2")
    assert p.returncode == 0, p.stderr
    assert {"trajectories.parquet", "metrics.parquet", "claims.parquet", "run.json"} <= {
        f.name for f in out.iterdir()}
    bad = tmp_path / "bad"
    p = run_cli("pipelines.compare", f"out_dir={bad}", "saturation.u_max=-1")
    assert p.returncode == 2
    assert "saturation.u_max" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not bad.exists()


def test_stage_writes_design_trajectories_listed_in_the_record(stage_dir, capsys):
    """The benchmark designs that are not main runs get their trajectories, with the columns of
    trajectories.parquet and the ``run`` of their designs.parquet rows; the file is in the
    record's manifest, so reuse verifies it byte for byte."""
    from stppc.store import commit as store

    out, rec = stage_dir
    main = io.read_parquet(out / "trajectories.parquet")
    dt = io.read_parquet(out / comparison.DESIGN_TRAJECTORIES_FILE)
    assert list(dt.columns) == list(main.columns)
    designs = io.read_parquet(out / "designs.parquet")
    extra = designs[~designs["run"].isin(main["run"].unique())]
    assert list(dt["run"].drop_duplicates()) == list(extra["run"].drop_duplicates())
    labels = extra.drop_duplicates("run").set_index("run")["label"]
    for (run, ctrl, var), d in dt.groupby(["run", "controller", "variant"], sort=False):
        assert comparison.design_label(comparison.Run(run, ctrl, var, {})) == labels[run]
        t_last = designs[(designs["run"] == run) & (designs["metric"] == "t_last")]["value"]
        assert d["t"].max() == pytest.approx(float(t_last.iloc[0]))
    assert comparison.DESIGN_TRAJECTORIES_FILE in rec["files"]
    assert not store.verify(out)
    from stppc.store import runs

    assert runs.main(["show", str(out)]) == 0
    files = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("files"))
    assert comparison.DESIGN_TRAJECTORIES_FILE in files.split()


def test_stage_writes_the_demand_envelope(stage_dir):
    """The compare stage's demand tables (stppc.analysis.demand) and the start-up demand of
    every main and design run, read back through the verified path."""
    from stppc.store import commit as store

    out, _ = stage_dir
    series = store.read_table(out, "demand.parquet", io.read_json(out / "run.json"))
    spans = store.read_table(out, "demand_intervals.parquet", io.read_json(out / "run.json"))
    summary = store.read_table(out, "demand_summary.parquet", io.read_json(out / "run.json"))
    assert set(series["disturbances"]) == {True, False}
    assert {"u_max", "u_min"} <= set(spans["limit"])
    start = summary[summary["scope"] == "startup"]
    assert {"stppc", "baseline", "design[lcppc]", "design[awbs]"} <= set(start["run"])
    v0 = start[(start["metric"] == "startup_v") & (start["run"] == "stppc")]
    assert len(v0) == series["agent"].nunique() and v0["value"].abs().min() > 0
