"""``python -m stppc.store.runs export --mlflow URI``: every catalogued run to an MLflow
tracking store, read back with MLflow's own search; a second export adds nothing, a damaged
run is not exported, bad input is one line."""

import copy
import importlib
import json
import os
import re
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from stppc.store import commit as store
from stppc.store import io, mlflow_export, runs, tracking


class _LazyMlflow:
    """``mlflow``, imported by the first test that uses it (:func:`_needs_mlflow` skips the
    tests when it is missing): its import takes about 1.7 s, which every test worker would
    otherwise pay at collection."""

    def __getattr__(self, name):
        return getattr(importlib.import_module("mlflow"), name)


mlflow = _LazyMlflow()


@pytest.fixture(autouse=True)
def _needs_mlflow():
    """Every test here is skipped when the optional package is missing."""
    pytest.importorskip("mlflow")

pytestmark = [pytest.mark.cli]

ROOT = Path(__file__).resolve().parent.parent
#: Bytes of a PNG file (the export copies figures as they are; it never decodes them).
PNG = b"\x89PNG\r\n\x1a\n" + b"\x00" * 32


def _metrics_table(runs_=("stppc", "design[awbs]"), agents=(1, 2)) -> pd.DataFrame:
    rows = []
    for run in runs_:
        rows.append((run, "stppc", "-", 0, "completed", 1.0, "1"))
        rows += [(run, "stppc", "-", k, "max_abs_zeta_after_T_b", 0.01 * k, "rad")
                 for k in agents]
    return pd.DataFrame(rows, columns=["run", "controller", "variant", "agent", "metric",
                                       "value", "unit"])


def _commit(target, cfg, stage, status, extra=None, tables=None, png=()):
    """Commit a run the way a stage does (staging, manifest, seal): parquet ``tables``
    and PNG files ``png`` (names), the record last."""
    rec = tracking.run_record(cfg, stage, status, tracking.Timer(), extra=extra or {})
    staging = store.Staging(target, rec["config_hash"])
    for name, df in (tables or {}).items():
        staging.write_parquet(df, name)
    for name in png:
        staging.write_bytes(PNG, name)
    return staging.commit(rec)


@pytest.fixture
def three_runs(cfg, tmp_path):
    """Three committed runs under ``runs/``: a (simulate, ok, a figure), b (u_max 25, a long
    config value), c (compare: ptftc singular, verdicts, metrics.parquet)."""
    root = tmp_path / "runs"
    a = _commit(root / "a", cfg, "simulate", "ok",
                {"metrics": {"sat_fraction": 0.1, "max_abs_zeta_after_T_b": 0.2,
                             "t_last": 10.0}}, png=["fig1.png"])
    b_cfg = copy.deepcopy(cfg)
    b_cfg["saturation"]["u_max"] = 25.0
    b_cfg["notes"] = "x" * 7000  # past MLflow's limit of a param value
    b = _commit(root / "b", b_cfg, "simulate", "ok",
                {"metrics": {"sat_fraction": 0.11, "max_abs_zeta_after_T_b": None}})
    c = _commit(root / "c", cfg, "compare", "ok",
                {"metrics": {"sat_fraction": 0.12}, "verdicts": {"1": "reproduced",
                                                                 "2": "not reproduced"},
                 "singularity_time": 6.9085, "singularity_agent": 1,
                 "singularity_controller": "ptftc"},
                tables={"metrics.parquet": _metrics_table()})
    return root, {"a": a, "b": b, "c": c}


def _export(capsys, root, store_dir, *more):
    rc = runs.main(["export", "--root", str(root), "--mlflow", str(store_dir), *more])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _search(store_dir, experiment="stppc") -> pd.DataFrame:
    """``mlflow.search_runs`` of ``experiment`` in the file store ``store_dir``."""
    old = os.environ.get("MLFLOW_TRACKING_URI")
    os.environ["MLFLOW_TRACKING_URI"] = Path(store_dir).as_uri()
    try:
        return mlflow.search_runs(experiment_names=[experiment])
    finally:
        if old is None:
            os.environ.pop("MLFLOW_TRACKING_URI")
        else:
            os.environ["MLFLOW_TRACKING_URI"] = old


def _runs(store_dir, experiment="stppc") -> pd.DataFrame:
    """The MLflow runs of ``experiment``, by run directory (MLflow's own search)."""
    df = _search(store_dir, experiment)
    return df.set_index(df["tags.stppc.run_dir"].map(lambda p: Path(p).name))


