"""The run catalog: one row per run record found by scanning, rebuilt cheaply and atomically."""

import copy
import re
from pathlib import Path

import numpy as np
import pandas as pd

from stppc.store import catalog, io, tracking

ROOT = Path(__file__).resolve().parent.parent


def _record(root, name, cfg, status="ok", metrics=None, **extra):
    rec = tracking.run_record(cfg, "simulate", status, tracking.Timer(),
                              extra={"metrics": metrics or {"sat_fraction": 0.25},
                                     **extra})
    io.write_json(rec, root / name / tracking.RECORD_NAME)
    return rec


def test_one_row_per_record_with_provenance_config_and_metrics(cfg, tmp_path):
    _record(tmp_path, "sweep/0", cfg)
    other = copy.deepcopy(cfg)
    other["saturation"]["u_max"] = 25.0
    _record(tmp_path, "sweep/1", other, status="singular", event_time=6.5)
    _record(tmp_path, "single/nested/run", cfg, metrics={"sat_fraction": 0.5})
    _record(tmp_path, "sweep/.submitit/123", cfg)  # launcher bookkeeping: not a run
    (tmp_path / "sweep/2").mkdir()  # a job that never finished: no record, no row
    out = tmp_path / "catalog.parquet"
    df = catalog.build([tmp_path / "sweep", tmp_path / "single"], out)
    assert len(df) == 3 and df["run_dir"].is_unique
    assert set(df["status"]) == {"ok", "singular"}
    assert df["git_commit"].str.fullmatch(r"[0-9a-f]{40}").all()
    assert df["config_hash"].str.len().eq(64).all() and df["config_hash"].nunique() == 2
    back = io.read_parquet(out)
    assert back.shape == df.shape
    row = back.set_index("run_dir").loc[str((tmp_path / "sweep/1").resolve())]
    assert row["cfg.saturation.u_max"] == 25.0 and row["event_time"] == 6.5
    assert row["singularity_time"] == 6.5  # an older record: from status and event_time
    assert row["controller"] == cfg["controller"]["name"]
    np.testing.assert_allclose(sorted(back["metric.sat_fraction"]), [0.25, 0.25, 0.5],
                               rtol=0, atol=0)
    assert back["cfg.controller.c"].iloc[0] == "[52.0, 58.0]"
    assert not list(tmp_path.glob(".*.tmp"))


def test_column_of_mixed_kinds_is_stored_as_json_text(cfg, tmp_path):
    _record(tmp_path, "a", cfg)
    per_agent = copy.deepcopy(cfg)
    per_agent["saturation"]["u_max"] = [20.0, 25.0, 30.0]
    _record(tmp_path, "b", per_agent)
    df = catalog.build([tmp_path], tmp_path / "catalog.parquet")
    default = str(float(cfg["saturation"]["u_max"]))
    assert sorted(df["cfg.saturation.u_max"]) == sorted([default, "[20.0, 25.0, 30.0]"])


def test_unreadable_record_is_reported_and_left_out(cfg, tmp_path, capsys):
    _record(tmp_path, "good", cfg)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "run.json").write_text('{"status": "ok", "conf')
    df = catalog.build([tmp_path], None)
    assert len(df) == 1 and "bad" in capsys.readouterr().err


def test_old_record_gets_metrics_from_trajectories_once(cfg, tmp_path):
    run = tmp_path / "old"
    rec = tracking.run_record(cfg, "simulate", "ok", tracking.Timer(),
                              extra={"files": ["trajectories.parquet"]})
    table = pd.DataFrame({"t": [0.0, 4.0], "agent": [1, 1], "zeta": [1.0, 0.5],
                          "y": [0.0, 0.0], "y_leader": [0.0, 0.0], "margin": [1.0, 2.0],
                          "saturated": [True, False], "u": [20.0, 3.0]})
    io.write_parquet(table, run / "trajectories.parquet")
    io.write_json(rec, run / "run.json")
    out = tmp_path / "catalog.parquet"
    first = catalog.build([run], out)
    assert first["metric.max_abs_zeta_after_T_b"].iloc[0] == 0.5
    from stppc.store import runs  # the sweep listing shows the headline metrics, in this order

    assert sorted(runs.HEADLINE) == sorted(tracking.headline_metrics(table, cfg))
    (run / "trajectories.parquet").unlink()  # an unchanged record is not read again
    second = catalog.build([run], out)
    assert second["metric.max_abs_zeta_after_T_b"].iloc[0] == 0.5
    assert second["metric.sat_fraction"].iloc[0] == 0.5


