"""The run store (:mod:`stppc.store.commit`) case by case: what reuse verifies, what a damaged,
mixed, foreign or half-committed directory leads to, failed attempts, locks, containers and
the checks of the output location. In-process and fast; the kill/full-disk/concurrency suite
through the command lines is tests/test_store_faults.py."""

from __future__ import annotations

import copy
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from stppc.analysis import ablation
from stppc.errors import ConfigError
from stppc.stages import simulate as stages
from stppc.stages.ablate import job_stage
from stppc.store import catalog, io, tracking
from stppc.store import commit as store
from tests.conftest import compose_plain

pytestmark = [pytest.mark.cli, pytest.mark.faults]

ROOT = Path(__file__).resolve().parent.parent
SHORT = ["solver.t_end=1", "solver.sample_dt=0.01"]


@pytest.fixture(scope="module")
def short_cfg():
    return compose_plain(SHORT)


@pytest.fixture
def run(short_cfg, tmp_path):
    """A committed simulate run in ``tmp_path / 'run'``."""
    out = tmp_path / "run"
    stages.simulate_stage(copy.deepcopy(short_cfg), out)
    return short_cfg, out


def _other(cfg, u_max=25.0):
    c = copy.deepcopy(cfg)
    c["saturation"]["u_max"] = u_max
    return c


def _reused(cfg, out, capsys=None):
    rec = stages.simulate_stage(copy.deepcopy(cfg), out)
    return rec["reused"]


# ------------------------------------------------------------------ what reuse verifies
def test_a_committed_run_verifies_and_is_reused_without_any_write(run):
    cfg, out = run
    assert store.verify(out) == []
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    side = sorted(p.name for p in store.sidecar(out).iterdir())
    assert _reused(cfg, out)
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    assert sorted(p.name for p in store.sidecar(out).iterdir()) == side


def test_record_lists_size_and_sha256_of_every_file_and_is_sealed(run):
    _, out = run
    rec = io.read_json(out / "run.json")
    (name, entry), = rec["files"].items()
    assert name == "trajectories.parquet"
    assert entry == {"size": (out / name).stat().st_size,
                     "sha256": store.file_sha256(out / name)}
    assert rec["record_sha256"] == store.seal_of(rec)
    assert io.parquet_metadata(out / name)["config_hash"] == rec["config_hash"]


def test_old_record_beside_new_tables_is_not_reused(run, tmp_path, capsys):
    """The mix a kill between the tables and the record left under the old protocol: the
    tables of u_max = 25 beside the record of 17.5."""
    cfg, out = run
    other = tmp_path / "other"
    stages.simulate_stage(_other(cfg), other)
    (out / "trajectories.parquet").write_bytes((other / "trajectories.parquet").read_bytes())
    capsys.readouterr()
    assert not _reused(cfg, out)
    assert "trajectories.parquet: " in capsys.readouterr().err
    assert store.verify(out) == []


def test_a_table_of_another_config_is_caught_even_with_a_rewritten_manifest(run, tmp_path):
    cfg, out = run
    other = tmp_path / "other"
    stages.simulate_stage(_other(cfg), other)
    (out / "trajectories.parquet").write_bytes((other / "trajectories.parquet").read_bytes())
    rec = io.read_json(out / "run.json")
    rec["files"] = store.manifest(out, ["trajectories.parquet"])
    io.write_json(store.sealed(rec), out / "run.json")  # a writer that rehashed blindly
    probs = store.verify(out)
    assert len(probs) == 1 and "carries config hash" in probs[0]


@pytest.mark.parametrize("edit", ["config", "status", "files"])
def test_an_edited_record_breaks_its_seal(run, edit):
    cfg, out = run
    rec = io.read_json(out / "run.json")
    if edit == "config":
        rec["config"]["saturation"]["u_max"] = 99.0
    elif edit == "status":
        rec["status"] = "singular"
    else:
        rec["files"]["trajectories.parquet"]["size"] += 1
    (out / "run.json").write_text(json.dumps(rec))
    assert any("seal differs" in p for p in store.verify(out))
    assert tracking.reusable(out, cfg, quiet=True) is None