def _lines(out: str) -> dict:
    """Run directory name -> what the export said of it (``logged``, ``already there``,
    ``skipped ...``), from its lines before the summary."""
    said = {}
    for ln in out.splitlines()[:-1]:
        m = re.match(r"(logged|already there|skipped)\s+(\S+?):?(?:\s|$)(.*)", ln)
        assert m, ln
        said[Path(m[2]).name] = m[1] if m[1] != "skipped" else f"skipped {m[3]}"
    return said


@pytest.fixture(autouse=True)
def _file_store(monkeypatch):
    """MLflow 3 refuses a file store unless told (the export allows it for its own calls);
    the reads of the tests here are allowed too."""
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")


def test_export_logs_params_metrics_tags_and_artifacts(three_runs, tmp_path, capsys):
    root, recs = three_runs
    store_dir = tmp_path / "mlruns"
    rc, out, err = _export(capsys, root, store_dir)
    assert rc == 0, out + err
    assert set(_lines(out).values()) == {"logged"} and len(_lines(out)) == 3, out
    assert out.splitlines()[-1].startswith("export: 3 logged, 0 already there, 0 skipped")
    df = _runs(store_dir)
    assert sorted(df.index) == ["a", "b", "c"] and set(df["status"]) == {"FINISHED"}
    a, b, c = (df.loc[k] for k in "abc")
    # tags: the record's identity and outcome
    for name, r in (("a", a), ("b", b), ("c", c)):
        rec = recs[name]
        assert r["tags.stage"] == rec["stage"] and r["tags.status"] == rec["status"]
        assert r["tags.config_hash"] == rec["config_hash"]
        assert r["tags.code_fingerprint"] == rec["code"]["fingerprint"]
        assert r["tags.git_commit"] == str(rec["code"]["git_commit"])
        assert r["tags.stppc.record_sha256"] == rec["record_sha256"]
        assert r["tags.stppc.run_key"] == mlflow_export.run_key(root / name, rec)
        assert r["tags.controller"] == "stppc"
    assert c["tags.verdict.claim1"] == "reproduced" and c["tags.verdict.claim2"] == "not reproduced"
    assert c["tags.singularity_time"] == "6.9085" and c["tags.singularity_controller"] == "ptftc"
    assert c["tags.singularity_agent"] == "1" and pd.isna(a["tags.singularity_time"])
    # params: the resolved config, dotted keys; lists as JSON; a long value cut, with a note
    assert a["params.saturation.u_max"] == json.dumps(recs["a"]["config"]["saturation"]["u_max"])
    assert b["params.saturation.u_max"] == "25.0"
    assert json.loads(a["params.controller.c"]) == recs["a"]["config"]["controller"]["c"]
    assert len(b["params.notes"]) == 6000 and b["params.notes"].endswith("config.json)")
    # metrics: the headline ones under their names, metrics.parquet by run and agent
    assert a["metrics.sat_fraction"] == 0.1 and a["metrics.t_last"] == 10.0
    assert pd.isna(b.get("metrics.max_abs_zeta_after_T_b"))  # None in the record: not logged
    assert c["metrics.stppc/completed"] == 1.0
    assert c["metrics.stppc/agent2/max_abs_zeta_after_T_b"] == pytest.approx(0.02)
    assert c["metrics.design_awbs/agent1/max_abs_zeta_after_T_b"] == pytest.approx(0.01)
    # artifacts: the record as it is, the config whole, the figures
    client = mlflow.MlflowClient(tracking_uri=store_dir.as_uri())
    for name in "abc":
        run_id = df.loc[name, "run_id"]
        got = Path(client.download_artifacts(run_id, "run.json", str(tmp_path / f"dl_{name}")))
        assert got.read_bytes() == (root / name / "run.json").read_bytes()
        cfg = json.loads(Path(client.download_artifacts(
            run_id, "config.json", str(tmp_path / f"dl_{name}"))).read_text())
        assert cfg == recs[name]["config"]
    assert [f.path for f in client.list_artifacts(a["run_id"], "figures")] == ["figures/fig1.png"]
    assert not client.list_artifacts(b["run_id"], "figures")


