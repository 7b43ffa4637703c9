"""SIGINT and SIGTERM in every stage and in a writer waiting on the lock: one line naming the
stage and what was kept, exit status 130 / 143, no child process left, no staging left, the
last good run byte-identical. Processes of their own, stopped at a write point that sleeps
(``STPPC_FAULT=sleep@K``, logged by ``STPPC_FAULT_LOG``) or while they wait: forked children
of the test process in sessions of their own (:func:`tests.stage_configs.start_cli`: the
command line's own path without an interpreter start-up), and real processes where the
start-up or a notebook kernel is part of the case. A joblib sweep's loky workers are always
real interpreters (the launcher starts them), whichever way its driving process started."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from stppc.store import commit as store
from tests.stage_configs import start_cli

pytestmark = [pytest.mark.cli, pytest.mark.faults]

ROOT = Path(__file__).resolve().parent.parent
SHORT = ["solver.t_end=1"]
CODE = {signal.SIGINT: 130, signal.SIGTERM: 143}


def _env(**extra):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("STPPC_", "HYDRA_FULL_ERROR"))}
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _start(args, tmp_path, fault=None, cwd=ROOT, real=False, **env):
    """Start ``python -m args`` with SIGINT at its default (a background shell ignores it),
    in a session of its own (for a process-group Ctrl-C): a forked child, or a ``real``
    process."""
    log = tmp_path / f"faults-{time.monotonic_ns()}.log"
    extra = {"STPPC_FAULT_LOG": log, **env}
    if fault:
        extra.update(STPPC_FAULT=fault, STPPC_FAULT_SLEEP=120)
    if not real:
        p = start_cli(*args, cwd=cwd, env=_env(**extra), new_session=True,
                      logs=(log.with_suffix(".out"), log.with_suffix(".err")))
        p.fault_log = log
        return p
    # its own session (signals reach only it); SIGINT at its default (a background job of a
    # shell would ignore it); the output files stay open as long as the process runs
    p = subprocess.Popen([sys.executable, "-m", *args], cwd=cwd, env=_env(**extra),
                         stdout=open(log.with_suffix(".out"), "w"),  # noqa: SIM115
                         stderr=open(log.with_suffix(".err"), "w"),  # noqa: SIM115
                         start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # noqa: PLW1509
    p.fault_log = log
    p.stderr_text = lambda: log.with_suffix(".err").read_text()
    p.stdout_text = lambda: log.with_suffix(".out").read_text()
    return p


def _wait_for(cond, p, timeout=240, what="the fault point"):
    deadline = time.monotonic() + timeout
    while not cond():
        if p.poll() is not None:
            pytest.fail(f"ended before {what}: rc {p.returncode}\n{p.stdout_text()[-2000:]}\n"
                        f"{p.stderr_text()[-2000:]}")
        assert time.monotonic() < deadline, f"{what} not reached"
        time.sleep(0.05)


def _at_point(p, k=1, match=""):
    """Wait until the process sleeps at its ``k``-th (matching) write point."""
    def reached():
        try:
            lines = [ln for ln in p.fault_log.read_text().splitlines() if match in ln]
        except FileNotFoundError:
            return False
        return len(lines) >= k
    _wait_for(reached, p)
    time.sleep(0.3)  # into the sleep


def _tree(pid):
    """The live descendants of ``pid`` (psutil when installed, else /proc)."""
    from pipelines.common import descendants

    return descendants(pid)


def _stop(p, sig, group=False):
    kids = _tree(p.pid)
    (os.killpg if group else os.kill)(p.pid, sig)
    p.wait(timeout=120)
    out, err = p.stdout_text(), p.stderr_text()
    from pipelines.common import process_running

    deadline = time.monotonic() + 10  # the loky resource tracker ends once its pipe closes
    while any(process_running(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = [k for k in kids if process_running(k)]
    for k in alive:
        os.kill(k, signal.SIGKILL)
    return out, err, alive


def _one_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _no_staging(*targets):
    for t in targets:
        side = store.sidecar(t)
        left = [p.name for p in side.iterdir() if p.name.startswith(store.STAGING_PREFIX)] \
            if side.is_dir() else []
        assert not left, left
    for t in targets:
        if Path(t).is_dir():
            for side in Path(t).glob(f".*{store.SIDECAR_SUFFIX}"):
                assert not list(side.glob(f"{store.STAGING_PREFIX}*")), side


def _snapshot(d):
    d = Path(d)
    return {str(p.relative_to(d)): p.read_bytes() for p in d.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A short result set (simulate, compare) made once."""
    from pipelines import reproduce

    base = tmp_path_factory.mktemp("set")
    res = base / "results"
    assert reproduce.main(["--results", str(res), "--build", str(base / "build"), "--only",
                           "simulate,compare", *SHORT]) == 0
    return res


