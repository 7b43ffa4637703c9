import copy
import math

import pytest

from stppc import comparison, gate, io
from tests.stage_configs import ROOT, compose_stage, run_module

GOLDEN = ROOT / "tests" / "golden" / "paper_metrics.json"


@pytest.fixture(scope="module")
def check_cfg():
    return compose_stage("check")


def _failing(table):
    return table[~table["ok"]]


def test_check_passes_on_main(check_cfg):
    golden = gate.read_golden(GOLDEN)
    table = gate.check(check_cfg, GOLDEN)
    assert len(table) == len(golden["metrics"]) + len(golden["statuses"]) + 7
    bad = _failing(table)
    assert bad.empty, "drift against the golden metrics:\n" + gate.format_drift(table)


def test_ten_percent_gain_change_fails(check_cfg):
    cfg = copy.deepcopy(check_cfg)
    cfg["controller"]["c"] = [1.1 * c for c in cfg["controller"]["c"]]
    bad = _failing(gate.check(cfg, GOLDEN))
    assert len(bad) >= 10
    assert "stppc/1/peak_abs_U_1" in set(bad["metric"])
    assert (bad["delta"] > bad["tolerance"]).all()


def test_drift_rules(check_cfg):
    comp = comparison.compute({**check_cfg, "variants": False, "claims": check_cfg["claims"]})
    m = comp.metrics.set_index(["run", "agent", "metric"])["value"]
    golden = {"statuses": {"stppc": comp.run("stppc").result.status},
              "verdicts": {"2": comp.claims.set_index("claim_id").loc[2, "verdict"],
                           "4": "no such verdict"},
              "metrics": [
                  {"run": "stppc", "agent": 1, "metric": "settling_time",
                   "value": m[("stppc", 1, "settling_time")], "abs_tol": 0.0, "rel_tol": 0.0},
                  {"run": "stppc", "agent": 1, "metric": "control_energy",
                   "value": m[("stppc", 1, "control_energy")] + 1.0, "abs_tol": 0.5,
                   "rel_tol": 0.0},
                  {"run": "stppc", "agent": 2, "metric": "control_energy",
                   "value": m[("stppc", 2, "control_energy")] + 1.0, "abs_tol": 0.5,
                   "rel_tol": 1e-3}]}
    t = gate.drift(golden, comp).set_index("metric")
    assert t.loc["stppc status", "ok"]
    assert t.loc["claim 2 verdict", "ok"] and not t.loc["claim 4 verdict", "ok"]
    assert t.loc["stppc/1/settling_time", "ok"]  # equal (infinite or not) within 0
    assert not t.loc["stppc/1/control_energy", "ok"]  # delta 1 > 0.5
    assert t.loc["stppc/2/control_energy", "ok"]  # 1 <= 0.5 + 1e-3 * ~4000
    assert gate._delta(math.inf, math.inf) == 0.0 and gate._delta(math.inf, 1.0) == math.inf
    assert gate._delta(math.nan, math.nan) == 0.0 and gate._delta(math.nan, 1.0) == math.inf


@pytest.mark.slow
def test_golden_tolerances_follow_the_rule(check_cfg, tmp_path):
    cfg = copy.deepcopy(check_cfg)
    cfg["solver"]["t_end"] = 8.0  # still covers the baseline's singularity
    path = tmp_path / "golden.json"
    gold = gate.write_golden(cfg, path)
    assert io.read_json(path)["metrics"] == gold["metrics"]
    assert gold["statuses"] == {"stppc": "ok", "baseline": "singular"}
    for e in gold["metrics"]:
        sens = max(d for d in (e["delta_dt"], e["delta_ivp"]) if d is not None)
        assert e["abs_tol"] >= gate.SAFETY * sens
        if e["unit"] == "s":
            assert e["abs_tol"] >= gate.TIME_FLOOR_SAMPLES * cfg["solver"]["sample_dt"]
        assert e["rel_tol"] == gate.REL_TOL
    assert _failing(gate.check(cfg, path)).empty
    # the half step passes the gate it was measured against
    half = copy.deepcopy(cfg)
    half["solver"]["dt"] = 0.5 * cfg["solver"]["dt"]
    rows = gate.check(half, path)
    assert _failing(rows[rows["metric"].str.contains("/")]).empty


def test_cli_drift_table_and_exit_status():
    before = GOLDEN.read_bytes()
    p = run_module("pipelines.check", "controller.c=[57.2,63.8]")
    assert p.returncode == 1, p.stderr
    assert "DRIFT" in p.stdout
    header = next(line for line in p.stdout.splitlines() if "tolerance" in line)
    assert header.split() == ["metric", "golden", "now", "tolerance", "delta"]
    assert GOLDEN.read_bytes() == before  # only `make golden` rewrites it
    p = run_module("pipelines.check", "gate.mode=rewrite")
    assert p.returncode == 2 and "gate.mode" in p.stderr
