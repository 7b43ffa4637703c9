"""Shared plumbing of the Hydra entry points: config registration, conversion to plain
dicts, uniform handling of bad input (one message, non-zero exit, nothing written: :func:`guarded`
inside the task, :func:`cli` around Hydra's own command-line errors), the run record's job
context (:func:`run_stage`) and the sweep callback (:class:`SweepTracking`).

Every entry point ends with ``cli(main)``::

    @hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
    @guarded
    def main(cfg): ...

    if __name__ == "__main__":
        cli(main)
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import json
import os
import re
import shutil
import signal
import sys
import threading
import time
import warnings
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path

import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from stppc.config import loader
from stppc.engine import progress
from stppc.errors import ConfigError
from stppc.store import commit as store
from stppc.store import io, osutil, tracking
from stppc.store.commit import RunBusy, process_alive

ROOT = Path(__file__).resolve().parent.parent
CONF_DIR = str(ROOT / "conf")
EXIT_BAD_INPUT = 2
#: A stage failed (its attempt is recorded, the last good run kept).
EXIT_FAILED = 1
#: The run or sweep directory is held by another writer with a different config.
EXIT_BUSY = 3
#: Set next to ``HYDRA_FULL_ERROR=1`` by :func:`cli` (children inherit both): the full-error
#: mode is ours, not the user's, so a child entry point still reports bad input in one line.
CLI_MARK = "STPPC_CLI_FULL_ERROR"
#: The multirun started in this process (``(callback, config)``), for :func:`cli` to summarise
#: a sweep whose jobs failed (Hydra then skips ``on_multirun_end``).
_ACTIVE_SWEEP: list = []
#: True once a task or a multirun has started in this process (errors before that come from
#: Hydra reading the command line).
_STARTED = [False]
#: Set by a driver whose several multiruns into one sweep directory are one sweep (the
#: ablation stage's standard set): the sweep identity (:func:`sweep_identity`) is then this.
SWEEP_SET_ENV = "STPPC_SWEEP_SET"
#: The sweep a sweep directory holds, in its sidecar: identity, job name, since when and
#: ``state`` (``running`` until the driver ends, then ``ended``).
SWEEP_MARK = "sweep.json"
#: The identity of the sweep this job process belongs to (set by :class:`SweepTracking`).
_JOB_SWEEP: list = [None]

# conf/hydra/launcher/{joblib,submitit_local,submitit_slurm}.yaml carry the plugins' names, so
# that `hydra/launcher=joblib` selects them; Hydra then also checks them against the plugin's
# schema of that name (they spell out every field, so they hold without it) and warns.
warnings.filterwarnings("ignore", category=UserWarning,
                        message=r"\s*'hydra/launcher/\w+' is validated against ConfigStore")


def register_configs(names=("stppc_schema",)) -> None:
    """Register the structured-config schemas ``names`` and the ``${stppc_root:}`` resolver
    with Hydra (:func:`stppc.config.loader.register`, the one place that does). Each entry
    point registers the schemas its config needs (:func:`stppc.config.loader.schemas_of`):
    the simulation schema loads numba (the designs), which the figures and report stages do
    not need."""
    loader.register(names)


register_configs(())  # the resolver only


def plain(cfg: DictConfig) -> dict:
    """Resolved config as a plain dict, without the ``hydra`` node (:func:`stppc.config.loader.plain`:
    undeclared ``+key`` additions and values that do not resolve are bad input)."""
    return loader.plain(cfg)


def overrides() -> list[str]:
    try:
        return list(HydraConfig.get().overrides.task)
    except ValueError:
        return []


def job_info() -> dict:
    """The Hydra job of this process for the run record: name, mode, launcher and, in a
    multirun, the job number, job id and sweep directory."""
    try:
        hc = HydraConfig.get()
    except ValueError:
        return {}
    target = OmegaConf.select(hc, "launcher._target_", default="") or ""
    info = {"name": OmegaConf.select(hc, "job.name", default=None),
            "mode": "multirun" if hc.mode == RunMode.MULTIRUN else "run",
            "launcher": target.rsplit(".", 1)[-1] or None}
    if hc.mode == RunMode.MULTIRUN:
        info.update(num=OmegaConf.select(hc, "job.num", default=None),
                    id=OmegaConf.select(hc, "job.id", default=None),
                    sweep_dir=os.path.abspath(str(hc.sweep.dir)))
        if _JOB_SWEEP[0]:
            info["sweep_identity"] = _JOB_SWEEP[0]
    return info


def run_stage(stage: str, fn, cfg: DictConfig) -> dict:
    """Run a stage function ``fn(cfg_dict, out_dir, overrides=...)`` as a tracked job (the
    stage functions commit their run through :func:`stppc.store.tracking.tracked_run`: location
    checked, writer's lock, verified reuse, preflight, atomic commit, failed attempts kept
    beside the run), with the Hydra job in the run record, and print one line of what
    happened (``(reused)`` when a finished run was found and nothing was recomputed)."""
    out = cfg.out_dir
    args = plain(cfg)
    with tracking.job_context(job_info()):
        rec = fn(args, out, overrides=overrides())
    print(f"{stage}: {rec['status']}{' (reused)' if rec.get('reused') else ''} -> {out}")
    return rec


def _plain_node(node):
    return OmegaConf.to_container(node, resolve=False) if isinstance(node, DictConfig) else node


def sweep_identity(config: DictConfig) -> str:
    """sha256 of what a multirun computes: its config name, sweeper parameters and task
    overrides (the sweep directory itself excluded), or the set named by
    :data:`SWEEP_SET_ENV` (several multiruns of one driver). Two launches with the same
    identity are the same sweep: the second waits and reuses; another identity is refused
    while the first runs, and later finds the first moved aside (:class:`SweepTracking`)."""
    if os.environ.get(SWEEP_SET_ENV):
        return hashlib.sha256(f"set:{os.environ[SWEEP_SET_ENV]}".encode()).hexdigest()
    ident = {"job": OmegaConf.select(config, "hydra.job.name", default=None),
             "config_name": OmegaConf.select(config, "hydra.job.config_name", default=None),
             "params": _plain_node(OmegaConf.select(config, "hydra.sweeper.params",
                                                    default=None)),
             "overrides": sorted(o for o in config.hydra.overrides.task
                                 if not o.startswith("hydra.sweep.dir="))}
    return hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()


def sweep_size(config: DictConfig) -> int | None:
    """Number of jobs of a basic-sweeper multirun (None for other sweepers or when the
    overrides cannot be expanded here)."""
    if not str(OmegaConf.select(config, "hydra.sweeper._target_", default="")).endswith(
            "BasicSweeper"):
        return None
    try:
        # deferred: Hydra only inside a running Hydra app
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
        from hydra.core.override_parser.overrides_parser import OverridesParser

        params = OmegaConf.select(config, "hydra.sweeper.params", default=None) or {}
        args = [f"{k}={v}" for k, v in params.items()] + list(config.hydra.overrides.task)
        parsed = OverridesParser.create().parse_overrides(args)
        return sum(len(b) for b in BasicSweeper.split_arguments(parsed, None))
    except Exception:  # noqa: BLE001 - the count only feeds a progress bar
        return None


class SweepTracking(Callback):
    """Hydra callback of every multirun (``hydra.callbacks.tracking`` in ``conf/config.yaml``).

    At the start it takes the sweep directory for this sweep (:func:`claim_sweep_dir`: a
    finished sweep of another identity there is moved aside into the sidecar, an unfinished
    one, a run of a stage or files the store did not write are refused in one line), exports
    ``hydra.job.env_set`` (the launcher configs' thread caps and numba cache) into the
    environment, so that worker processes spawned by the launcher inherit them before they
    import numpy or numba, and starts a progress bar fed by the run records appearing in the
    sweep directory. Every job's record carries the sweep's identity. At the end it writes
    the sweep's catalog (``<sweep dir>/<catalog>``) and prints one line: jobs, statuses,
    computed and reused.

    Parameters
    ----------
    catalog : str or None
        File name of the sweep catalog inside the sweep directory; None: none.
    """

    def __init__(self, catalog: str | None = "catalog.parquet", poll_s: float = 0.5):
        self.catalog = catalog
        self.poll_s = poll_s
        self._started = None
        self._poller = None
        self._lock = None
        self._identity = None

    def __getstate__(self):  # the callback travels to the jobs; the bar and lock stay here
        return {**self.__dict__, "_poller": None, "_lock": None}

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        # deferred: the catalog loads pandas; only a sweep's summary needs it
        from stppc.store import catalog

        sweep_dir = Path(str(config.hydra.sweep.dir))
        self._identity = ident = sweep_identity(config)
        # one sweep per sweep directory: held until the end of this process's multirun.
        # Hydra turns a callback's exceptions into warnings, so a refusal exits from here.
        try:
            where = store.check_target(sweep_dir, key="hydra.sweep.dir", container=True)
        except ConfigError as exc:
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(EXIT_BAD_INPUT)
        self._lock = store.lock(where, ident, f"sweep {config.hydra.job.name}",
                                name=store.SWEEP_LOCK_NAME)
        try:
            self._lock.__enter__()
        except RunBusy as exc:
            self._lock = None
            print(f"error: sweep {exc}", file=sys.stderr)
            sys.exit(EXIT_BUSY)
        try:
            for line in claim_sweep_dir(where, ident, str(config.hydra.job.name)):
                print(f"note: {line}", file=sys.stderr)
        except (ConfigError, OSError) as exc:  # OSError: the old sweep could not be moved
            self._lock.__exit__(None, None, None)
            self._lock = None
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(EXIT_BAD_INPUT if isinstance(exc, ConfigError) else EXIT_FAILED)
        env = OmegaConf.to_container(config.hydra.job.env_set, resolve=True) or {}
        os.environ.update({str(k): str(v) for k, v in env.items()})
        self._started = datetime.now().astimezone()
        self._poller = progress.Poller(lambda: catalog.count_records(sweep_dir),
                                       total=sweep_size(config), desc=config.hydra.job.name,
                                       interval=self.poll_s)
        _ACTIVE_SWEEP[:] = [self, config]
        _STARTED[0] = True

    def on_job_start(self, config: DictConfig, **kwargs) -> None:
        _JOB_SWEEP[0] = self._identity  # in the job's process: into its run record

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        _ACTIVE_SWEEP.clear()
        self.summarise(config)

    def summarise(self, config: DictConfig, failed: bool = False) -> None:
        """Write the sweep catalog and print the sweep's line. With ``failed`` (a job raised,
        so Hydra skipped ``on_multirun_end``; called by :func:`cli`), the line also counts
        the jobs that left no run record."""
        if self._poller is not None:
            self._poller.close()
            self._poller = None
        try:
            self._write_summary(config, failed)
        finally:
            if self._lock is not None:
                _mark_sweep(Path(str(config.hydra.sweep.dir)), self._identity,
                            str(config.hydra.job.name), "ended")
                self._lock.__exit__(None, None, None)
                self._lock = None

    def _write_summary(self, config: DictConfig, failed: bool) -> None:
        # deferred: the catalog loads pandas; only a sweep's summary needs it
        from stppc.store import catalog

        if not self.catalog:
            return
        sweep_dir = Path(str(config.hydra.sweep.dir))
        df = catalog.build([sweep_dir], sweep_dir / self.catalog)
        starts = [datetime.fromisoformat(s) for s in df["start"].dropna()]
        computed = sum(s >= self._started for s in starts)  # records started by this sweep
        statuses = ", ".join(f"{n} {k}" for k, n in df["status"].value_counts().items())
        missing = ""
        total = sweep_size(config)
        if failed and total is not None and total > len(df):
            missing = f"; {total - len(df)} of {total} jobs left no run record"
        print(f"sweep {sweep_dir}: {len(df)} runs ({statuses}); {computed} computed, "
              f"{len(df) - computed} reused{missing}; catalog {sweep_dir / self.catalog}")


def _read_mark(sweep_dir: Path) -> dict | None:

    try:
        mark = json.loads((store.sidecar(sweep_dir) / SWEEP_MARK).read_text())
    except (OSError, ValueError):
        return None
    return mark if isinstance(mark, dict) else None


def _mark_sweep(sweep_dir: Path, identity: str | None, job: str, state: str) -> None:
    """Write the sweep directory's :data:`SWEEP_MARK` (atomically)."""

    try:
        io.write_json({"identity": identity, "job": job, "state": state,
                       "since": tracking.now_iso()}, store.sidecar(sweep_dir) / SWEEP_MARK)
    except OSError as exc:  # the sweep's results are written; only the mark is missing
        print(f"warning: could not mark {sweep_dir} as {state}: {exc}", file=sys.stderr)


