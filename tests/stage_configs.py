"""Helpers of the stage tests: compose the compare/check configs like their entry points do
(plain dicts), and run an entry point in its own process or in a forked child."""

import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import compose_plain, load_kernels

ROOT = Path(__file__).resolve().parent.parent


def compose_stage(config_name: str, overrides=()) -> dict:
    """The plain config of the stage ``config_name`` (:func:`tests.conftest.compose_plain`)."""
    return compose_plain(overrides, config_name)


def run_module(module: str, *args, timeout=600) -> subprocess.CompletedProcess:
    """``python -m module args...`` from the repository root, output captured."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(ROOT / ".numba_cache")}
    return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, check=False,
                          capture_output=True, text=True, env=env, timeout=timeout)


def commit_run(target, record: dict, tables=None) -> dict:
    """Commit the run ``target`` the way a stage does (:class:`stppc.store.commit.Staging`): the
    parquet ``tables`` (name -> DataFrame) carry the config hash of ``record["config"]``
    (when it has one) and the record is written last with its manifest and seal, so that the
    readers verify it. Returns the sealed record."""
    from stppc.store import commit as store
    from stppc.store import tracking

    cfg = record.get("config")
    h = tracking.config_hash(cfg) if cfg is not None else None
    staging = store.Staging(target, h)
    for name, df in (tables or {}).items():
        staging.write_parquet(df, name)
    return staging.commit({**record, **({"config_hash": h} if h else {})})


# --------------------------------------------------------------------------- forked entry points
class Forked:
    """An entry point running in a forked child of the test process (:func:`start_cli`):
    ``pid``; :meth:`wait` returns a :class:`subprocess.CompletedProcess` whose ``returncode``
    is the exit status, or minus the signal that ended the child, as for a subprocess."""

    def __init__(self, pid, args, out: Path, err: Path, keep: bool):
        self.pid, self.args, self._out, self._err, self._keep = pid, args, out, err, keep
        self.returncode = None
        self._texts = None

    def stdout_text(self) -> str:
        """What the child has written to its stdout so far."""
        return self._texts[0] if self._texts else self._out.read_text(errors="replace")

    def stderr_text(self) -> str:
        """What the child has written to its stderr so far."""
        return self._texts[1] if self._texts else self._err.read_text(errors="replace")

    def poll(self):
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout=600) -> subprocess.CompletedProcess:
        import time

        deadline = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() > deadline:
                os.kill(self.pid, 9)
                os.waitpid(self.pid, 0)
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.01)
        if self._texts is None:
            self._texts = (self.stdout_text(), self.stderr_text())
            if not self._keep:
                self._out.unlink(missing_ok=True)
                self._err.unlink(missing_ok=True)
        return subprocess.CompletedProcess(self.args, self.returncode, *self._texts)


#: Imported in the test process before the first fork, so that no child imports them (numba,
#: scipy and pandas through the simulation and analysis code, matplotlib, which the figures
#: defer: seconds per child otherwise).
INHERITED = ("stppc.stages.simulate", "stppc.analysis.comparison", "stppc.store.tracking",
             "stppc.store.io", "matplotlib.figure", "matplotlib.backends.backend_agg")


def start_cli(module: str, *args, cwd=ROOT, env=None, logs=None,
              new_session=False) -> Forked:
    """Start ``python -m module args...`` as a fork of this process: the child runs the entry
    point as its ``if __name__ == "__main__"`` block does (``cli(main)``, or ``main(argv)``)
    with that ``sys.argv``, working directory and environment (default: this one's) and the
    signal handlers of a new interpreter, its stdout and stderr going to files (``logs``:
    their paths, kept; default: temporary ones), in a session of its own if ``new_session``.
    Everything up to the entry point is the command line's own path (Hydra's parsing,
    :func:`pipelines.common.cli`, the stage, the store's write points and ``STPPC_FAULT``);
    only the interpreter start-up and the imports (numba, pandas, Hydra: seconds per process)
    are inherited, already done. A test of the start-up itself, or of a child that must not
    share this process's state (a notebook kernel's), needs :func:`run_module`."""
    import importlib
    import signal
    import tempfile

    entry = importlib.import_module(module)  # imported here once, inherited by every child
    for name in INHERITED:
        importlib.import_module(name)
    from hydra.core.plugins import Plugins

    Plugins.instance()  # Hydra's scan of its plugins, once
    common = importlib.import_module("pipelines.common")
    load_kernels()

    if logs is None:
        fd, out = tempfile.mkstemp(prefix="stppc-cli-", suffix=".out")
        os.close(fd)
        out, err = Path(out), Path(out).with_suffix(".err")
    else:
        out, err = map(Path, logs)
    out.touch()
    err.touch()
    env = dict(os.environ if env is None else env)
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid:
        return Forked(pid, [module, *args], out, err, keep=logs is not None)
    code = 1
    try:  # the child: never returns into pytest
        if new_session:
            os.setsid()
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for s in (signal.SIGTERM, signal.SIGALRM):
            signal.signal(s, signal.SIG_DFL)
        for fd_no, path in ((1, out), (2, err)):
            f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd_no)
            os.close(f)
        sys.stdout = sys.__stdout__ = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(env)
        sys.argv = [str(Path(entry.__file__)), *map(str, args)]
        # the state a fresh process starts with (the parent may have run stages itself)
        common.reset_process_state()
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()
        try:
            if getattr(entry, "cli", None) is common.cli:  # a Hydra entry point: cli(main)
                common.cli(entry.main)
                code = 0
            else:  # main(argv): reproduce, the store's tools
                code = int(entry.main(list(map(str, args))) or 0)
        except SystemExit as exc:  # as the interpreter reports it
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:
                print(exc.code, file=sys.stderr)
        except KeyboardInterrupt:  # the interpreter's way: killed by SIGINT
            sys.stderr.flush()
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGINT)
        except BaseException:  # noqa: BLE001 - the interpreter's report of an uncaught error
            import traceback

            traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def run_cli(module: str, *args, cwd=ROOT, env=None, timeout=600) -> subprocess.CompletedProcess:
    """:func:`start_cli` and wait: ``python -m module args...`` without a new interpreter."""
    return start_cli(module, *args, cwd=cwd, env=env).wait(timeout)
