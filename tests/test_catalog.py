"""The run catalog: one row per run record found by scanning, rebuilt cheaply and atomically."""

import copy

import numpy as np
import pandas as pd

from stppc import catalog, io, tracking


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
    (run / "trajectories.parquet").unlink()  # an unchanged record is not read again
    second = catalog.build([run], out)
    assert second["metric.max_abs_zeta_after_T_b"].iloc[0] == 0.5
    assert second["metric.sat_fraction"].iloc[0] == 0.5


def test_empty_catalog_has_the_base_columns(tmp_path):
    df = catalog.build([tmp_path / "nothing"], tmp_path / "catalog.parquet")
    assert len(df) == 0 and list(df.columns) == catalog.BASE_COLUMNS
    assert io.read_parquet(tmp_path / "catalog.parquet").columns.tolist() == catalog.BASE_COLUMNS
