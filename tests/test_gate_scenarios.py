"""The scenario gate (stppc.analysis.gate_scenarios): the short scenarios beyond the paper one pass
against their golden file, follow the tolerance rule of stppc.analysis.gate, and a changed gain drifts."""

import copy
import math

import pytest

from stppc.analysis import gate, gate_scenarios
from stppc.store import io
from tests.stage_configs import ROOT, compose_stage

GOLDEN = ROOT / "tests" / "golden" / "scenario_metrics.json"


@pytest.fixture(scope="module")
def check_cfg():
    return compose_stage("check")


@pytest.fixture(scope="module")
def golden():
    return io.read_json(GOLDEN)


def test_scenario_check_passes_on_main(check_cfg, golden):
    table = gate_scenarios.check(check_cfg, GOLDEN)
    assert len(table) == len(golden["metrics"])
    bad = table[~table["ok"]]
    assert bad.empty, "scenario drift:\n" + gate.format_drift(table)


def test_every_scenario_is_gated(golden):
    names = {s.name for s in gate_scenarios.SCENARIOS}
    assert set(golden["scenarios"]) == names
    assert {e["run"] for e in golden["metrics"]} == names
    by = {(e["run"], e["agent"], e["metric"]): e for e in golden["metrics"]}
    # the third order exists only in chain3 (eq. 56 and the top observer channel)
    assert ("chain3", 2, "obs_nrmse_3") in by
    # the baseline stand-in runs to the end without limits (no singularity on this horizon)
    assert by[("ptftc_unsaturated", 0, "status_code")]["value"] == 0.0


def test_scenario_tolerances_follow_the_rule(golden):
    r = golden["rule"]
    assert (r["safety"], r["rel_tol"]) == (gate.SAFETY, gate.REL_TOL)
    for e in golden["metrics"]:
        sens = max(d for d in (e["delta_dt"], e["delta_ivp"]) if d is not None)
        floor = gate.TIME_FLOOR_SAMPLES * gate_scenarios.SAMPLE_DT if e["unit"] == "s" else 0.0
        assert e["abs_tol"] == pytest.approx(max(gate.SAFETY * sens, floor), rel=1e-12), e
        assert not (math.isfinite(e["value"])
                    and sens > gate.MAX_REL_SENSITIVITY * abs(e["value"])), e


def test_ten_percent_gain_change_drifts(check_cfg):
    cfg = copy.deepcopy(check_cfg)
    cfg["controller"]["c"] = [1.1 * c for c in cfg["controller"]["c"]]
    table = gate_scenarios.check(cfg, GOLDEN)
    moved = {m.split("/")[0].removeprefix("scenario ") for m in table[~table["ok"]]["metric"]}
    # every STPPC scenario but chain3 (which sets its own gains) moves; the baseline does not
    stppc_runs = {s.name for s in gate_scenarios.SCENARIOS
                  if s.of == "stppc" and "controller.c" not in s.set}
    assert stppc_runs <= moved
    assert "chain3" not in moved and "ptftc_unsaturated" not in moved


def test_every_benchmark_design_is_gated(golden):
    """Each registered design is gated on the paper scenario (status, stop time and headline
    metrics, stppc.analysis.gate) and in a short scenario it runs through (its equations over the
    whole horizon)."""
    from stppc.analysis import comparison
    from stppc.engine import layout

    paper = io.read_json(ROOT / "tests" / "golden" / "paper_metrics.json")
    design_runs = {r.name: r.controller for r in comparison.design_runs(compose_stage("compare"))}
    gated_controllers = {"stppc", "ptftc"} | set(design_runs.values())
    assert set(layout.DESIGNS) <= gated_controllers
    assert set(design_runs) <= set(paper["statuses"])
    paper_runs = {e["run"] for e in paper["metrics"]}
    assert set(design_runs) <= paper_runs
    by = {(e["run"], e["agent"], e["metric"]): e for e in golden["metrics"]}
    of = {s.of: s.name for s in gate_scenarios.SCENARIOS}
    for run in design_runs:
        assert run in of, f"no short scenario of {run}"
        assert by[(of[run], 0, "status_code")]["value"] == 0.0, f"{of[run]} did not complete"
        assert (of[run], 1, "rms_tracking_error_after_T_b") in by