def test_a_second_export_adds_nothing_and_a_recomputed_run_is_new(three_runs, cfg, tmp_path,
                                                                  capsys):
    root, _ = three_runs
    store_dir = tmp_path / "mlruns"
    assert _export(capsys, root, store_dir)[0] == 0
    files = {p: p.stat().st_size for p in store_dir.rglob("*") if p.is_file()}
    rc, out, _ = _export(capsys, root, store_dir)
    assert rc == 0 and out.count("already there  ") == 3 and "0 logged" in out.splitlines()[-1]
    assert {p: p.stat().st_size for p in store_dir.rglob("*") if p.is_file()} == files
    df = _runs(store_dir)
    assert len(df) == 3
    client = mlflow.MlflowClient(tracking_uri=store_dir.as_uri())
    for run_id in df["run_id"]:
        for key in client.get_run(run_id).data.metrics:
            assert len(client.get_metric_history(run_id, key)) == 1, key
    # the same directory recomputed (a new record, a new seal): a new MLflow run
    _commit(root / "a", cfg, "simulate", "ok", {"metrics": {"sat_fraction": 0.2}})
    rc, out, _ = _export(capsys, root, store_dir)
    assert rc == 0 and "1 logged, 2 already there" in out.splitlines()[-1]
    assert len(_search(store_dir)) == 4
    # another experiment is another set of runs
    rc, out, _ = _export(capsys, root, store_dir, "--experiment", "other")
    assert rc == 0 and len(_runs(store_dir, "other")) == 3