def _copy(good, tmp_path):
    res = tmp_path / "results"
    shutil.copytree(good, res)
    return res


# ------------------------------------------------------------------ simulation stages
@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_simulate_interrupted_keeps_the_last_good_run(good, tmp_path, sig):
    res = _copy(good, tmp_path)
    target = res / "simulate"
    before = _snapshot(target)
    p = _start(["pipelines.simulate", f"out_dir={target}", "solver.t_end=1.5", "force=true"], tmp_path,
               "sleep@1")
    _at_point(p)
    _, err, alive = _stop(p, sig)
    assert p.returncode == CODE[sig], err
    assert _one_line(err) == f"simulate: interrupted; the last good run in {target} is kept"
    assert _snapshot(target) == before and not alive
    _no_staging(target)


@pytest.mark.timeout(300)
def test_simulate_interrupted_into_a_new_directory_writes_nothing(tmp_path):
    target = tmp_path / "new"
    p = _start(["pipelines.simulate", f"out_dir={target}", *SHORT], tmp_path, "sleep@1")
    _at_point(p)
    _, err, _ = _stop(p, signal.SIGTERM)
    assert p.returncode == 143
    assert _one_line(err) == f"simulate: interrupted; nothing was written to {target}"
    assert not target.exists() or not any(target.iterdir())
    _no_staging(target)


@pytest.mark.timeout(400)
@pytest.mark.parametrize("stage, sig", [("compare", signal.SIGTERM),
                                        ("robustness", signal.SIGINT)])
def test_compare_and_robustness_interrupted(good, tmp_path, stage, sig):
    res = _copy(good, tmp_path)
    target = res / stage
    existed = target.is_dir()
    before = _snapshot(target) if existed else None
    extra = ["robustness.samples=2", "robustness.check_samples=1",
             "robustness.calibration.maxiter=1"] if stage == "robustness" else []
    p = _start([f"pipelines.{stage}", f"out_dir={target}", *SHORT, *extra, "force=true"], tmp_path, "sleep@1")
    _at_point(p)
    _, err, alive = _stop(p, sig)
    assert p.returncode == CODE[sig], err
    kept = (f"the last good run in {target} is kept" if existed
            else f"nothing was written to {target}")
    assert _one_line(err) == f"{stage}: interrupted; {kept}"
    assert not alive
    if existed:
        assert _snapshot(target) == before
    _no_staging(target)


