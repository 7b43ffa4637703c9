"""Fault injection against the run store (:mod:`stppc.store.commit`): every stage is killed with
SIGKILL at every one of its write points (``STPPC_FAULT=kill@K``; every atomic file write and
every commit rename is one), over a directory that already holds a good run of another
config. After each kill the directory must still be that good run, whole and verifying (or
absent when there was none); never a mix. Then an uninterrupted rerun must give tables
byte-identical to a run made in a fresh directory, and a full disk (``enospc@K``) at every
write point must keep the good run and exit with one line.

The stages run as users run them, through their command lines, on short horizons: in forked
children of the test process (:func:`tests.stage_configs.run_cli`: the same ``sys.argv``, Hydra
parsing, ``cli(main)`` and write points, without a new interpreter importing numba, pandas and
Hydra for each of the many kills; a SIGKILL at a write point kills that child there). The
reference runs the resumed ones are compared with are real processes, in fresh directories,
and list the write points the kills are given. The report's runs are forked children too;
the notebook kernel each starts is a real process. The killed children of the compare,
robustness and figures stages take the analysis, or the drawn and rendered figures, from the
test process (computed there once; every write point of those stages comes after them);
their good runs and resumed runs compute their own.
"""

from __future__ import annotations

import contextlib
import copy
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from stppc.store import commit as store
from stppc.store import io, tracking
from tests.stage_configs import run_cli, start_cli

ROOT = Path(__file__).resolve().parent.parent
SHORT = ["solver.t_end=1", "solver.sample_dt=0.01"]
pytestmark = [pytest.mark.cli, pytest.mark.faults, pytest.mark.slow]


def _env(**extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("HYDRA_FULL_ERROR", "STPPC_PROGRESS", "CI", "STPPC_FAULT",
                        "STPPC_FAULT_LOG")}
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    env.update(extra)
    return env


def _run(args, **env):
    """``python -m args`` with ``env`` added, in a forked child."""
    return run_cli(*args, env=_env(**env), timeout=300)


def _start(args, **env):
    return start_cli(*args, env=_env(**env))


def _process(args, **env):
    """``python -m args`` as a real process."""
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                          text=True, env=_env(**env), timeout=300, check=False)


def _write_points(args, tmp_path, run=_run) -> list[str]:
    """The write points of one uninterrupted run (``STPPC_FAULT_LOG``), in order."""
    log = tmp_path / "points.log"
    p = run(args, STPPC_FAULT_LOG=str(log))
    assert p.returncode == 0, p.stdout + p.stderr
    return [line.split(" ", 2)[2] for line in log.read_text().splitlines()]


def _tables(run_dir) -> dict:
    """Bytes of every data file of a run (its record holds times and is left out)."""
    return {p.relative_to(run_dir).as_posix(): p.read_bytes()
            for p in sorted(Path(run_dir).rglob("*")) if p.is_file()
            and p.name not in (tracking.RECORD_NAME, "catalog.parquet", "multirun.yaml")
            and not any(part.startswith(".") for part in p.relative_to(run_dir).parts)}


def _state(run_dir):
    """(config hash, tables) of the committed run in ``run_dir`` after checking that it
    verifies; None when there is none."""
    if not (Path(run_dir) / tracking.RECORD_NAME).is_file():
        return None
    rec = io.read_json(Path(run_dir) / tracking.RECORD_NAME)
    assert store.verify(run_dir, strict="children" not in rec) == []
    return rec.get("config_hash") or rec.get("key"), _tables(run_dir)


#: Each stage as users run it: (name, arguments writing into OUT, the key the good run of
#: another config differs in).
LEAF_STAGES = {
    "simulate": ["pipelines.simulate", *SHORT],
    "compare": ["pipelines.compare", *SHORT, "variants=false"],
    "robustness": ["pipelines.robustness", *SHORT, "robustness.samples=8",
                   "robustness.check_samples=1", "robustness.calibration.maxiter=1"],
}
OTHER = "saturation.u_max=25"