#: What a sweep directory may hold besides job runs: the launcher's and the store's files.
_SWEEP_FILES = ("multirun.yaml", "catalog.parquet", ".submitit", "run.json",
                "ablation_summary.parquet")


def _sweep_entries(sweep_dir: Path) -> tuple[list[Path], list[str], set]:
    """(entries, names of files the store did not write, sweep identities of the job
    records) of a sweep directory."""
    entries, foreign, idents = [], [], set()
    if not sweep_dir.is_dir():
        return entries, foreign, idents
    for e in sorted(sweep_dir.iterdir()):
        entries.append(e)
        if e.name in _SWEEP_FILES or store._is_ours(e) or (
                e.is_dir() and e.name.endswith(store.SIDECAR_SUFFIX)):
            continue
        if e.is_dir() and (e / tracking.RECORD_NAME).is_file():
            rec = tracking.read_record_quietly(e)
            idents.add(((rec or {}).get("job") or {}).get("sweep_identity"))
        elif not (e.is_dir() and not any(e.iterdir())):  # Hydra makes job dirs empty
            foreign.append(e.name)
    return entries, foreign, idents


def claim_sweep_dir(sweep_dir, identity: str, job: str) -> list[str]:
    """Under the sweep lock, before any job: make ``sweep_dir`` this sweep's.

    A sweep directory is bound to one sweep (its :func:`sweep_identity`, kept in
    :data:`SWEEP_MARK` in its sidecar). The same sweep resumes and reuses its jobs. A
    *finished* sweep of another identity is moved aside whole into the sidecar's
    ``moved-aside/`` (returned line says where), so that its jobs never mix with this
    sweep's in the catalog or a summary. Raises :class:`ConfigError` naming
    ``hydra.sweep.dir`` for an unfinished sweep of another identity (its driver was killed:
    rerun it to finish it) and for files the store did not write."""
    sweep_dir = Path(sweep_dir)
    held = tracking.read_record_quietly(sweep_dir)
    if held is not None and "children" not in held and "sweeps" not in held:
        raise ConfigError("hydra.sweep.dir", str(sweep_dir), f"holds a run of the "
                          f"{held.get('stage')} stage, not a sweep; choose another directory")
    entries, foreign, idents = _sweep_entries(sweep_dir)
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise ConfigError("hydra.sweep.dir", str(sweep_dir), f"holds files that are not "
                          f"stppc runs ({shown}); choose a new or empty directory")
    mark = _read_mark(sweep_dir)
    other = (mark is not None and mark.get("identity") != identity) or         bool(idents - {None, identity})
    lines = []
    if other and entries:
        if mark is not None and mark.get("state") == "running" and                 mark.get("identity") != identity:
            raise ConfigError("hydra.sweep.dir", str(sweep_dir), f"holds an unfinished "
                              f"sweep of another identity ({mark.get('job')}, started "
                              f"{mark.get('since')}); rerun that sweep to finish it, or "
                              "choose another sweep directory")
        dest = store.set_aside(sweep_dir, entries)
        lines.append(f"{sweep_dir} held a finished sweep of another identity "
                     f"({(mark or {}).get('job') or 'an earlier sweep'}); moved it to {dest}")
    _mark_sweep(sweep_dir, identity, job, "running")
    return lines