@pytest.mark.parametrize("damage", ["truncate", "append", "flip", "delete", "empty"])
def test_damaged_or_missing_table_is_named_and_recomputed(run, capsys, damage):
    cfg, out = run
    t = out / "trajectories.parquet"
    good = t.read_bytes()
    if damage == "truncate":
        t.write_bytes(good[:-100])
    elif damage == "append":
        t.write_bytes(good + b"\0")
    elif damage == "flip":
        t.write_bytes(good[:5000] + bytes([good[5000] ^ 1]) + good[5001:])
    elif damage == "delete":
        t.unlink()
    else:
        t.write_bytes(b"")
    (problem,) = store.verify(out)
    assert str(t) in problem
    capsys.readouterr()
    assert not _reused(cfg, out)
    assert f"{t}: " in capsys.readouterr().err
    assert t.read_bytes() == good


def test_an_unlisted_file_in_a_run_is_a_fault(run):
    cfg, out = run
    (out / "notes.parquet").write_bytes(b"x")
    assert any("does not list (notes.parquet)" in p for p in store.verify(out))
    assert not _reused(cfg, out)
    assert not (out / "notes.parquet").exists()  # the recomputed run replaced the directory


@pytest.mark.parametrize("content", ["", "{", "[1, 2]", "null"])
def test_unreadable_record_is_recomputed(run, content):
    cfg, out = run
    (out / "run.json").write_text(content)
    assert store.verify(out)
    assert not _reused(cfg, out)
    assert store.verify(out) == []


def test_record_of_an_older_version_without_checksums_is_recomputed(run):
    cfg, out = run
    rec = io.read_json(out / "run.json")
    rec["files"] = list(rec["files"])
    rec.pop("record_sha256")
    io.write_json(rec, out / "run.json")
    assert any("older version" in p for p in store.verify(out))
    assert not _reused(cfg, out)


def test_force_recomputes_a_verified_run(run):
    cfg, out = run
    assert not stages.simulate_stage({**copy.deepcopy(cfg), "force": True}, out)["reused"]


# ------------------------------------------------------------------ failures and attempts
def test_failed_attempt_is_kept_beside_the_good_run_and_is_pickled_whole(run):
    cfg, out = run
    good = (out / "run.json").read_bytes()

    def crash(cfg, staging):
        staging.write_bytes(b"partial", "trajectories.parquet")
        raise ZeroDivisionError("bad luck")

    with pytest.raises(tracking.StageFailed) as info:
        tracking.tracked_run("simulate", _other(cfg), out, crash)
    assert (out / "run.json").read_bytes() == good and store.verify(out) == []
    err = pickle.loads(pickle.dumps(info.value))
    assert str(err) == str(info.value) and "attempt recorded in" in str(err)
    (att,) = store.attempts(out)
    rec = io.read_json(att)
    assert rec["status"] == "failed" and rec["record_sha256"] == store.seal_of(rec)
    assert "ZeroDivisionError" in rec["traceback"]
    cat = catalog.build([out.parent], None)
    assert list(cat["status"]) == ["ok"]  # the run; its attempt is not a second run


def test_a_run_directory_with_only_failed_attempts_is_catalogued_as_failed(short_cfg,
                                                                            tmp_path):
    def crash(cfg, staging):
        raise RuntimeError("never worked")

    with pytest.raises(tracking.StageFailed, match="nothing was written to"):
        tracking.tracked_run("simulate", short_cfg, tmp_path / "job", crash)
    cat = catalog.build([tmp_path], None)
    assert list(cat["status"]) == ["failed"]
    assert cat["run_dir"].iloc[0] == str((tmp_path / "job").resolve())