def _in_pairs(start, check, items) -> None:
    """``check(item, start(item).wait())`` over ``items``, two children at a time: each kill
    is its own process over its own directory, and the machine has two cores."""
    items = list(items)
    for i in range(0, len(items), 2):
        started = [(k, start(k)) for k in items[i:i + 2]]
        for k, child in started:
            check(k, child.wait(300))


def _kill_everywhere(args, out, tmp_path, good, points):
    """Kill ``args`` at each of its write points ``points`` (those of an uninterrupted run in
    a fresh directory), each over its own copy of ``out``; after each kill the copy must be
    exactly ``good`` (its verified state, or None). Returns the killed copies."""
    assert any(p.startswith("commit") for p in points), points
    copies = [tmp_path / f"killed{k}" / out.name for k in range(1, len(points) + 1)]
    for c in copies:  # the good run, byte for byte (its sidecar stays behind)
        shutil.copytree(out, c, symlinks=True)

    def killed(k, p):
        assert p.returncode == -signal.SIGKILL, (k, points[k - 1], p.stdout + p.stderr)
        assert _state(copies[k - 1]) == good, f"after a kill at {points[k - 1]}"

    _in_pairs(lambda k: _start([*args, f"out_dir={copies[k - 1]}"], STPPC_FAULT=f"kill@{k}"),
              killed, range(1, len(points) + 1))
    return copies


#: The stages whose analysis :func:`_computed_once` can hand to their killed children.
COMPUTED_ONCE = ("compare", "robustness")


@contextlib.contextmanager
def _computed_once(stage, args):
    """The analysis of ``args`` (the compare or the robustness stage's ``compute``) computed
    once here, in the test process, and returned by the stage's ``compute`` for that config
    in the forked children started inside the block (they inherit it): every write point of
    the stage's run comes after its analysis (``_compare_into``, ``_robustness_into``), so a
    child killed at any of them still runs the command line, the lock, the staging and the
    commit, without the seconds of simulation before its first write. Other configs, and
    every child started after the block, compute as usual."""
    import importlib

    from tests.stage_configs import compose_stage

    module = importlib.import_module(f"stppc.stages.{stage}")
    cfg = compose_stage(stage, list(args[1:]))
    h = store.config_hash(cfg)
    real = module.compute
    done = {h: real(copy.deepcopy(cfg))}

    def compute(c):
        hit = done.get(store.config_hash(c))
        return hit if hit is not None else real(c)

    module.compute = compute
    try:
        yield h
    finally:
        module.compute = real


@pytest.mark.parametrize("stage", list(LEAF_STAGES))
def test_kill_at_every_write_point_keeps_the_old_run_and_resumes_identically(stage,
                                                                             tmp_path):
    """The reference run (a real process, in a fresh directory) lists the write points; the
    good run, every kill and the resume are forked children. The killed children of the
    compare and robustness stages take their analysis from :func:`_computed_once`; their good
    runs, references and resumed runs compute it."""
    args = LEAF_STAGES[stage]
    ref = tmp_path / "ref"
    points = _write_points([*args, f"out_dir={ref}"], tmp_path, run=_process)
    out = tmp_path / "out"
    assert _run([*args, OTHER, f"out_dir={out}"]).returncode == 0  # a good run, other config
    good = _state(out)
    if stage in COMPUTED_ONCE:
        with _computed_once(stage, args) as h:
            assert h == _state(ref)[0]  # the config the killed children compute
            copies = _kill_everywhere(args, out, tmp_path, good, points)
    else:
        copies = _kill_everywhere(args, out, tmp_path, good, points)
    # resume where a killed writer left its staging directory behind
    left = [c for c in copies if list(store.sidecar(c).glob("staging-*"))]
    assert left, "no kill left a staging directory"
    out = left[-1]
    p = _run([*args, f"out_dir={out}"])
    assert p.returncode == 0 and "(reused)" not in p.stdout, p.stdout + p.stderr
    assert _state(out) == _state(ref)  # byte-identical tables to an uninterrupted run
    assert not list(store.sidecar(out).glob("staging-*"))  # the killed writer's leftovers
    assert len(points) >= 3