def _remove_if_empty(path, parents_below=None) -> None:
    """Remove ``path`` if it is an empty directory, then those of its parents below
    ``parents_below`` that are (now) empty. A path the file system refuses (too long, say:
    the error already names it) is left alone."""
    try:
        _remove_empty(path, parents_below)
    except OSError:
        pass


def _remove_empty(path, parents_below) -> None:
    p = Path(path).absolute()
    if p.is_dir() and not any(p.iterdir()):
        shutil.rmtree(p, ignore_errors=True)
    if parents_below is None:
        return
    stop = Path(parents_below).absolute()
    for parent in p.parents:
        if stop not in parent.parents or not parent.is_dir() or any(parent.iterdir()):
            break
        shutil.rmtree(parent, ignore_errors=True)


class JobInputError(ValueError):
    """Bad input of one multirun job, handed back to Hydra as the job's result (a plain
    message, so that it pickles across the launchers' process boundaries)."""


def _in_multirun() -> bool:
    try:
        return HydraConfig.get().mode == RunMode.MULTIRUN
    except ValueError:
        return False


def reset_process_state() -> None:
    """Forget what this process's earlier entry points left behind (a started task, a sweep,
    a signal received, a stage being written, the write-point count): the state a new
    interpreter starts with, for a forked child that runs an entry point."""
    osutil.reset_fault_count()
    _STOP["signum"] = None
    _STARTED[0] = False
    _WRITING.clear()
    _ACTIVE_SWEEP.clear()
    _JOB_SWEEP[0] = None