def _handles_sigterm(pid) -> bool:
    """Whether ``pid`` catches SIGTERM (/proc: its ``SigCgt`` mask): a forked child starts
    with SIGTERM at its default, and :func:`pipelines.common.cli` installs its handler."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next(int(ln.split()[1], 16) for ln in status.splitlines()
                if ln.startswith("SigCgt:"))
    return bool(mask & (1 << (signal.SIGTERM - 1)))


@pytest.mark.timeout(400)
def test_check_interrupted_writes_nothing(tmp_path):
    """A forked child (its imports done): SIGINT once the command line's handlers are in
    place, while it composes or computes (``solver.t_end=200`` computes for seconds)."""
    p = _start(["pipelines.check", "solver.t_end=200"], tmp_path)
    _wait_for(lambda: _handles_sigterm(p.pid), p, what="the stage's signal handlers")
    time.sleep(1)  # into the computation
    _, err, alive = _stop(p, signal.SIGINT)
    assert p.returncode == 130, err
    assert _one_line(err) == "check: interrupted; nothing was written" and not alive


# ------------------------------------------------------------------ a writer waiting on the lock
@pytest.mark.timeout(400)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_writer_waiting_on_the_lock_stops_in_one_line(good, tmp_path, sig):
    res = _copy(good, tmp_path)
    target = res / "simulate"
    before = _snapshot(target)
    args = ["pipelines.simulate", f"out_dir={target}", "solver.t_end=1.5", "force=true"]
    holder = _start(args, tmp_path, "sleep@1")
    _at_point(holder)
    held = store.holder(target)
    waiter = _start(args, tmp_path)
    _wait_for(lambda: "waiting:" in waiter.stderr_text(), waiter, what="the wait")
    time.sleep(0.5)  # into the lock wait
    _, err, _ = _stop(waiter, sig)
    assert waiter.returncode == CODE[sig], err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err and lines[0].startswith("waiting:"), err
    assert lines[1:] == [f"simulate: interrupted; the last good run in {target} is kept"]
    assert store.holder(target) == held  # the holder's line is left as it was
    _stop(holder, signal.SIGTERM)
    assert holder.returncode == 143 and _snapshot(target) == before
    _no_staging(target)


# ------------------------------------------------------------------ sweeps and their workers
@pytest.mark.timeout(500)
@pytest.mark.parametrize("sig, group", [
    # a SIGTERM to the driver alone (a scheduler's stop) is the slower case: make test-slow
    pytest.param(signal.SIGTERM, False, marks=pytest.mark.slow),
    (signal.SIGINT, True),  # a Ctrl-C to the whole process group
])
def test_joblib_sweep_interrupted_ends_every_worker(tmp_path, sig, group):
    sweep = tmp_path / "sweep"
    # a real driving process, as a user's: a forked one leaves loky's resource tracker to
    # report a leaked semaphore on a group Ctrl-C (a second stderr line)
    p = _start(["pipelines.ablate", "-m", "hydra/launcher=joblib", f"hydra.sweep.dir={sweep}",
                "observer=on,off", "aux=on,off", *SHORT], tmp_path, "sleep@1:trajectories",
               real=True)
    _at_point(p, 1, "trajectories")
    assert len(_tree(p.pid)) >= 2  # the loky workers
    _, err, alive = _stop(p, sig, group=group)
    assert p.returncode == CODE[sig], err
    line = _one_line(err)  # a Ctrl-C of the whole group too: the workers stay quiet
    assert line.startswith("ablate: interrupted; ") and str(sweep) in line
    assert not alive, alive
    _no_staging(sweep)


def test_a_worker_killed_after_its_grace_leaves_no_staging(tmp_path):
    """A sweep worker that does not end within its grace (its stop handler cannot run: here
    it ignores SIGTERM; in a sweep, a worker inside numba's loading of a kernel) is killed,
    and the driver removes the staging it had open; a live writer's staging stays."""
    from pipelines import common

    job = tmp_path / "sweep" / "0"
    job.parent.mkdir()
    ready = tmp_path / "ready"
    pid = os.fork()
    if pid == 0:  # the stuck worker
        try:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            store.Staging(job, None)
            ready.touch()
            time.sleep(60)
        finally:
            os._exit(0)
    try:
        deadline = time.monotonic() + 30
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [p.name for p in store.sidecar(job).iterdir()
                if p.name.startswith(f"{store.STAGING_PREFIX}{store.host_name()}~{pid}~")]
        live = store.Staging(job, None)  # this process's own, open
        assert common.end_children(grace_s=0.2, roots=[job.parent]) == [pid]
        os.waitpid(pid, 0)
        left = [p for p in store.sidecar(job).iterdir() if p.name.startswith(store.STAGING_PREFIX)]
        assert left == [live.dir]
        live.discard()
    finally:
        try:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass


@pytest.mark.timeout(500)
def test_ablate_driver_sigterm_ends_its_sweeps_and_workers(tmp_path):
    target = tmp_path / "ablate"
    p = _start(["pipelines.ablate", f"out_dir={target}", *SHORT], tmp_path,
               "sleep@1:trajectories")
    _at_point(p, 1, "trajectories")
    assert _tree(p.pid)  # the sweep process
    _, err, alive = _stop(p, signal.SIGTERM)
    assert p.returncode == 143, err
    assert _one_line(err).startswith("ablate: interrupted; ") and not alive
    _no_staging(target)


# ------------------------------------------------------------------ derived stages and driver
@pytest.mark.timeout(400)
def test_figures_interrupted_is_never_swallowed(good, tmp_path):
    out = tmp_path / "figures"
    p = _start(["pipelines.figures", f"results={good}", f"out_dir={out}", "formats=[png]",
                "dpi=150"], tmp_path, "sleep@2")
    _at_point(p, 2)
    _, err, _ = _stop(p, signal.SIGINT)
    assert p.returncode == 130, err
    assert _one_line(err) == f"figures: interrupted; nothing was written to {out}"
    _no_staging(out)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_report_interrupted_ends_its_kernel(good, tmp_path):
    """A real process (its notebook kernel must not share the test process's state), with
    no figures directory: the kernel starts and runs the notebook all the same."""
    out = tmp_path / "build" / "report.html"
    p = _start(["pipelines.report", f"results={good}", f"figures={tmp_path / 'figures'}",
                f"out={out}"], tmp_path, real=True)

    def kernel():
        for k in _tree(p.pid):
            try:
                if b"ipykernel" in Path(f"/proc/{k}/cmdline").read_bytes():
                    return True
            except OSError:
                pass
        return False

    _wait_for(kernel, p, what="the notebook kernel")
    time.sleep(1)
    _, err, alive = _stop(p, signal.SIGTERM)
    assert p.returncode == 143, err
    assert _one_line(err).startswith("report: interrupted; ") and not alive


@pytest.mark.timeout(400)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_reproduce_interrupted_names_the_stage(good, tmp_path, sig):
    res = _copy(good, tmp_path)
    before = _snapshot(res / "simulate")
    p = _start(["pipelines.reproduce", "--results", str(res), "--build", str(tmp_path / "b"),
                "--only", "simulate", "--force", *SHORT], tmp_path, "sleep@1")
    _at_point(p)
    _, err, alive = _stop(p, sig)
    assert p.returncode == CODE[sig], err
    assert _one_line(err) == ("reproduce: interrupted in simulate; the last good run in "
                              f"{res / 'simulate'} is kept")
    assert _snapshot(res / "simulate") == before and not alive
    _no_staging(res / "simulate")


@pytest.mark.timeout(300)
def test_a_second_signal_during_the_cleanup_changes_nothing(good, tmp_path):
    res = _copy(good, tmp_path)
    target = res / "simulate"
    before = _snapshot(target)
    p = _start(["pipelines.simulate", f"out_dir={target}", "solver.t_end=1.5", "force=true"], tmp_path,
               "sleep@1")
    _at_point(p)
    os.kill(p.pid, signal.SIGINT)
    for _ in range(5):
        time.sleep(0.01)
        try:
            os.kill(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            break
    p.wait(timeout=120)
    err = p.stderr_text()
    assert p.returncode == 130, err
    assert _one_line(err).startswith("simulate: interrupted; the last good run")
    assert _snapshot(target) == before
    _no_staging(target)


@pytest.mark.timeout(300)
def test_interrupted_outside_the_repository_and_before_any_stage(tmp_path):
    p = _start(["pipelines.simulate", f"out_dir={tmp_path / 'x'}", *SHORT], tmp_path, cwd=tmp_path,
               real=True, PYTHONPATH=str(ROOT))
    time.sleep(0.5)  # still importing or composing: nothing written
    _, err, _ = _stop(p, signal.SIGTERM)
    assert p.returncode in (143, -signal.SIGTERM)  # before Python set up its handler: killed
    if p.returncode == 143:
        assert _one_line(err).startswith("simulate: interrupted; nothing was written")
    assert not (tmp_path / "x").exists() and not (tmp_path / "outputs").exists()


def test_a_long_run_without_a_bar_is_cut_into_short_kernel_calls(monkeypatch):
    """A signal is handled between two kernel calls: a run estimated at minutes is cut into
    calls of about a second even without a progress bar; a short run stays one call."""
    from stppc.config.scenario import build_problem
    from stppc.engine import preflight, simulate
    from tests.conftest import compose_plain

    calls = {}

    def record(problem, n_steps, stride, chunk, parallel, show, out, status):
        calls.update(n_steps=n_steps, chunk=chunk, show=show)

    monkeypatch.setattr(simulate, "_integrate", record)
    monkeypatch.setattr(simulate, "_status", lambda *a: None)
    monkeypatch.setattr(simulate.progress_bars, "enabled", lambda: False)
    simulate.run_rk4(build_problem(compose_plain(["solver.t_end=2"])))
    assert calls["chunk"] > calls["n_steps"]  # one call
    long_cfg = compose_plain(["solver.t_end=20000", "solver.sample_dt=1"])
    simulate.run_rk4(build_problem(long_cfg))
    problem = build_problem(long_cfg)
    est = preflight.from_counts(calls["n_steps"], 20001, problem.n_agents, problem.order, 1)
    per_call = est.seconds * calls["chunk"] / calls["n_steps"]
    assert not calls["show"] and est.seconds > 5 * simulate.STOP_CHUNK_SECONDS
    assert 0.5 * simulate.STOP_CHUNK_SECONDS <= per_call <= 1.5 * simulate.STOP_CHUNK_SECONDS