@pytest.mark.parametrize("stage", ["simulate", "compare"])
def test_full_disk_at_every_write_point_keeps_the_good_run_and_says_so_in_one_line(
        stage, tmp_path):
    args = LEAF_STAGES[stage]
    out = tmp_path / "out"
    assert _run([*args, f"out_dir={out}"]).returncode == 0
    good = _state(out)
    points = _write_points([*args, OTHER, f"out_dir={tmp_path / 'count'}"], tmp_path)
    for k in range(1, len(points) + 1):
        p = _run([*args, OTHER, f"out_dir={out}"], STPPC_FAULT=f"enospc@{k}")
        assert p.returncode == 1, (k, p.stdout + p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "No space left on device" in lines[0], p.stderr
        assert "the last good run" in lines[0] and "attempt recorded in" in lines[0]
        assert _state(out) == good
    assert len(store.attempts(out)) == len(points)
    assert tracking.load_record(out)["status"] == "ok"  # never replaced by a failed record


def test_sweep_job_killed_at_every_write_point_resumes_identically(tmp_path):
    """A one-job ablation sweep: the job's files, its record, its commit, the sweep catalog
    and the summary are each a kill point; the rerun resumes and the job run verifies. The
    reference is a real process; the kills and the reruns are forked children."""
    args = ["pipelines.ablate", "-m", "aux=off", *SHORT,
            ("hydra.job.config.override_dirname.exclude_keys=[out_dir,force,solver.t_end,"
             "solver.sample_dt]")]
    ref = tmp_path / "ref"  # a real process, in a fresh directory: its write points
    n = len(_write_points([*args, f"hydra.sweep.dir={ref}"], tmp_path, run=_process))
    assert n >= 5
    def job(k):
        return tmp_path / f"sweep{k}" / "aux=off"

    def killed(k, p):  # each kill point on a fresh sweep
        assert p.returncode == -signal.SIGKILL, (k, p.stdout + p.stderr)
        if (job(k) / tracking.RECORD_NAME).is_file():
            assert store.verify(job(k)) == []

    def resumed(k, p):
        assert p.returncode == 0, p.stdout + p.stderr
        assert _state(job(k)) == _state(ref / "aux=off"), k
        assert io.read_parquet(job(k).parent / "ablation_summary.parquet").equals(
            io.read_parquet(ref / "ablation_summary.parquet"))

    points = range(1, n + 1)
    _in_pairs(lambda k: _start([*args, f"hydra.sweep.dir={job(k).parent}"],
                               STPPC_FAULT=f"kill@{k}"), killed, points)
    _in_pairs(lambda k: _start([*args, f"hydra.sweep.dir={job(k).parent}"]), resumed, points)


def _forked(fn, fault: str | None) -> int:
    """Run ``fn()`` in a forked child (modules already imported: no start-up cost) with
    ``STPPC_FAULT=fault``; returns the child's wait status as a signal number or exit code."""
    pid = os.fork()
    if pid == 0:  # the child
        try:
            if fault:
                os.environ["STPPC_FAULT"] = fault
            store._FAULT.clear()
            store._FAULT["count"] = 0
            fn()
        except BaseException:  # noqa: BLE001 - the parent sees the exit code
            os._exit(1)
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)