#: Exit status of a reader whose input does not verify (a failed stage's status).
EXIT_DAMAGED = 1


def stops_on_damage(stage: str):
    """Decorator of an entry point: an input that does not verify
    (:class:`stppc.store.commit.RunDamaged`) ends the process with one line naming the stage,
    the file and why, and :data:`EXIT_DAMAGED`."""
    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except store.RunDamaged as exc:
                print(f"error: {stage}: {exc}", file=sys.stderr)
                sys.exit(EXIT_DAMAGED)
        return inner
    return wrap


def guarded(fn):
    """Turn a :class:`ConfigError` into one line on stderr and exit status 2, leaving the
    output directory as it was (Hydra creates it empty before the task runs; an empty Hydra
    job directory apart from ``out_dir``, and its empty parents below the working directory,
    such as ``outputs/simulate/``, are removed too).

    In a multirun the bad job fails alone: the line names the job, the error goes back to
    Hydra as the job's result and the other jobs run; :func:`cli` reports it at the end.

    SIGINT and SIGTERM during the task (:func:`interruptible`) end the child processes and
    raise :class:`Interrupted` through the stage, which removes its staging; the task's
    target is noted (:func:`writing`) for the one line :func:`cli` prints."""

    @functools.wraps(fn)
    def wrapper(cfg: DictConfig):
        _STARTED[0] = True
        try:
            with interruptible():  # also in a launcher's worker process, for its staging
                return checked(cfg)
        except BaseException as exc:
            if _STOP["signum"] is None and not isinstance(exc, KeyboardInterrupt):
                raise
            # SIGINT, SIGTERM (Interrupted), or what the stop caused on its way out (a
            # library that turned it into its own error, a child that died): cli prints
            # the line
            writing(*_stage_target(cfg))
            out = OmegaConf.select(cfg, "out_dir", default=None, throw_on_resolution_failure=False)
            if out:
                _remove_if_empty(out)  # the job directory Hydra made, if nothing was committed
            if isinstance(exc, KeyboardInterrupt):
                raise
            raise Interrupted(_STOP["signum"]) from None

    def checked(cfg: DictConfig):
        try:
            return fn(cfg)
        except (tracking.StageFailed, RunBusy) as exc:
            if _user_full_error():
                raise
            out = OmegaConf.select(cfg, "out_dir", default=None)
            if out:
                _remove_if_empty(out)  # the job directory Hydra made; nothing was committed
            if _in_multirun():
                num = OmegaConf.select(HydraConfig.get(), "job.num", default="?")
                print(f"error: job {num}: {exc}", file=sys.stderr)
                raise JobFailed(str(exc)) from None
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(EXIT_FAILED if isinstance(exc, tracking.StageFailed) else EXIT_BUSY)
        except ConfigError as exc:
            out = OmegaConf.select(cfg, "out_dir", default=None)
            if out:
                _remove_if_empty(out)
            if job_dir := _hydra_output_dir():  # and the parents Hydra made below the cwd
                _remove_if_empty(job_dir, parents_below=Path.cwd())
            if _in_multirun():
                num = OmegaConf.select(HydraConfig.get(), "job.num", default="?")
                print(f"error: job {num}: {exc}", file=sys.stderr)
                raise JobInputError(str(exc)) from None
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(EXIT_BAD_INPUT)
        finally:
            _remove_unused_run_dir(cfg)

    return wrapper


def _user_full_error() -> bool:
    """``HYDRA_FULL_ERROR=1`` set by the user (not by :func:`cli`)."""
    return os.environ.get("HYDRA_FULL_ERROR") == "1" and os.environ.get(CLI_MARK) != "1"


def _remove_unused_run_dir(cfg: DictConfig) -> None:
    """Hydra creates its run directory (``outputs/<stage>/<time>/``) before the task; when
    the run went to an explicit ``out_dir`` elsewhere, remove it again if it stayed empty,
    with the empty parents Hydra made below the working directory."""
    job_dir = _hydra_output_dir()
    if not job_dir or _in_multirun():
        return
    try:
        out = OmegaConf.select(cfg, "out_dir", default=None)
    except Exception:  # noqa: BLE001 - an unresolvable out_dir was reported already
        out = None
    if out is not None and Path(str(out)).absolute() != Path(job_dir).absolute():
        _remove_if_empty(job_dir, parents_below=Path.cwd())


class JobFailed(RuntimeError):
    """A multirun job that failed (its attempt recorded) or found its directory held by
    another writer; a plain message, as :class:`JobInputError`."""


def _hydra_output_dir() -> str | None:
    try:
        return str(HydraConfig.get().runtime.output_dir)
    except (ValueError, AttributeError):
        return None


# ------------------------------------------------------------------ command-line errors
def _first_line(text) -> str:
    return next((ln.strip() for ln in str(text).splitlines() if ln.strip()), "")