def test_bad_input_raised_while_computing_writes_no_run_and_no_attempt(short_cfg, tmp_path):
    def bad(cfg, staging):
        staging.write_bytes(b"x", "t.parquet")
        raise ConfigError("controller.c", -1, "must be > 0")

    with pytest.raises(ConfigError):
        tracking.tracked_run("simulate", short_cfg, tmp_path / "r", bad)
    assert not (tmp_path / "r").exists() and not store.attempts(tmp_path / "r")
    assert not list(store.sidecar(tmp_path / "r").glob("staging-*"))


# ------------------------------------------------------------------ commit and recovery
def test_commit_without_an_atomic_exchange_falls_back_and_recovers_a_cut_commit(
        run, monkeypatch):
    cfg, out = run
    monkeypatch.setattr(store, "_exchange", lambda a, b: False)
    good = (out / "run.json").read_bytes()
    # the disk fills between the two renames of the fallback: the target is gone for now
    monkeypatch.setenv("STPPC_FAULT", "enospc@1:(second rename)")
    with pytest.raises(tracking.StageFailed, match="No space left"):
        stages.simulate_stage(_other(cfg), out)
    assert not out.exists() and list(store.sidecar(out).glob("old-*"))
    monkeypatch.delenv("STPPC_FAULT")
    # the next writer restores the old run first, then reuses it
    assert _reused(cfg, out)
    assert (out / "run.json").read_bytes() == good and store.verify(out) == []
    assert not stages.simulate_stage(_other(cfg), out)["reused"]  # the fallback commits
    assert tracking.load_record(out)["config"]["saturation"]["u_max"] == 25.0
    assert not list(store.sidecar(out).glob("old-*"))


def test_leftover_staging_of_a_dead_writer_is_removed_by_the_next_writer(run):
    cfg, out = run
    dead = store.sidecar(out) / "staging-otherhost~1~dead"
    dead.mkdir()
    (dead / "trajectories.parquet").write_bytes(b"half")
    assert not stages.simulate_stage(_other(cfg), out)["reused"]
    assert not dead.exists()


def test_swap_into_an_empty_directory_made_by_hydra(short_cfg, tmp_path):
    out = tmp_path / "job"
    out.mkdir()
    stages.simulate_stage(copy.deepcopy(short_cfg), out)
    assert store.verify(out) == []


# ------------------------------------------------------------------ the output location
@pytest.mark.parametrize("value", [None, "", "   "])
def test_unset_or_empty_out_dir_is_refused(short_cfg, value):
    with pytest.raises(ConfigError, match="out_dir"):
        stages.simulate_stage(copy.deepcopy(short_cfg), value)


def test_out_dir_a_file_or_under_a_file_is_refused(short_cfg, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        stages.simulate_stage(copy.deepcopy(short_cfg), f)
    with pytest.raises(ConfigError, match="lies under the file"):
        stages.simulate_stage(copy.deepcopy(short_cfg), f / "sub")
    assert f.read_text() == "x"


def test_out_dir_holding_foreign_files_is_refused_and_untouched(short_cfg, tmp_path):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "thesis.tex").write_text("keep me")
    with pytest.raises(ConfigError, match=r"not a stppc run \(thesis.tex\)"):
        stages.simulate_stage(copy.deepcopy(short_cfg), d)
    assert (d / "thesis.tex").read_text() == "keep me" and len(list(d.iterdir())) == 1


def test_out_dir_inside_another_run_is_refused(run):
    cfg, out = run
    with pytest.raises(ConfigError, match="inside the run directory"):
        stages.simulate_stage(copy.deepcopy(cfg), out / "nested")
    assert store.verify(out) == []