@contextlib.contextmanager
def _figures_drawn_once():
    """Within the block, :func:`stppc.stages.figures.draw` draws each results directory once and
    :func:`stppc.viz.figures.render` renders each drawn figure once per format and dpi, in
    this process; later calls, and forked children started inside the block (they inherit
    both), get those figures and bytes. The figures stage writes its first file after
    drawing and rendering it, so a child killed at any write point still runs the stage's
    checks, key, lock, staging and commit, without the seconds of matplotlib before them."""
    from stppc.stages import figures as fstage
    from stppc.viz import figures as viz

    real_draw, real_render = fstage.draw, viz.render
    drawn, rendered = {}, {}

    def draw(results):
        if str(results) not in drawn:
            drawn[str(results)] = real_draw(results)
        return drawn[str(results)]

    def render(fig, fmt, dpi):
        if (id(fig), fmt, dpi) not in rendered:
            rendered[id(fig), fmt, dpi] = real_render(fig, fmt, dpi=dpi)
        return rendered[id(fig), fmt, dpi]

    fstage.draw, viz.render = draw, render
    try:
        yield
    finally:
        fstage.draw, viz.render = real_draw, real_render


def test_figures_killed_at_every_write_point_never_leave_a_mixed_directory(tmp_path,
                                                                           monkeypatch):
    """The figures stage in this process (the reference in a fresh directory, which lists the
    write points; the good run of another dpi; the resumed run) and in forked children (each
    kill). Inside :func:`_figures_drawn_once` the reference draws and renders the figures the
    killed children write, and the good run renders them at its dpi; the resumed run, outside
    it, draws and renders its own."""
    from stppc.stages.figures import figures_stage

    monkeypatch.delenv("STPPC_FAULT", raising=False)
    results = tmp_path / "results"
    assert _run([*LEAF_STAGES["simulate"], f"out_dir={results / 'simulate'}"]).returncode == 0
    cfg = {"results": str(results), "dpi": 150, "formats": ["png"], "force": False}
    ref, out = tmp_path / "ref", tmp_path / "figs"
    log = tmp_path / "points.log"
    with _figures_drawn_once():
        monkeypatch.setenv("STPPC_FAULT_LOG", str(log))
        figures_stage({**cfg, "out_dir": str(ref)})
        monkeypatch.delenv("STPPC_FAULT_LOG")
        n = len(log.read_text().splitlines())
        assert n >= 8  # seven figures, the record, the commit
        figures_stage({**cfg, "dpi": 160, "out_dir": str(out)})  # a good run, other key
        good = _state(out)
        for k in range(1, n + 1):
            status = _forked(lambda: figures_stage({**cfg, "out_dir": str(out)}), f"kill@{k}")
            assert status == -signal.SIGKILL, k
            assert _state(out) == good, k
    assert not figures_stage({**cfg, "out_dir": str(out)})["reused"]
    assert _state(out) == _state(ref)
    assert not list(store.sidecar(out).glob("staging-*"))