def _override_text(key: str | None, message: str, args) -> str:
    """The override ``key=value`` an error is about: as Hydra quotes it in ``message``
    (``Error merging override solver.dt=abc``), else the command-line argument for the key
    Hydra names (``Could not override 'nosuch.key'``) or for ``key``."""
    m = re.search(r"override (\S+=.*)$", _first_line(message))
    if m:
        return m.group(1)
    m = re.search(r"override '([^']+)'", message)
    key = m.group(1) if m else key
    for a in args:
        k, sep, _ = a.partition("=")
        if sep and key and k.lstrip("+~") == key:
            return a
    return key or "?"


def _raised_in_hydra(exc: BaseException) -> bool:
    """True for an error Hydra itself raised while reading the command line, before any
    task or sweep of this process started."""
    tb, last = exc.__traceback__, None
    while tb is not None:
        last, tb = tb.tb_frame.f_code.co_filename, tb.tb_next
    return not _STARTED[0] and last is not None and f"{os.sep}hydra{os.sep}" in last


def _flag_values(args, *flags) -> list[str]:
    """Values of command-line flags given as ``-cp DIR`` or ``--config-path=DIR``."""
    out = []
    for k, a in enumerate(args):
        for f in flags:
            if a == f and k + 1 < len(args):
                out.append(args[k + 1])
            elif a.startswith(f"{f}="):
                out.append(a[len(f) + 1:])
    return out


def _config_file(config_path: str, args) -> Path | None:
    """The file of a config Hydra names as ``controller/stppc``, looked up as Hydra does:
    ``--config-dir`` first, then ``--config-path`` (relative: to the working directory or
    to ``pipelines/``, where the entry points are) or the default ``CONF_DIR``."""
    dirs = _flag_values(args, "--config-dir", "-cd")
    dirs += _flag_values(args, "--config-path", "-cp")[-1:] or [CONF_DIR]
    for d in dirs:
        for base in (Path(d).expanduser(), Path(__file__).resolve().parent / d):
            f = base / f"{config_path}.yaml"
            if f.is_file():
                return f
    return None


def _shown_path(path) -> str:
    """``path`` relative to the working directory when it is below it (conf/...)."""
    p = Path(path).absolute()
    try:
        return str(p.relative_to(Path.cwd().absolute()))
    except ValueError:
        return str(p)


def _value_in_file(path: Path, full_key: str):
    """(found, value) of the config key ``full_key`` as written in the file ``path``: the
    longest tail of the dotted key that the file holds (a group file holds ``tau`` for
    ``controller.tau``, a ``_global_`` one the full key)."""
    try:
        node = OmegaConf.load(path)
    except Exception:  # noqa: BLE001 - only used to quote the value
        return False, None
    parts = full_key.split(".")
    for k in range(len(parts)):
        v = OmegaConf.select(node, ".".join(parts[k:]), default=_ABSENT,
                             throw_on_resolution_failure=False)
        if v is not _ABSENT:
            return True, OmegaConf.to_container(v) if OmegaConf.is_config(v) else v
    return False, None


_ABSENT = object()


def _config_file_error(exc: BaseException, args) -> str | None:
    """One line for an error in a config file itself (not the command line): a YAML syntax
    error (file, line, column) or a value the schema refuses, which Hydra reports as ``In
    'controller/stppc': ValidationError raised while composing config`` (file, key, value)."""
    # deferred: Hydra only inside a running Hydra app
    from hydra.errors import ConfigCompositionException

    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        if mark is None:
            return f"invalid YAML: {_first_line(exc)}"
        what = _first_line(exc.problem or exc.context or "syntax error")
        opened = exc.context_mark if exc.problem_mark is not None else None
        if exc.context and opened is not None and opened.line != mark.line:
            what += f" ({exc.context} from line {opened.line + 1}, column {opened.column + 1})"
        return (f"invalid YAML in {_shown_path(mark.name)}, line {mark.line + 1}, column "
                f"{mark.column + 1}: {what}")
    if isinstance(exc, yaml.YAMLError):
        return f"invalid YAML: {_first_line(exc)}"
    m = re.match(r"In '([^']+)': \w+ raised while composing config", str(exc))
    if not (isinstance(exc, ConfigCompositionException) and m):
        return None
    cause = exc.__cause__ or exc.__context__
    key = getattr(cause, "full_key", None)
    path = _config_file(m.group(1), args)
    where = _shown_path(path) if path else f"config '{m.group(1)}'"
    if not key:
        return f"invalid config in {where}: {_first_line(cause or exc)}"
    found, value = _value_in_file(path, key) if path else (False, None)
    shown = f"{key}={value!r}" if found else key
    return f"invalid config {shown} in {where}: {_first_line(cause)}"


def command_line_error(exc: BaseException, args) -> str | None:
    """One line naming the key and the value for an error Hydra raises on the command line
    (malformed override, unknown group option, value of the wrong type, unknown key) or while
    reading a config file (invalid YAML: file and line; a value the schema refuses: file, key
    and value), or None when ``exc`` is something else."""
    # deferred: Hydra only inside a running Hydra app
    from hydra.errors import (
        ConfigCompositionException,
        MissingConfigException,
        OverrideParseException,
    )

    # deferred: OmegaConf only for configs that come from Hydra
    from omegaconf.errors import OmegaConfBaseException

    if not _STARTED[0] and (msg := _config_file_error(exc, args)) is not None:
        return msg
    if isinstance(exc, OverrideParseException):
        lines = [ln.strip() for ln in str(exc.message).splitlines()
                 if ln.strip() and not ln.startswith(("See https:", "Error parsing override"))]
        return f"malformed override {exc.override}: {lines[0] if lines else 'syntax error'}"
    if isinstance(exc, MissingConfigException) and exc.missing_cfg_file and exc.options:
        group, _, option = exc.missing_cfg_file.rpartition("/")
        return f"unknown option {group}={option}: choose one of {sorted(exc.options)}"
    if isinstance(exc, ConfigCompositionException):
        cause = exc.__cause__
        key = getattr(cause, "full_key", None) if isinstance(cause, OmegaConfBaseException) \
            else None
        reason = _first_line(cause) if key else _first_line(exc)
        return f"invalid override {_override_text(key, str(exc), args)}: {reason}"
    if isinstance(exc, OmegaConfBaseException) and not _STARTED[0]:  # e.g. hydra.sweep.dir
        key = getattr(exc, "full_key", None)
        return f"invalid config {_override_text(key, '', args)}: {_first_line(exc)}"
    if isinstance(exc, (ValueError, TypeError)) and _raised_in_hydra(exc):
        odd = [a for a in args if "=" in a and not a.partition("=")[0].lstrip("+~")]
        return f"invalid override {' '.join(odd) or ' '.join(args)}: {exc}"
    return None