def test_empty_catalog_has_the_base_columns(tmp_path):
    df = catalog.build([tmp_path / "nothing"], tmp_path / "catalog.parquet")
    assert len(df) == 0 and list(df.columns) == catalog.BASE_COLUMNS
    assert io.read_parquet(tmp_path / "catalog.parquet").columns.tolist() == catalog.BASE_COLUMNS


def test_a_root_that_is_not_there_is_refused_and_writes_nothing(tmp_path, capsys):
    """``--root`` naming no directory (a typo) stops with one line and exit 2 instead of
    writing an empty catalog."""
    out = tmp_path / "catalog.parquet"
    assert catalog.main(["--root", str(tmp_path / "nosuch"), "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == f"error: --root {tmp_path / 'nosuch'}: no such directory"
    assert not out.exists()


def test_singularity_job_and_override_columns_in_job_order(cfg, tmp_path):
    sweep = tmp_path / "sweep"
    for k in (6, 7, 9, 10, 0):  # job 7 starts before job 6, job 10 after job 9
        start = {6: "00:00:09", 7: "00:00:07"}.get(k, f"00:00:{k + 10:02d}")
        singular = k == 7
        job = {"name": "simulate", "num": k, "id": f"simulate_{k}", "mode": "multirun",
               "launcher": "JoblibLauncher", "sweep_dir": str(sweep)}
        with tracking.job_context(job):
            rec = tracking.run_record(
                cfg, "simulate", "singular" if singular else "ok", tracking.Timer(),
                [f"saturation.u_max={18 + k}", "aux=off", "+solver.x=1"],
                extra={"start": f"2026-01-01T{start}+00:00",
                       "event_time": 2.5 if singular else None, "event_agent": 3,
                       "singularity_time": 2.5 if singular else None,
                       "singularity_agent": 3 if singular else None})
        io.write_json(rec, sweep / str(k) / tracking.RECORD_NAME)
    _record(tmp_path, "single", cfg, start="2025-12-31T00:00:00+00:00")
    df = catalog.build([tmp_path], None)
    assert list(df["job_num"].astype("Float64").fillna(-1)) == [-1, 0, 6, 7, 9, 10]
    one = df[df["job_num"] == 7].iloc[0]
    assert one["singularity_time"] == 2.5 and one["singularity_agent"] == 3
    assert pd.isna(df[df["job_num"] == 6].iloc[0]["singularity_time"])
    assert one["override.saturation.u_max"] == "25" and one["override.aux"] == "off"
    assert one["override.solver.x"] == "1" and one["sweep_dir"] == str(sweep)
    assert "job.num" not in df.columns and catalog.ALIASES["job.num"] == "job_num"


def test_older_catalog_is_read_in_todays_columns(cfg, tmp_path):
    old = pd.DataFrame({
        "run_dir": ["/r/b", "/r/a"], "stage": ["simulate"] * 2, "status": ["singular", "ok"],
        "event_time": [6.5, None], "event_agent": [2, None], "job_num": [None, None],
        "sweep_dir": [None, None], "start": ["2026-01-02", "2026-01-01"],
        "metric.sat_fraction": [0.5, 0.25]})
    io.write_parquet(old, tmp_path / "old.parquet")
    df = catalog.load(tmp_path / "old.parquet")
    assert list(df.columns[:len(catalog.BASE_COLUMNS)]) == catalog.BASE_COLUMNS
    assert list(df["run_dir"]) == ["/r/a", "/r/b"]  # by start
    b = df.set_index("run_dir").loc["/r/b"]
    assert b["singularity_time"] == 6.5 and b["singularity_agent"] == 2
    assert pd.isna(df.set_index("run_dir").loc["/r/a", "singularity_time"])


def test_catalog_doc_has_every_column_with_unit_and_meaning():
    doc = (ROOT / "docs" / "CATALOG.md").read_text()
    rows = re.findall(r"^\| `([^`]+)` \|([^|]*)\|(.+)\|$", doc, flags=re.MULTILINE)
    documented = {name: (unit.strip(), meaning.strip()) for name, unit, meaning in rows}
    missing = [c for c in catalog.BASE_COLUMNS if c not in documented]
    assert not missing, f"docs/CATALOG.md does not document {missing}"
    assert all(documented[c][1] for c in catalog.BASE_COLUMNS)
    for prefix in catalog.PREFIXES:
        assert any(name.startswith(prefix) for name in documented), prefix
    from stppc.store import runs

    assert set(runs.HEADLINE) <= set(documented)
    extra = [n for n in documented if n not in catalog.BASE_COLUMNS and "." not in n
             and n not in runs.HEADLINE]
    assert not extra, f"docs/CATALOG.md documents columns the catalog does not have: {extra}"
