"""``python -m stppc.runs``: list with filters, show a record, compare metrics with a tolerance."""

import copy
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from stppc import io, runs, tracking

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def three_runs(cfg, tmp_path):
    """Three finished runs: a, b (u_max 25, metrics off by 1e-9 and 10 %), c (ptftc, singular)."""
    specs = {
        "a": ({}, "ok", {"max_abs_zeta_after_T_b": 0.2, "sat_fraction": 0.10}),
        "b": ({"saturation": {"u_max": 25.0}}, "ok",
              {"max_abs_zeta_after_T_b": 0.2 * (1 + 1e-9), "sat_fraction": 0.11}),
        "c": ({"controller": {"name": "ptftc"}}, "singular",
              {"max_abs_zeta_after_T_b": None, "sat_fraction": 0.5}),
    }
    hashes = {}
    for name, (change, status, metrics) in specs.items():
        c = copy.deepcopy(cfg)
        for group, values in change.items():
            c[group].update(values)
        rec = tracking.run_record(c, "simulate", status, tracking.Timer(),
                                  extra={"metrics": metrics,
                                         "event_time": 6.5 if status == "singular" else None})
        io.write_json(rec, tmp_path / name / "run.json")
        hashes[name] = rec["config_hash"]
    return tmp_path, hashes


def _cli(capsys, root, *argv):
    rc = runs.main(["--root", str(root), *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_list_filters_on_status_controller_and_config_keys(three_runs, capsys):
    root, hashes = three_runs
    rc, out, _ = _cli(capsys, root, "list")
    assert rc == 0 and "3 run(s)" in out and "saturation.u_max" in out  # the varying key
    rc, out, _ = _cli(capsys, root, "list", "--where", "saturation.u_max=25")
    assert "1 run(s)" in out and hashes["b"][:8] in out and hashes["a"][:8] not in out
    rc, out, _ = _cli(capsys, root, "list", "--status", "singular")
    assert "1 run(s)" in out and hashes["c"][:8] in out
    rc, out, _ = _cli(capsys, root, "list", "--controller", "stppc", "--where",
                      "controller.c=[52,58]")
    assert "2 run(s)" in out
    rc, _, err = _cli(capsys, root, "list", "--where", "no.such.key=1")
    assert rc == runs.EXIT_NOT_FOUND and "no.such.key" in err


def test_show_by_directory_or_hash_prefix(three_runs, capsys):
    root, hashes = three_runs
    rc, by_dir, _ = _cli(capsys, root, "show", str(root / "c"))
    rc2, by_hash, _ = _cli(capsys, root, "show", hashes["c"][:10])
    assert rc == rc2 == 0 and by_dir == by_hash
    assert "singular at t=6.5 s" in by_dir and hashes["c"] in by_dir
    assert "sat_fraction" in by_dir
    rc, _, err = _cli(capsys, root, "show", "0123456789abcdef")
    assert rc == runs.EXIT_NOT_FOUND and "no run" in err


def test_ambiguous_prefix_is_an_error_and_a_repeated_config_resolves_to_latest(
        three_runs, capsys):
    root, hashes = three_runs
    two = pd.DataFrame({"run_dir": ["/x", "/y"], "config_hash": ["ab12" + "0" * 60,
                                                                 "ab34" + "0" * 60],
                        "end": ["1", "2"]})
    with pytest.raises(runs.RunNotFound, match="ambiguous: 2 configs"):
        runs.resolve(two, "ab")
    assert runs.resolve(two, "ab3")["run_dir"] == "/y"
    rec = io.read_json(root / "a" / "run.json")
    io.write_json({**rec, "end": "2999-01-01T00:00:00+00:00"}, root / "a2" / "run.json")
    rc, out, err = _cli(capsys, root, "show", hashes["a"][:12])
    assert rc == 0 and "a2" in out.splitlines()[0] and "2 runs have config" in err


def test_compare_marks_only_changes_beyond_tolerance(three_runs, capsys):
    root, hashes = three_runs
    rc, out, _ = _cli(capsys, root, "compare", str(root / "a"), hashes["b"][:8],
                      "--rtol", "1e-6")
    assert rc == 0
    rows = {ln.split()[0]: ln for ln in out.splitlines() if ln.split()}
    assert rows["sat_fraction"].rstrip().endswith("!")      # 10 % apart
    assert not rows["max_abs_zeta_after_T_b"].rstrip().endswith("!")  # 1e-9 apart
    assert "1 of 4" in out
    assert "saturation.u_max" in out.split("config differences")[1]
    rc, out, _ = _cli(capsys, root, "compare", str(root / "a"), str(root / "b"),
                      "--rtol", "0.2", "--metric", "sat_fraction")
    assert "0 of 1" in out and "!" not in out.split("\n! =")[0]


def test_compare_status_and_missing_metric_and_json(three_runs, capsys):
    root, _ = three_runs
    rc, out, _ = _cli(capsys, root, "compare", str(root / "a"), str(root / "c"), "--json")
    doc = json.loads(out)
    rows = {r[0]: r for r in doc["rows"]}
    assert rows["status"][1:] == ["ok", "singular", "changed !"]
    assert rows["max_abs_zeta_after_T_b"][2:] == ["-", "changed !"]
    assert doc["marked"] == 4  # status, event_time, zeta (missing), sat_fraction
    rc, _, err = _cli(capsys, root, "compare", str(root / "a"), str(root / "b"),
                      "--metric", "nope")
    assert rc == runs.EXIT_NOT_FOUND and "sat_fraction" in err


def test_module_entry_point(three_runs):
    root, _ = three_runs
    p = subprocess.run([sys.executable, "-m", "stppc.runs", "--root", str(root), "list"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 0 and "3 run(s)" in p.stdout