def cli(main) -> None:
    """Run a Hydra entry point (its ``@hydra.main`` function) so that Hydra's own errors on
    the command line -- a value of the wrong type, an unknown key, an unknown group option,
    malformed override syntax -- end like the bad input :func:`guarded` catches: one line on
    stderr naming the key and the value, exit status 2, nothing written (Hydra would print a
    multi-line message and exit 1). A multirun in which jobs failed still writes its catalog
    and prints its summary line (with the failures) before it exits non-zero. Any other error
    is raised as it is. With ``HYDRA_FULL_ERROR=1`` set by the user, Hydra reports as usual.

    SIGINT and SIGTERM end the stage with one line naming it and what was kept
    (:func:`interrupted_line`: ``simulate: interrupted; the last good run in X is kept``),
    exit status 130 or 143, child processes ended (:func:`end_children`) and staging removed;
    a child process of another stage (:data:`NESTED_MARK`) leaves the line to its parent."""
    stage = Path(inspect.getfile(inspect.unwrap(main))).stem
    _WRITING.clear()
    with nested_children() as nested, interruptible(final=True):
        try:
            _run_cli(main)
        except KeyboardInterrupt as exc:  # SIGINT or SIGTERM: one line, 130 or 143
            if _ACTIVE_SWEEP:  # the multirun's own process: its sweep directory
                writing(stage, Path(str(_ACTIVE_SWEEP[1].hydra.sweep.dir)).absolute(),
                        "container")
            _stop_sweep()
            if not nested:
                sys.stdout.flush()
                print(interrupted_line(*(_WRITING[0] if _WRITING else (stage, None))),
                      file=sys.stderr, flush=True)
            sys.exit(exit_status(exc))


def _stop_sweep() -> None:
    """An interrupted multirun: stop its progress bar and release the sweep's lock (its
    catalog is not written: the next run of the sweep writes it)."""
    if not _ACTIVE_SWEEP:
        return
    callback, _ = _ACTIVE_SWEEP
    _ACTIVE_SWEEP.clear()
    for part, stop in (("_poller", "close"), ("_lock", "__exit__")):
        obj = getattr(callback, part, None)
        if obj is not None:
            setattr(callback, part, None)
            getattr(obj, stop)(*((None, None, None) if stop == "__exit__" else ()))


def _run_cli(main) -> None:
    if os.environ.get("HYDRA_FULL_ERROR") == "1" and os.environ.get(CLI_MARK) != "1":
        main()
        return
    # Hydra then raises its errors instead of printing them and exiting 1
    os.environ.update({"HYDRA_FULL_ERROR": "1", CLI_MARK: "1"})
    # a path outside ASCII (out_dir=/data/München) is a path, not a syntax error
    sys.argv[1:] = quote_path_overrides(sys.argv[1:], strict=False)
    try:
        main()
    except Exception as exc:
        sweep = None
        if _ACTIVE_SWEEP:
            callback, config = _ACTIVE_SWEEP
            _ACTIVE_SWEEP.clear()
            sweep = Path(str(config.hydra.sweep.dir))
            callback.summarise(config, failed=True)
        code = EXIT_BAD_INPUT
        if isinstance(exc, (ConfigError, JobInputError)):
            msg = str(exc)
        elif isinstance(exc, (tracking.StageFailed, JobFailed, RunBusy)):
            msg = str(exc)  # a failed job's attempt is recorded; a busy directory
            code = EXIT_BUSY if isinstance(exc, RunBusy) else EXIT_FAILED
        else:
            msg = command_line_error(exc, sys.argv[1:])
        if msg is None:
            raise
        where = f"a job of sweep {sweep} failed: " if sweep is not None else ""
        print(f"error: {where}{msg}", file=sys.stderr)
        sys.exit(code)


# ------------------------------------------------------------------ interruption
#: Set by :func:`cli` and :func:`pipelines.reproduce.main` for their child processes (the
#: ablation driver's sweeps, launcher workers): the outermost process reports an interruption,
#: so a Ctrl-C that reaches the whole process group still gives one line.
NESTED_MARK = "STPPC_NESTED"
#: Seconds the child processes get to end after SIGTERM, before they are killed. Their
#: staging is removed by their signal handler at once (:func:`_on_signal`), so a child that
#: does not come back in time (inside numba loading a kernel, say) leaves none when killed.
CHILD_GRACE_S = 5.0
#: Signals that stop a stage: one line, exit status 128 + signal (130, 143).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM received by a stage (a :class:`KeyboardInterrupt`, so that every
    ``except Exception`` lets it through and every cleanup that handles Ctrl-C runs)."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    def __reduce__(self):  # picklable, so it can come back from joblib workers
        return (type(self), (self.signum,))