def test_a_damaged_or_unverified_run_is_not_exported(three_runs, cfg, tmp_path, capsys):
    root, _ = three_runs
    table = root / "c" / "metrics.parquet"
    data = bytearray(table.read_bytes())
    data[len(data) // 2] ^= 0xFF  # a byte of the table altered after the commit
    table.write_bytes(bytes(data))
    store.forget_digests()
    legacy = tracking.run_record(cfg, "simulate", "ok", tracking.Timer())
    assert "record_sha256" not in legacy
    io.write_json(legacy, root / "old" / "run.json")  # no seal, no manifest: unverified
    store_dir = tmp_path / "mlruns"
    rc, out, _ = _export(capsys, root, store_dir)
    assert rc == runs.EXIT_DAMAGED
    said = _lines(out)
    skipped = {k: v for k, v in said.items() if v.startswith("skipped")}
    assert set(skipped) == {"c", "old"} and said["a"] == said["b"] == "logged", out
    assert "metrics.parquet" in skipped["c"] and "does not verify" in skipped["c"]
    assert "without checksums" in skipped["old"]
    assert "2 logged, 0 already there, 2 skipped" in out.splitlines()[-1]
    assert sorted(_runs(store_dir).index) == ["a", "b"]


def test_bad_input_is_one_line_and_writes_nothing(three_runs, tmp_path, capsys, monkeypatch):
    root, _ = three_runs
    store_dir = tmp_path / "mlruns"

    def one_line(rc, err, *words):
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert rc == runs.EXIT_NOT_FOUND and len(lines) == 1, err
        assert lines[0].startswith("error: ") and all(w in lines[0] for w in words), lines

    rc, _, err = _export(capsys, root, "http://127.0.0.1:9")  # nothing listens there
    one_line(rc, err, "unreachable", "127.0.0.1:9")
    (tmp_path / "a_file").write_text("x")
    rc, _, err = _export(capsys, root, tmp_path / "a_file")
    one_line(rc, err, "is a file")
    (tmp_path / "other" / "x").mkdir(parents=True)
    rc, _, err = _export(capsys, root, tmp_path / "other")
    one_line(rc, err, "not an MLflow file store")
    assert [p.name for p in (tmp_path / "other").iterdir()] == ["x"]
    rc = runs.main(["export", "--root", str(root)])
    one_line(rc, capsys.readouterr().err, "--mlflow")
    with monkeypatch.context() as m:  # the optional package not installed
        for name in [n for n in sys.modules if n == "mlflow" or n.startswith("mlflow.")]:
            m.setitem(sys.modules, name, None)
        rc, _, err = _export(capsys, root, store_dir)
        one_line(rc, err, mlflow_export.INSTALL_HINT)
    assert not store_dir.exists()
    # no runs at all: nothing to create
    (tmp_path / "empty").mkdir()
    rc, out, _ = _export(capsys, tmp_path / "empty", store_dir)
    assert rc == 0 and "no runs" in out and not store_dir.exists()


@pytest.mark.timeout(1200)
def test_a_real_compare_run_exports_its_metrics_table_and_verdicts(tmp_path):
    """A compare stage run as a user runs it (short horizon), then the export command line:
    the run's metrics.parquet, verdicts and headline metrics in MLflow."""
    from tests.stage_configs import run_cli

    out_dir = tmp_path / "results" / "compare"
    p = run_cli("pipelines.compare", f"out_dir={out_dir}", "solver.t_end=1", "designs=false")
    assert p.returncode == 0, p.stderr[-3000:]
    rec = store.verified_run(out_dir)
    store_dir = tmp_path / "mlruns"
    t0 = time.perf_counter()
    p = run_cli("stppc.store.runs", "export", "--root", str(tmp_path / "results"), "--mlflow",
                f"file:{store_dir}", cwd=tmp_path)
    wall = time.perf_counter() - t0
    assert p.returncode == 0, p.stderr
    assert "1 logged" in p.stdout.splitlines()[-1], p.stdout
    df = _search(store_dir)
    assert len(df) == 1, wall
    r = df.iloc[0]
    assert r["tags.stage"] == "compare" and r["tags.mlflow.runName"] == "results/compare"
    table = store.read_table(out_dir, "metrics.parquet", rec)
    head = table[(table["agent"] == 0)].iloc[0]
    key = f"metrics.{mlflow_export.metric_key(head['run'], head['metric'])}"
    assert r[key] == pytest.approx(float(head["value"]), nan_ok=True)
    # every row of the table that has a value, and the headline metrics
    want = {mlflow_export.metric_key(run, metric) if agent == 0 else
            mlflow_export.metric_key(run, f"agent{agent}", metric)
            for run, agent, metric, value in zip(table["run"], table["agent"], table["metric"],
                                                 table["value"]) if pd.notna(value)}
    want |= {k for k, v in rec["metrics"].items() if v is not None}
    assert {c[len("metrics."):] for c in df.columns
            if c.startswith("metrics.") and pd.notna(r[c])} == want
    for k, verdict in rec["verdicts"].items():
        assert r[f"tags.verdict.claim{k}"] == verdict
    for name, value in rec["metrics"].items():
        if value is not None:
            assert r[f"metrics.{name}"] == pytest.approx(value)
    again = run_cli("stppc.store.runs", "export", "--root", str(tmp_path / "results"),
                    "--mlflow", f"file:{store_dir}", cwd=tmp_path)
    assert again.returncode == 0 and "1 already there" in again.stdout.splitlines()[-1]


def test_a_run_whose_every_attempt_failed_is_exported_as_failed(cfg, tmp_path, capsys):
    """A run directory with failed attempts only is in the catalog (status failed, its latest
    attempt's sealed record): an MLflow run of status FAILED with the error; an attempt
    record edited after it was written is not exported."""
    root = tmp_path / "runs"
    for name in ("f", "g"):
        rec = tracking.run_record(cfg, "simulate", "failed", tracking.Timer(),
                                  extra={"error": f"ValueError: boom {name}"})
        store.record_attempt(root / name, rec)
    edited = store.attempts(root / "g")[-1]
    io.write_json({**io.read_json(edited), "error": "edited"}, edited)
    store_dir = tmp_path / "mlruns"
    rc, out, _ = _export(capsys, root, store_dir)
    said = _lines(out)
    assert rc == runs.EXIT_DAMAGED and said["f"] == "logged", out
    assert said["g"].startswith("skipped") and "seal differs" in said["g"]
    r = _runs(store_dir).loc["f"]
    assert r["status"] == "FAILED" and r["tags.status"] == "failed"
    assert r["tags.error"] == "ValueError: boom f"
    client = mlflow.MlflowClient(tracking_uri=store_dir.as_uri())
    got = Path(client.download_artifacts(r["run_id"], "run.json", str(tmp_path / "dl")))
    assert got.read_bytes() == store.attempts(root / "f")[-1].read_bytes()
    rc, out, _ = _export(capsys, root, store_dir)
    assert _lines(out)["f"] == "already there"


def test_a_store_failing_half_way_leaves_no_half_run(three_runs, tmp_path, capsys, monkeypatch):
    """The store fails while the second run's artifacts are logged: one line, exit 2, that
    MLflow run deleted (the first is complete); the next export logs the rest."""
    root, _ = three_runs
    store_dir = tmp_path / "mlruns"
    real = mlflow.MlflowClient.log_artifact
    calls = []

    def failing(self, run_id, local_path, artifact_path=None):
        calls.append(run_id)
        if len(set(calls)) == 2:
            raise OSError(28, "No space left on device")
        return real(self, run_id, local_path, artifact_path)

    with monkeypatch.context() as m:
        m.setattr(mlflow.MlflowClient, "log_artifact", failing)
        rc, out, err = _export(capsys, root, store_dir)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == runs.EXIT_NOT_FOUND and len(lines) == 1 and "No space left" in lines[0], err
    assert len(out.splitlines()) == 1 and out.startswith("logged"), out  # no summary line
    assert len(_runs(store_dir)) == 1  # the half-logged one deleted
    rc, out, _ = _export(capsys, root, store_dir)
    assert rc == 0 and "2 logged, 1 already there" in out.splitlines()[-1]
    assert len(_runs(store_dir)) == 3
