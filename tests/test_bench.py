"""Smoke test of the benchmark machinery on tiny sizes (no timed assertions)."""

import numpy as np
import pandas as pd
import pytest

from stppc.analysis import bench
from stppc.config.scenario import build_problem
from stppc.engine import kernel as engine
from stppc.model import performance


def test_counter_counts_the_part_functions_own_code():
    counted = bench._counting_version(performance.barrier_transform, {})
    bench.Counted.tally = bench.Counter()
    s = counted(bench.Counted(0.1), bench.Counted(0.5), bench.Counted(2.0), bench.Counted(3.0))
    # eta = T zeta; P_l P_u zeta / ((P_l + eta)(P_u - eta))
    assert dict(bench.Counted.tally) == {"mul": 4, "add": 2, "div": 1}
    np.testing.assert_allclose(s, performance.barrier_transform(0.1, 0.5, 2.0, 3.0), rtol=1e-15)


def test_counted_rhs_is_the_compiled_rhs(paper_cfg):
    p = build_problem(paper_cfg)
    ops = bench.count_operations(p, t=1.0)
    dX = np.empty_like(ops["X"])
    engine.closed_loop_rhs(1.0, ops["X"], dX, np.empty((1, 1)), False, *p.args(0),
                           np.zeros((4, p.order)))
    np.testing.assert_allclose(ops["dX"], dX, rtol=1e-12, atol=1e-12)
    assert ops["per_agent"]["div"] > 0 and ops["per_agent"]["sin"] >= 1
    assert ops["per_time"]["sin"] >= 1  # the leader, at least


def test_bench_tiny_writes_every_case(paper_cfg, tmp_path, monkeypatch):
    from stppc.analysis.peers import jax_loop

    # the JAX peer runs in tests/test_peers.py, in a child: JAX's threads in this process
    # would make the forks of later tests unsafe
    monkeypatch.setattr(jax_loop, "available", lambda: "not in this test")
    df = bench.run_benchmarks(paper_cfg, bench.Sizes.tiny(), progress=lambda s: None)
    assert df.loc[df["case"] == "peer_jax", "parameter"].tolist() == ["skipped"]
    assert list(df.columns) == bench.COLUMNS
    assert {"paper_run", "batch", "scale_N", "scale_n", "limit", "context"} <= set(df["case"])
    run = df[(df["case"] == "paper_run") & (df["parameter"] == "time_per_run")].iloc[0]
    assert run["value"] > 0 and np.isclose(run["ratio"], run["reference_value"] / run["value"])
    thr = df[(df["case"] == "batch") & (df["parameter"] == "throughput")]
    assert sorted(thr["B"]) == [1.0, 2.0] and (thr["value"] > 0).all()
    cost = df[(df["case"] == "scale_n") & (df["parameter"] == "cost_per_agent_step")]
    assert list(cost["n"]) == [2.0, 3.0] and cost["setting"].str.contains(r"\[ok\]").all()
    bound = df[df["parameter"].str.startswith("engine_vs_")]
    assert len(bound) and (bound["ratio"] > 0).all()
    fig = bench.scaling_figure(df)
    assert len(fig.axes) == 3 and all(ax.lines for ax in fig.axes)
    text = bench.format_table(df)
    assert "time_per_run" in text and "throughput" in text
    run_bound = df[df["parameter"] == "paper_run_scalar_bound"]
    assert len(run_bound) == 1 and run_bound["value"].iloc[0] > 0
    # the tiny sizes have no batch of 256 or 4096: only the other targets are judged
    judged = set(df.loc[df["case"] == "target", "parameter"])
    assert "speed target: paper run <= 40 ms" in judged and not any("batch" in j for j in judged)


def test_target_rows_compare_the_measured_figure_with_the_bound():
    def table(t_run, ratio, rate):
        return pd.DataFrame([
            bench._row("paper_run", "time_per_run", t_run, "s", ratio=ratio),
            bench._row("batch", "throughput", rate, "runs/min", B=256, threads=2),
            bench._row("batch", "throughput", 99.0, "runs/min", B=256, threads=1),
        ], columns=bench.COLUMNS)

    def verdicts(df):
        t = bench.target_rows(df)
        return dict(zip(t["parameter"], t["value"]))

    v = verdicts(table(0.030, 61.0, 3100.0))
    assert v["speed target: paper run <= 40 ms"] == 1.0
    assert v["speed target: paper run >= 60x LSODA"] == 1.0
    assert v["speed target: batch of 256 >= 3,000 runs/min"] == 1.0  # the 2-thread row is judged
    assert v["stretch target: paper run <= 20 ms"] == 0.0
    v = verdicts(table(0.041, 59.0, 2999.0))
    assert set(v.values()) == {0.0}


def test_main_writes_parquet(tmp_path, monkeypatch, paper_cfg):
    monkeypatch.setattr(bench, "_paper_config", lambda: paper_cfg)
    monkeypatch.setattr(bench, "run_benchmarks", lambda cfg, sizes, progress: pd.DataFrame(
        [bench._row("paper_run", "time_per_run", 1.0, "s")], columns=bench.COLUMNS))
    out = tmp_path / "bench.parquet"
    assert bench.main(["--tiny", "--out", str(out)]) == 0
    back = pd.read_parquet(out)
    assert list(back.columns) == bench.COLUMNS and back["value"].iloc[0] == 1.0


@pytest.mark.parametrize("n", [2, 5])
def test_chain_config_builds_for_any_order(paper_cfg, n):
    p = build_problem(bench.chain_config(paper_cfg, n, 4, 0.6, 0.3))
    assert p.order == n and p.n_agents == 4