#: The signal that stopped this process (None: none yet), and what the running stage writes:
#: ``(stage, target, kind)`` with kind ``run``, ``container``, ``report`` or ``none``.
_STOP: dict = {"signum": None}
_WRITING: list = []


def exit_status(exc: BaseException) -> int:
    """128 + the signal number of an interruption (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + getattr(exc, "signum", signal.SIGINT)


def descendants(pid: int | None = None) -> list[int]:
    """Every live descendant of process ``pid`` (default: this one), parents first, from
    psutil when installed, else from ``/proc`` (empty where neither is available)."""
    pid = os.getpid() if pid is None else pid
    try:
        # deferred: only for process bookkeeping
        import psutil

        try:
            return [p.pid for p in psutil.Process(pid).children(recursive=True)]
        except psutil.Error:
            return []
    except ImportError:
        pass
    children: dict[int, list[int]] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return []
    for e in entries:
        if not e.isdigit():
            continue
        try:
            with open(f"/proc/{e}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        ppid = int(stat.rpartition(")")[2].split()[1])  # the name may hold spaces
        children.setdefault(ppid, []).append(int(e))
    out, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(0), [])
        out += kids
        todo += kids
    return out


def process_running(pid: int) -> bool:
    """Whether ``pid`` runs (:func:`stppc.store.commit.process_alive`: a zombie does not)."""
    return process_alive(pid)


def _resource_tracker(pid: int) -> bool:
    """A multiprocessing (loky) resource tracker: it outlives its parent on purpose, to remove
    the shared memory and semaphores the workers leave, and ends when the parent's pipe
    closes; ending it first would leak them and make it report a failure."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return b"resource_tracker" in fh.read()
    except OSError:
        return False


def end_children(grace_s: float = CHILD_GRACE_S, roots=()) -> list[int]:
    """End every descendant of this process: SIGTERM to all (taken as one snapshot first,
    so that a worker of a child that ends first is not missed), up to ``grace_s`` seconds to
    end (the stage processes among them remove their staging), then SIGKILL; the staging
    that the ended ones left for the runs under ``roots`` (one killed before its stop handler
    ran, here or by its own pool) is removed once they are gone
    (:func:`stppc.store.commit.discard_staging_of`). Returns the pids that had to be
    killed."""
    kids = [p for p in descendants() if not _resource_tracker(p)]
    for pid in kids:
        try:
            os.kill(pid, signal.SIGTERM)
        except (ProcessLookupError, PermissionError):
            pass
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline and any(process_running(p) for p in kids):
        time.sleep(0.05)
    killed = [p for p in kids if process_running(p)]
    for pid in killed:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    if roots:
        # gone before their staging is removed: a dying writer must not recreate a file in it
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and any(process_running(p) for p in killed):
            time.sleep(0.02)
        # every child that is gone (killed here, or by its own pool when the signal reached
        # the whole group), not only those killed here; a child that ended well left none
        store.discard_staging_of([p for p in kids if not process_running(p)], roots)
    return killed


def _written_roots() -> list[Path]:
    """The directories this process's stage writes into: its target, the sweep directory
    of the multirun it drives."""
    roots = [t for _, t, _ in _WRITING if t is not None]
    if _ACTIVE_SWEEP:
        roots.append(Path(str(_ACTIVE_SWEEP[1].hydra.sweep.dir)).absolute())
    return roots


def _on_signal(signum, frame) -> None:
    if _STOP["signum"] is not None:  # already stopping: a second Ctrl-C must not cut cleanup
        return
    _STOP["signum"] = signum
    # the staging first: the stage may not come back soon from where the signal found it
    # (numba loading a kernel) and be killed before its own cleanup runs
    store.discard_open_staging()
    end_children(roots=_written_roots())
    raise Interrupted(signum)


@contextmanager
def interruptible(final: bool = False):
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block, after ending the child
    processes (:func:`end_children`); the previous handlers come back after it, unless the
    block was interrupted and is ``final`` (the process ends next: a second Ctrl-C must not
    cut its exit short). Only in the main thread; a SIGINT ignored by the parent (a
    background job of a shell) stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {}
    for s in STOP_SIGNALS:
        current = signal.getsignal(s)
        if current is _on_signal or (s == signal.SIGINT and current == signal.SIG_IGN):
            continue
        old[s] = current
    if old and not any(signal.getsignal(s) is _on_signal for s in STOP_SIGNALS):
        _STOP["signum"] = None  # the outermost block of this process
    for s in old:
        signal.signal(s, _on_signal)
    try:
        yield
    finally:
        if final and _STOP["signum"] is not None:
            # ignored, not handled: Python puts back the default action of a signal with a
            # Python handler while it shuts down, and a late SIGTERM would kill it there
            for s in old:
                signal.signal(s, signal.SIG_IGN)
        else:
            for s, h in old.items():
                signal.signal(s, h)


@contextmanager
def nested_children():
    """Child processes started in the block report no interruption of their own
    (:data:`NESTED_MARK`); yields whether this process is itself such a child."""
    nested = os.environ.get(NESTED_MARK) == "1"
    os.environ[NESTED_MARK] = "1"
    try:
        yield nested
    finally:
        if not nested:
            os.environ.pop(NESTED_MARK, None)


def writing(stage: str, target, kind: str = "run") -> None:
    """Say what the running stage writes, for the line of an interruption."""
    _WRITING[:] = [(stage, None if target is None else Path(str(target)), kind)]