def test_report_killed_between_its_two_files_is_recomputed_not_reused(tmp_path):
    """The report's HTML and its record are two files: after a kill at either write, the
    record never vouches for HTML built from other inputs, and the next run recomputes. The
    report runs are forked children (:func:`tests.stage_configs.run_cli`; no test of this
    file starts a kernel in the test process, so a child inherits no kernel state), and each
    one that gets to its notebook starts the notebook kernel as a real process of its own. The
    kills go on, ``kill@1``, ``kill@2``, ..., until a run is not killed: that run, past the
    last write point, is the one that recomputes, and its write points are the ones every
    kill was given."""
    results = tmp_path / "results"
    assert _run([*LEAF_STAGES["simulate"], f"out_dir={results / 'simulate'}"]).returncode == 0
    notes = tmp_path / "notes.md"
    notes.write_text("# notes\n\nfirst\n")
    html = tmp_path / "build" / "report.html"
    rep = ["pipelines.report", f"results={results}", f"figures={tmp_path / 'nofigs'}",
           f"reconstruction={notes}", f"out={html}"]
    assert _run(rep).returncode == 0
    notes.write_text("# notes\n\nsecond\n")  # an input changes: the report is stale
    old = io.read_json(html.with_suffix(".json"))
    log = tmp_path / "points.log"
    seen = []  # the write points of each killed run
    for k in range(1, 20):
        log.unlink(missing_ok=True)
        p = _run(rep, STPPC_FAULT=f"kill@{k}", STPPC_FAULT_LOG=str(log))
        points = [line.split(" ", 2)[2] for line in log.read_text().splitlines()]
        if p.returncode == 0:
            break
        assert p.returncode == -signal.SIGKILL, (k, p.stdout + p.stderr)
        assert len(points) == k, (k, points)
        seen.append(points)
        rec = io.read_json(html.with_suffix(".json"))
        assert rec["key"] == old["key"], points[-1]  # the new record was not written
        matches = rec["files"]["report.html"]["sha256"] == store.file_sha256(html)
        replaced = any(q.endswith("report.html") for q in points[:-1])
        assert matches == (not replaced), points[-1]  # once replaced, the old record fails
    else:
        raise AssertionError(f"still killed at write point {k}")
    assert len(points) == k - 1 >= 3, points  # every write point of the run was killed
    assert all(s == points[:len(s)] for s in seen), (seen, points)
    at_html = next(i for i, q in enumerate(points, 1) if q.endswith("report.html"))
    assert at_html < len(points)  # the record comes after the HTML
    assert "reused" not in p.stdout, p.stdout + p.stderr
    assert store.verify(tmp_path / "build", strict=False, record_name="report.json") == []
    assert "second" in html.read_text() and _run(rep).stdout.count("reused") == 1


# ------------------------------------------------------------------ concurrent writers
def _wait_for_holder(target, name=store.LOCK_NAME, timeout=120):
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if (h := store.holder(target, name)) is not None:
            return h
        time.sleep(0.05)
    raise AssertionError(f"nobody took the lock of {target}")


def _wait_for_text(child, text, timeout=120):
    """Until ``child`` (:func:`start_cli`) has written ``text`` to its stderr."""
    import time

    t0 = time.monotonic()
    while text not in child.stderr_text():
        assert child.poll() is None, f"ended before it said {text!r}"
        assert time.monotonic() - t0 < timeout, f"never said {text!r}"
        time.sleep(0.05)


def _hold(args, target, name=store.LOCK_NAME, **env):
    """A writer of ``args`` stopped (SIGSTOP) while it holds the lock of ``target``, at its
    first write point: it holds the lock as long as the test needs, however loaded the
    machine, and finishes after SIGCONT. Returns it and its lock line."""
    first = _start(args, STPPC_FAULT="sleep@1", STPPC_FAULT_SLEEP="2", **env)
    held = _wait_for_holder(target, name)
    os.kill(first.pid, signal.SIGSTOP)
    return first, held


def _release(first):
    os.kill(first.pid, signal.SIGCONT)
    p = first.wait(300)
    assert p.returncode == 0, p.stdout + p.stderr


def test_second_writer_with_another_config_stops_naming_the_holder_same_config_reuses(
        tmp_path):
    out = tmp_path / "run"
    args = ["pipelines.simulate", *SHORT, f"out_dir={out}"]
    first, held = _hold(args, out)
    try:
        assert held.pid == first.pid
        other = _run([*args, OTHER])
        assert other.returncode == 3, other.stdout + other.stderr
        (line,) = other.stderr.strip().splitlines()
        assert f"being written by pid {first.pid} on " in line and "config hash" in line
        assert held.config_hash[:12] in line and "since" in line
        same = _start(args)  # waits for the first writer, then reuses its run
        _wait_for_text(same, "waiting")
    finally:
        _release(first)
    same = same.wait(300)
    assert same.returncode == 0 and "(reused)" in same.stdout, same.stdout + same.stderr
    rec = tracking.load_record(out)
    assert rec["pid"] == first.pid and store.verify(out) == []


