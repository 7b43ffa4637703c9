"""``python -m stppc.store.runs``: list with filters, show a record, compare metrics with a tolerance."""

import copy
import itertools
import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from stppc.store import io, runs, tracking

pytestmark = [pytest.mark.cli]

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
    assert "1 of 5" in out  # status, singularity time and agent, two metrics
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
    assert rows["singularity_time"][1:] == ["-", "6.5", "changed !"]  # older record: event_time
    assert doc["marked"] == 4  # status, singularity_time, zeta (missing), sat_fraction
    rc, _, err = _cli(capsys, root, "compare", str(root / "a"), str(root / "b"),
                      "--metric", "nope")
    assert rc == runs.EXIT_NOT_FOUND and "sat_fraction" in err


def test_module_entry_point(three_runs):
    root, _ = three_runs
    p = subprocess.run([sys.executable, "-m", "stppc.store.runs", "--root", str(root), "list"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 0 and "3 run(s)" in p.stdout


# ------------------------------------------------------------------------------------ sweeps

#: The swept values of the fake sweep: job k has u_max U[k // 2] and aux on (even k) or off.
U = [18, 20, 25, 30, 35]
HEADLINE = {"max_abs_zeta_after_T_b": 0.05, "max_tracking_error_after_T_b": 0.04,
            "min_margin_after_T_a": 1.5, "sat_fraction": 0.1, "peak_abs_u": 18.0,
            "t_last": 10.0}


def _sweep(cfg, root, name="umax", starts=None):
    """A finished 10-job multirun as ``pipelines.simulate -m saturation.u_max=18,20,25,30,35
    aux=on,off`` writes it (records, ``multirun.yaml``); the jobs finished out of order (job 7
    started before job 6). aux=off jobs are singular at t = 2 + k/10, agent 2."""
    sweep = root / name
    starts = starts or {6: 8, 7: 6}
    for k in range(10):
        c = copy.deepcopy(cfg)
        c["saturation"]["u_max"] = float(U[k // 2])
        aux = "on" if k % 2 == 0 else "off"
        c["controller"]["aux"] = aux == "on"
        singular = aux == "off"
        t_s = 2 + k / 10 if singular else None
        overrides = [f"saturation.u_max={U[k // 2]}", f"aux={aux}", "solver.t_end=10"]
        job = {"name": "simulate", "num": k, "id": f"simulate_{k}", "mode": "multirun",
               "launcher": "JoblibLauncher", "sweep_dir": str(sweep)}
        with tracking.job_context(job):
            rec = tracking.run_record(
                c, "simulate", "singular" if singular else "ok", tracking.Timer(), overrides,
                extra={"start": f"2026-01-01T00:00:{starts.get(k, k):02d}+00:00",
                       "event_time": t_s, "event_agent": 2 if singular else None,
                       "singularity_time": t_s, "singularity_agent": 2 if singular else None,
                       "metrics": {**HEADLINE, "t_last": t_s or 10.0}})
        io.write_json(rec, sweep / str(k) / "run.json")
    (sweep / "multirun.yaml").write_text(
        "hydra:\n  overrides:\n    hydra:\n    - hydra/launcher=joblib\n    task:\n"
        "    - saturation.u_max=18,20,25,30,35\n    - aux=on,off\n    - solver.t_end=10\n")
    return sweep


def _rows(out):
    """Header and data rows of a printed table (between the sweep line and the count)."""
    lines = [ln.split() for ln in out.splitlines() if ln.strip()]
    lines = [ln for ln in lines if ln[0] != "sweep" and not ln[-1].startswith("run(s)")]
    return lines[0], lines[1:]


def test_sweep_list_shows_swept_keys_outcome_and_metrics_in_job_order(cfg, tmp_path, capsys):
    sweep = _sweep(cfg, tmp_path)
    rc, out, _ = _cli(capsys, sweep, "list")
    assert rc == 0 and "10 run(s)" in out
    header, rows = _rows(out)
    # the keys as typed on the command line, then the outcome and the headline metrics
    assert header[:6] == ["job", "saturation.u_max", "aux", "status", "singularity_time",
                          "singularity_agent"]
    assert header[6:] == list(runs.HEADLINE)
    assert [r[0] for r in rows] == [str(k) for k in range(10)]  # job order, not start order
    assert [r[1] for r in rows] == [str(U[k // 2]) for k in range(10)]
    assert [r[2] for r in rows] == ["on", "off"] * 5
    assert rows[7][3:6] == ["singular", "2.7", "2"] and rows[6][3:6] == ["ok", "-", "-"]
    assert "solver.t_end" not in header  # the same in every job: not a swept key


def test_options_in_any_position(cfg, tmp_path, capsys):
    sweep = _sweep(cfg, tmp_path)
    _, after, _ = _cli(capsys, sweep, "list", "--where", "aux=off")
    rc = runs.main(["--where", "aux=off", "list", "--root", str(sweep)])
    before = capsys.readouterr().out
    assert rc == 0 and after == before and "5 run(s)" in after
    rc = runs.main(["--md", "--root", str(sweep), "list"])
    assert rc == 0 and capsys.readouterr().out.splitlines()[1].startswith("| job |")
    # options between the runs of compare
    rc, out, _ = _cli(capsys, sweep, "compare", str(sweep / "0"), "--changed", str(sweep / "2"),
                      "--rtol", "0.5", str(sweep / "4"))
    assert rc == 0 and "umax/4" in out
    with pytest.raises(SystemExit):  # an option of another command is refused
        runs.main(["--rtol", "1", "list", "--root", str(sweep)])
    assert "not an option of list" in capsys.readouterr().err


def test_where_and_columns_take_override_names_and_comparisons(cfg, tmp_path, capsys):
    sweep = _sweep(cfg, tmp_path)
    rc, out, _ = _cli(capsys, sweep, "list", "--where", "aux=off", "--where",
                      "saturation.u_max>20", "--columns", "job,aux,singularity_time")
    header, rows = _rows(out)
    assert rc == 0 and header == ["job", "aux", "singularity_time"]
    assert rows == [["5", "off", "2.5"], ["7", "off", "2.7"], ["9", "off", "2.9"]]
    rc, out, _ = _cli(capsys, sweep, "list", "--where", "job.num<=1", "--where",
                      "singularity_time>=2", "--columns", "+wall_s")
    header, rows = _rows(out)
    assert [r[0] for r in rows] == ["1"] and header[-1] == "wall_s"
    # a group choice also matches runs that did not choose the group, by what it sets
    plain = tmp_path / "plain"
    for name, aux in (("on", True), ("off", False)):
        c = copy.deepcopy(cfg)
        c["controller"]["aux"] = aux
        rec = tracking.run_record(c, "simulate", "ok", tracking.Timer(),
                                  extra={"metrics": HEADLINE})
        io.write_json(rec, plain / name / "run.json")
    rc, out, _ = _cli(capsys, plain, "list", "--where", "aux=off", "--columns", "aux")
    assert "1 run(s)" in out and "plain/off" in out and "plain/on" not in out
    rc, _, err = _cli(capsys, sweep, "list", "--where", "aux~off")
    assert rc == runs.EXIT_NOT_FOUND and "aux~off" in err


def test_compare_changed_is_one_column_per_run_and_only_what_differs(cfg, tmp_path, capsys):
    sweep = _sweep(cfg, tmp_path)
    jobs = [str(sweep / str(k)) for k in range(10)]
    rc, out, _ = _cli(capsys, sweep, "compare", *jobs, "--changed")
    assert rc == 0
    shown = out.split("\n\n")[1]
    header, *body = shown.splitlines()
    assert len(header.split()) == 1 + 10  # Metric and one column per run
    names = [ln.split()[0] for ln in body]
    assert names == ["status", "singularity_time", "singularity_agent", "t_last"]
    assert "changed" not in shown and body[0].split()[1:4] == ["ok", "singular", "!"]
    rc, out, _ = _cli(capsys, sweep, "compare", jobs[0], jobs[2], "--changed")
    assert "no metric differs" in out and "saturation.u_max" in out  # config still differs


def test_list_writes_nothing_unless_saved(three_runs, tmp_path, monkeypatch, capsys):
    root, _ = three_runs
    work = tmp_path / "work"
    (work / "results").mkdir(parents=True)
    monkeypatch.chdir(work)
    shutil.copytree(root / "a", work / "results" / "a")
    assert runs.main(["list"]) == 0 and "1 run(s)" in capsys.readouterr().out
    assert not (work / "results" / "catalog.parquet").exists()
    assert runs.main(["list", "--save"]) == 0
    assert len(io.read_parquet(work / "results" / "catalog.parquet")) == 1
    rc = runs.main(["list", "--root", str(root), "--save"])
    assert rc == runs.EXIT_NOT_FOUND and "--catalog" in capsys.readouterr().err
    assert runs.main(["list", "--root", str(root / "b"), "--root", str(root / "c"), "--save",
                      "--catalog", str(tmp_path / "c.parquet")]) == 0
    assert len(io.read_parquet(tmp_path / "c.parquet")) == 2


def test_a_root_that_is_not_there_is_an_error_not_an_empty_store(three_runs, tmp_path,
                                                                 monkeypatch, capsys):
    """A ``--root`` the user names must exist (a typo would list "0 run(s)" and exit 0); the
    default roots may be missing, as on a fresh checkout."""
    root, _ = three_runs
    for argv in (["list", "--root", str(tmp_path / "nosuch")],
                 ["list", "--root", str(root), "--root", str(tmp_path / "nosuch")]):
        assert runs.main(argv) == runs.EXIT_NOT_FOUND
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line == f"error: --root {tmp_path / 'nosuch'}: no such directory"
    monkeypatch.chdir(tmp_path)  # no results/, multirun/ or outputs/ here
    assert runs.main(["list"]) == 0 and "0 run(s)" in capsys.readouterr().out


def test_sweep_command_of_the_catalog_doc_prints_its_table(cfg, tmp_path, monkeypatch,
                                                           capsys):
    """docs/CATALOG.md shows one command and its output for a sweep; the same command on a
    sweep of the same keys prints a table of the same columns."""
    doc = (ROOT / "docs" / "CATALOG.md").read_text()
    m = re.search(r"```console\n\$ \.venv/bin/(python -m stppc\.store\.runs list[^\n]*)\n(.*?)```",
                  doc, re.DOTALL)
    assert m, "docs/CATALOG.md has no console example of `python -m stppc.store.runs list`"
    argv = shlex.split(m.group(1))[3:]
    documented = m.group(2).splitlines()
    sweep_line = next(ln for ln in documented if ln.startswith("sweep "))
    root = tmp_path / Path(sweep_line.split()[1]).parent
    _sweep(cfg, root, name=Path(sweep_line.split()[1]).name)
    monkeypatch.chdir(tmp_path)
    rc = runs.main(argv)
    out = capsys.readouterr().out
    assert rc == 0
    header = next(ln for ln in out.splitlines() if ln.startswith("job"))
    assert header.split() == next(ln for ln in documented if ln.startswith("job")).split()
    assert out.splitlines()[-1] == documented[-1] == "10 run(s)"


def test_config_hashes_of_the_catalog_doc_are_what_a_user_gets():
    """The config hashes docs/CATALOG.md prints for its sweep's jobs are those of the configs
    the sweep command composes today (a new config key changes them: the doc is updated)."""
    from stppc.config import loader

    doc = (ROOT / "docs" / "CATALOG.md").read_text()
    sweep = re.search(r"\$ \.venv/bin/python -m pipelines\.simulate -m ((?:[^\n]*\\\n)*[^\n]*)",
                      doc)[1]
    args = sweep.replace("\\", " ").split()
    swept = {k: v.split(",") for k, v in (a.split("=", 1) for a in args if "," in a)}
    fixed = [a for a in args if "," not in a and not a.startswith("hydra")]
    shown = re.findall(r"umax_t10/(\d+) \(config ([0-9a-f]{12}), ok\)", doc)
    assert len(shown) == 5, shown
    keys = list(swept)  # Hydra's basic sweeper: the last key varies fastest
    combos = [dict(zip(keys, vals)) for vals in itertools.product(*(swept[k] for k in keys))]
    for job, h in shown:
        over = [f"{k}={v}" for k, v in combos[int(job)].items()] + fixed
        assert loader.load(over, "config")["saturation"]["u_max"] == float(
            combos[int(job)]["saturation.u_max"])
        assert tracking.config_hash(loader.load(over, "config"))[:12] == h, (job, over)


def test_a_list_value_prints_the_same_typed_or_from_a_config(cfg, tmp_path, capsys):
    """A gain swept as typed (``controller.c='[52,58]'``) and the same gain in a run's config
    (``[52.0, 58.0]``, as make reproduce's runs hold it) print alike: ``[52, 58]``."""
    assert runs._fmt("[52,58]") == runs._fmt("[52.0, 58.0]") == runs._fmt([52.0, 58.0]) \
        == "[52, 58]"
    assert runs._fmt("[0.5, 1e-07]") == "[0.5, 1e-07]" and runs._fmt("[a]") == "[a]"
    sweep = tmp_path / "sweep"
    for k, gain in enumerate(("[52,58]", "[64,58]")):
        c = copy.deepcopy(cfg)
        c["controller"]["c"] = json.loads(gain)
        job = {"name": "simulate", "num": k, "id": f"simulate_{k}", "mode": "multirun",
               "launcher": "BasicLauncher", "sweep_dir": str(sweep)}
        with tracking.job_context(job):
            rec = tracking.run_record(c, "simulate", "ok", tracking.Timer(),
                                      [f"controller.c={gain}"], extra={"metrics": HEADLINE})
        io.write_json(rec, sweep / str(k) / "run.json")
    (sweep / "multirun.yaml").write_text(
        "hydra:\n  overrides:\n    task:\n    - controller.c='[52,58]','[64,58]'\n")
    _, swept, _ = _cli(capsys, sweep, "list")
    other = copy.deepcopy(cfg)
    other["controller"]["c"] = [64.0, 58.0]
    io.write_json(tracking.run_record(other, "simulate", "ok", tracking.Timer()),
                  tmp_path / "plain" / "b" / "run.json")
    io.write_json(tracking.run_record(cfg, "simulate", "ok", tracking.Timer()),
                  tmp_path / "plain" / "a" / "run.json")
    _, plain, _ = _cli(capsys, tmp_path / "plain", "list")
    assert "[52, 58]" in swept and "[64, 58]" in swept, swept
    assert "[52, 58]" in plain and "[64, 58]" in plain, plain
    assert "52.0" not in plain + swept and "[52,58]" not in plain + swept


def test_a_singularity_names_its_controller_where_it_is_not_the_runs_own(cfg, tmp_path,
                                                                         capsys):
    """A compare run's status is STPPC's and its singularity the baseline's: the listing
    says whose (``6.909 (ptftc)``); a singular run of the controller itself shows the time
    alone. Records written before ``singularity_controller`` existed are read the same way."""
    from stppc.store import catalog
    from tests.conftest import compose_plain

    cmp_cfg = compose_plain(["solver.t_end=8"], "compare")
    for name, extra in (("new", {"singularity_controller": "ptftc"}), ("old", {})):
        rec = tracking.run_record(cmp_cfg, "compare", "ok", tracking.Timer(), extra={
            "stppc_status": "ok", "baseline_status": "singular",
            "singularity_time": 6.9085, "singularity_agent": 1, **extra})
        io.write_json(rec, tmp_path / "cmp" / name / "run.json")
    c = copy.deepcopy(cfg)
    c["controller"]["name"] = "ptftc"
    io.write_json(tracking.run_record(c, "simulate", "singular", tracking.Timer(), extra={
        "singularity_time": 6.9085, "singularity_agent": 1}), tmp_path / "cmp" / "sim" / "run.json")
    df = catalog.build([tmp_path / "cmp"])
    assert df.set_index(df["run_dir"].map(lambda p: Path(p).name))[
        "singularity_controller"].to_dict() == {"new": "ptftc", "old": "ptftc", "sim": "ptftc"}
    rc, out, _ = _cli(capsys, tmp_path / "cmp", "list")
    rows = {Path(ln.split()[0]).name: ln for ln in out.splitlines()[1:] if ln.strip()}
    assert rc == 0 and "6.909 (ptftc)" in rows["new"] and "6.909 (ptftc)" in rows["old"]
    assert "6.909" in rows["sim"] and "(ptftc)" not in rows["sim"].split("ptftc", 1)[0]
    rc, out, _ = _cli(capsys, tmp_path / "cmp", "show", str(tmp_path / "cmp" / "old"))
    assert rc == 0 and "ok (singularity_time 6.9085 s, agent 1, of ptftc)" in out, out
    up = catalog.upgrade(df.drop(columns=["singularity_controller"]))
    assert list(up["singularity_controller"]) == list(df["singularity_controller"])