def kept_text(target: Path | None, kind: str = "run") -> str:
    """What an interrupted stage left at ``target``: the last good run kept, the finished
    jobs of a sweep kept, or nothing written."""
    if target is None:
        return "nothing was written"
    if kind == "report":
        rec = target.with_suffix(".json")
        if not rec.is_file():
            return f"nothing was written to {target}"
        try:
            damaged = store.verify(target.parent, strict=False, record_name=rec.name)
        except Exception:  # noqa: BLE001 - the line must still be printed
            damaged = []
        return (f"{target} is incomplete; the next run rebuilds it" if damaged
                else f"the last good report {target} is kept")
    if (target / store.RECORD_NAME).is_file():
        return f"the last good run in {target} is kept"
    if kind == "container" and target.is_dir() and any(
            p.is_file() for p in target.glob(f"*/{store.RECORD_NAME}")):
        return f"the finished jobs in {target} are kept; the next run resumes from them"
    return f"nothing was written to {target}"


def interrupted_line(stage: str, target: Path | None, kind: str = "run") -> str:
    """The one line of an interruption: ``<stage>: interrupted; <what was kept>``."""
    return f"{stage}: interrupted; {kept_text(target, kind)}"


def _stage_target(cfg: DictConfig) -> tuple[str, Path | None, str]:
    """(stage, target, kind) of the task ``cfg`` of this process, for the interruption line."""
    name = OmegaConf.select(HydraConfig.get(), "job.name", default=None) if HydraConfig.\
        initialized() else None
    stage = str(name or Path(sys.argv[0]).stem)
    if _in_multirun():
        return stage, Path(str(HydraConfig.get().sweep.dir)).absolute(), "container"
    if stage == "check":  # the gate writes no run (make golden: its files at the end)
        return stage, None, "none"
    try:
        out = OmegaConf.select(cfg, "out_dir", default=None)
        if out is None and OmegaConf.select(cfg, "out", default=None) is not None:
            return stage, Path(str(cfg.out)).absolute(), "report"
    except Exception:  # noqa: BLE001 - an unresolvable out_dir: nothing was written
        return stage, None, "none"
    kind = "container" if stage == "ablate" else "run"
    return stage, None if out is None else Path(str(out)).absolute(), kind


# ------------------------------------------------------------------ paths in overrides
#: Keys whose values are file system paths: quoted when the driver passes them to Hydra, and
#: on the command line when Hydra's override grammar would refuse them (non-ASCII letters).
PATH_OVERRIDE_KEYS = ("out_dir", "results", "figures", "out", "notebook", "reconstruction",
                      "bench", "gate.golden", "hydra.sweep.dir", "hydra.run.dir")


def hydra_quote(value) -> str:
    """``value`` as a single-quoted Hydra override value that reads back as exactly that
    string: any Unicode, spaces, commas, brackets and ``=`` as they are; quotes, the
    backslashes before a quote or the end, and ``${`` (an interpolation) escaped."""
    text = str(value)
    out, k = [], 0
    while k < len(text):
        j = k
        while j < len(text) and text[j] == "\\":
            j += 1
        if j > k:  # a run of backslashes: doubled where a quote, ${ or the end follows
            run = text[k:j]
            follows = text[j:j + 1]
            special = follows in ("'", "") or text.startswith("${", j)
            out.append(run * 2 if special else run)
            k = j
            continue
        c = text[k]
        if c == "'":
            out.append("\\'")
        elif text.startswith("${", k):
            out.append("\\$")
        else:
            out.append(c)
        k += 1
    return "'" + "".join(out) + "'"


def path_override(key: str, value) -> str:
    """The override ``key=<value quoted>`` (:func:`hydra_quote`)."""
    return f"{key}={hydra_quote(value)}"


def _reads_back(key: str, value: str) -> bool | None:
    """Whether Hydra's override grammar reads ``key=value`` back as the string ``value``
    (None: it cannot parse it at all)."""
    # deferred: Hydra only inside a running Hydra app
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_override(f"{key}={value}")
    except Exception:  # noqa: BLE001 - any refusal of the grammar
        return None
    return not parsed.is_sweep_override() and str(parsed.value()) == value


def quote_path_overrides(items, strict: bool = True) -> list[str]:
    """Overrides with the values of path keys (:data:`PATH_OVERRIDE_KEYS`) quoted
    (:func:`hydra_quote`) where Hydra's grammar would not read them back as the same string:
    with ``strict``, also a value it reads as something else (a list ``a,b``, a number);
    else only one it refuses (a character outside ASCII, an unbalanced quote). Values already
    quoted, and interpolations ``${...}``, are left as they are."""
    out = []
    for item in items:
        key, sep, value = str(item).partition("=")
        bare = key.lstrip("+~")
        if sep and bare in PATH_OVERRIDE_KEYS and value and value[0] not in "'\"":
            ok = _reads_back(bare, value)
            if ok is None or (strict and not ok):
                item = f"{key}={hydra_quote(value)}"
        out.append(item)
    return out


def _stop_while_importing(signum, frame) -> None:
    """SIGINT or SIGTERM before :func:`cli` runs (an entry point still importing numba,
    pandas, ...): nothing was written yet; one line and the exit status, at once."""
    if os.environ.get(NESTED_MARK) != "1":
        stage = Path(sys.argv[0]).stem if sys.argv and sys.argv[0] else "stppc"
        os.write(2, f"{stage}: interrupted; nothing was written\n".encode())
    end_children(grace_s=1.0)
    os._exit(128 + signum)


def _guard_imports() -> None:
    """In a process started as ``python -m pipelines.<stage>``, an interruption during the
    imports before :func:`cli` is one line too (:func:`_stop_while_importing`)."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if not (spec and str(spec.name).startswith("pipelines.")) or \
            threading.current_thread() is not threading.main_thread():
        return
    for s in STOP_SIGNALS:
        if not (s == signal.SIGINT and signal.getsignal(s) == signal.SIG_IGN):
            signal.signal(s, _stop_while_importing)


_guard_imports()