def test_out_dir_not_writable_is_refused_before_any_compute(short_cfg, tmp_path,
                                                            monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(store.os, "access", lambda p, mode: Path(p) != ro)
    called = []
    monkeypatch.setattr(stages, "run_one", lambda cfg: called.append(1))
    with pytest.raises(ConfigError, match="not writable"):
        stages.simulate_stage(copy.deepcopy(short_cfg), ro / "run")
    assert not called and not list(ro.iterdir())


# ------------------------------------------------------------------ locks
def test_lock_names_its_holder_and_frees_on_exit(tmp_path):
    t = tmp_path / "run"
    assert store.holder(t) is None
    with store.lock(t, "a" * 64, "simulate") as me:
        held = store.holder(t)
        assert held == me and held.pid == os.getpid()
        code = ("import sys; from stppc.store import commit as store; "
                "store.lock(sys.argv[1], 'b' * 64, 'simulate').__enter__()")
        p = subprocess.run([sys.executable, "-c", code, str(t)], cwd=ROOT, capture_output=True,
                           text=True, timeout=60, check=False)
        assert p.returncode != 0 and "RunBusy" in p.stderr
        assert f"pid {os.getpid()}" in p.stderr and "aaaaaaaaaaaa" in p.stderr
        # the same config waits (here at most 0.3 s) instead of stopping at once
        code_same = ("import sys; from stppc.store import commit as store; "
                     "store.lock(sys.argv[1], 'a' * 64, 'simulate', wait_s=0.3).__enter__()")
        q = subprocess.run([sys.executable, "-c", code_same, str(t)], cwd=ROOT,
                           capture_output=True, text=True, timeout=60, check=False)
        assert q.returncode != 0 and "waiting:" in q.stderr
        assert "still being written" in q.stderr and "after 0 s" in q.stderr
    assert store.holder(t) is None


# ------------------------------------------------------------------ containers
@pytest.fixture
def sweep(short_cfg, tmp_path):
    root = tmp_path / "sweep"
    for name in ("aux=on", "aux=off"):
        job_stage(compose_plain([*SHORT, name]), root / name, variant=name)
    rec = store.commit_container(root, {"stage": "ablate", "status": "ok"},
                                 children=["aux=on", "aux=off"])
    return root, rec


def test_container_verifies_each_child_record_and_its_files(sweep):
    root, _ = sweep
    assert store.verify(root, strict=False) == []
    (root / "aux=off" / "metrics.parquet").write_bytes(b"junk")
    assert any("aux=off/metrics.parquet" in p for p in store.verify(root, strict=False))


def test_container_refuses_a_replaced_or_missing_child(sweep):
    root, _ = sweep
    job_stage(compose_plain([*SHORT, "aux=off", "saturation.u_max=25"]),
                       root / "aux=off", variant="aux=off")  # another run, verifying itself
    assert any("not the run the record lists" in p for p in store.verify(root, strict=False))
    import shutil

    shutil.rmtree(root / "aux=on")
    assert any("aux=on/run.json: missing" in p for p in store.verify(root, strict=False))


def test_aggregate_never_writes_a_shorter_summary_silently(sweep):
    root, _ = sweep
    ablation.aggregate(root)
    import shutil

    shutil.rmtree(root / "aux=off")
    before = (root / ablation.SUMMARY_NAME).read_bytes()
    with pytest.raises(ablation.DamagedJobs, match="would lose 1 job.*aux=off"):
        ablation.aggregate(root)
    assert (root / ablation.SUMMARY_NAME).read_bytes() == before
    assert set(ablation.aggregate(root, allow_fewer=True)["job"]) == {"aux=on"}


def test_standalone_aggregate_exits_non_zero_on_a_truncated_job_table(sweep):
    root, _ = sweep
    ablation.aggregate(root)
    before = (root / ablation.SUMMARY_NAME).read_bytes()
    m = root / "aux=on" / "metrics.parquet"
    m.write_bytes(m.read_bytes()[:200])
    p = subprocess.run([sys.executable, "-m", "stppc.analysis.ablation", "aggregate", str(root)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 1 and str(m) in p.stderr and "recomputing" not in p.stderr
    assert (root / ablation.SUMMARY_NAME).read_bytes() == before


# ------------------------------------------------------------------ figures and report
def test_figures_of_a_damaged_input_run_are_not_drawn(run, tmp_path):
    from stppc.stages.figures import input_problems

    _, out = run
    results = tmp_path / "results"
    results.mkdir()
    os.rename(out, results / "simulate")
    assert "simulate" not in input_problems(results)
    (results / "simulate" / "trajectories.parquet").write_bytes(b"x")
    assert "does not verify" in input_problems(results)["simulate"]


def test_without_flock_an_exclusive_file_is_the_lock_and_a_dead_holder_is_taken_over(
        tmp_path, monkeypatch):
    def no_flock(fd, op):
        raise OSError(37, "No locks available")

    monkeypatch.setattr(store.fcntl, "flock", no_flock)
    t = tmp_path / "run"
    held = store.sidecar(t) / "lock.held"
    with store.lock(t, "a" * 64, "simulate"):
        assert json.loads(held.read_text())["pid"] == os.getpid()
        with (pytest.raises(store.RunBusy, match=f"pid {os.getpid()}.*remove .*lock.held"),
              store.lock(t, "b" * 64, "simulate")):
            pass
    assert not held.exists()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    held.write_text(json.dumps({"pid": int(dead.stdout), "host": store.host_name(),
                                "config_hash": "c" * 64, "stage": "simulate",
                                "since": "2026-01-01T00:00:00+00:00"}))
    with store.lock(t, "b" * 64, "simulate") as me:  # the dead holder's file is taken over
        assert json.loads(held.read_text())["pid"] == me.pid


def test_a_symlinked_out_dir_commits_where_the_data_lives(short_cfg, tmp_path):
    real = tmp_path / "disk" / "run"
    stages.simulate_stage(copy.deepcopy(short_cfg), real)
    alias = tmp_path / "alias"
    alias.symlink_to(real)
    assert stages.simulate_stage(copy.deepcopy(short_cfg), alias)["reused"]
    assert not stages.simulate_stage(_other(short_cfg), alias)["reused"]
    assert alias.is_symlink() and alias.resolve() == real.resolve()
    assert tracking.load_record(real)["config"]["saturation"]["u_max"] == 25.0
    assert store.verify(real) == []


def test_a_stop_signal_removes_the_open_staging_at_once(tmp_path, monkeypatch):
    """The stop-signal handler removes this process's open staging before anything else: a
    stage that does not come back soon from where the signal found it (numba loading a
    kernel) and is killed after the grace leaves none. A commit under way is left alone, and
    so is a staging directory another process (a forked parent) opened."""
    from pipelines import common

    open_, committing, theirs = (store.Staging(tmp_path / name, None) for name in "abc")
    committing.committing = True
    store._OPEN[theirs.dir] = (os.getpid() + 1, theirs)
    monkeypatch.setattr(common, "end_children", lambda roots=(): [])
    monkeypatch.setitem(common._STOP, "signum", None)
    try:
        with pytest.raises(common.Interrupted):
            common._on_signal(15, None)
        assert not open_.dir.exists() and committing.dir.exists() and theirs.dir.exists()
        assert store.discard_open_staging() == []  # nothing of this process left open
    finally:
        for st in (committing, theirs):
            st.discard()
    assert not store._OPEN


def test_commit_and_discard_close_the_staging(tmp_path):
    st = store.Staging(tmp_path / "run", None)
    st.write_bytes(b"x", "a.bin")
    assert st.dir in store._OPEN
    st.commit({"status": "ok"})
    assert st.dir not in store._OPEN and (tmp_path / "run" / "a.bin").is_file()
    other = store.Staging(tmp_path / "run2", None)
    other.discard()
    assert other.dir not in store._OPEN and not other.dir.exists()