def test_stale_lock_of_a_killed_writer_is_taken_over(tmp_path):
    out = tmp_path / "run"
    args = ["pipelines.simulate", *SHORT, f"out_dir={out}"]
    first = _start([*args, OTHER], STPPC_FAULT="sleep@1", STPPC_FAULT_SLEEP="60")
    _wait_for_holder(out)
    os.kill(first.pid, signal.SIGKILL)
    first.wait(60)
    p = _run(args)
    assert p.returncode == 0, p.stdout + p.stderr
    assert store.verify(out) == [] and store.holder(out) is None


def test_second_sweep_into_a_busy_sweep_directory_stops_and_loses_nothing(tmp_path):
    sweep = tmp_path / "sweep"
    a = ["pipelines.simulate", "-m", "saturation.u_max=18,20", *SHORT,
         f"hydra.sweep.dir={sweep}"]
    b = ["pipelines.simulate", "-m", "saturation.u_max=25,30", *SHORT,
         f"hydra.sweep.dir={sweep}"]
    first, held = _hold(a, sweep, store.SWEEP_LOCK_NAME)
    try:
        assert held.pid == first.pid
        second = _run(b)
        assert second.returncode == 3, second.stdout + second.stderr
        assert f"being written by pid {first.pid}" in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
    finally:
        _release(first)
    from stppc.store import catalog

    cat = catalog.load(sweep / "catalog.parquet")
    assert sorted(cat["cfg.saturation.u_max"]) == [18, 20]
    assert "saturation.u_max=18,20" in (sweep / "multirun.yaml").read_text()
    assert all(store.verify(sweep / j) == [] for j in ("0", "1"))


def test_reproduce_killed_before_the_compare_record_never_draws_from_a_mixed_run(tmp_path):
    """The case that started the run store: ``make reproduce ARGS=saturation.u_max=25``
    killed after the compare tables were written but before their record; a plain rerun
    must recompute compare (never call it reused) and draw fig6 from the tables of its own
    config."""
    res, build = tmp_path / "results", tmp_path / "build"
    base = ["pipelines.reproduce", "--results", str(res), "--build", str(build),
            "--only", "simulate,compare,figures", *SHORT, "figures:formats=[png]",
            "figures:dpi=150"]
    assert _run(base).returncode == 0
    p = _run([*base, "--replace", "saturation.u_max=25"], STPPC_FAULT="kill@4:.compare.stppc/")
    assert p.returncode == -signal.SIGKILL, p.stdout + p.stderr
    p = _run([*base, "--replace"])
    assert p.returncode == 0, p.stdout + p.stderr
    line = next(ln for ln in p.stdout.splitlines() if "compare" in ln and "s  " in ln)
    assert "reused" in line  # the kill left the plain run's compare as it was: reusable
    rec = tracking.load_record(res / "compare")
    assert rec["config"]["saturation"]["u_max"] == 17.5 and store.verify(res / "compare") == []
    assert io.parquet_metadata(res / "compare" / "trajectories.parquet")["config_hash"] == \
        rec["config_hash"]
    figs = tracking.load_record(build / "figures")
    assert figs["inputs"]["compare/trajectories.parquet"] == store.file_sha256(
        res / "compare" / "trajectories.parquet")


def test_reproduce_stops_at_a_stage_held_by_another_writer(tmp_path):
    """A stage whose directory another process writes with another config stops the driver
    there (exit 3, the holder named); the stages after it, which would read its results, are
    not run and write nothing."""
    results, build = tmp_path / "results", tmp_path / "build"
    holder, _ = _hold(["pipelines.simulate", *SHORT, OTHER, f"out_dir={results / 'simulate'}"],
                      results / "simulate")
    try:
        p = _run(["pipelines.reproduce", "--results", str(results), "--build", str(build),
                  "--only", "simulate,compare", *SHORT])
    finally:
        _release(holder)
    assert p.returncode == 3, p.stdout + p.stderr
    assert f"being written by pid {holder.pid}" in p.stdout
    assert "not run after it: compare" in p.stdout
    assert not (results / "compare").exists()
