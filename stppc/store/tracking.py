"""Run records: config hash, code version, package versions, host, timing and outcome.

A run directory is complete when its ``run.json`` exists; it is written last and atomically,
so an interrupted run leaves no record and is recomputed. A run that raised an unexpected error
gets a record with status ``failed`` and the error (see :func:`failure_recorded`); it is not
reused. The record also carries the launching job (:func:`job_context`), the thread and
compile-cache settings of the process (:func:`thread_env`) and, for simulate runs, a few
headline metrics computed from the trajectories (:func:`headline_metrics`).

A run is bound to its stage (reuse checks the record's ``stage``: two stages' configs may
hash alike) and, for a stage of ``make reproduce``, to its result set (:func:`result_set`;
a stage run alone into it with other overrides is refused, :func:`set_conflict`).
"""

from __future__ import annotations

import contextvars
import hashlib
import json
import math
import os
import platform
import socket
import subprocess
import sys
import time
import traceback
from contextlib import contextmanager
from datetime import UTC, datetime
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from . import commit as store
from . import io
from .commit import NON_SEMANTIC_KEYS, canonical_config, config_hash  # noqa: F401

__all__ = [
    "FOREIGN_PARTIAL_AGE_S",
    "KEY_PACKAGES",
    "PARTIAL_GLOB",
    "PRESENTATION_DIRS",
    "PRESENTATION_FILES",
    "RECORD_NAME",
    "TERMINAL_STATUSES",
    "THREAD_ENV",
    "StageFailed",
    "Timer",
    "code_fingerprint",
    "code_version",
    "current_job",
    "current_set",
    "fingerprint_files",
    "headline_metrics",
    "job_context",
    "load_record",
    "now_iso",
    "override_key",
    "overrides_conflict",
    "package_versions",
    "presentation_only",
    "read_record_quietly",
    "remove_partial",
    "result_set",
    "reusable",
    "reuse",
    "reused_record",
    "run_record",
    "semantic_overrides",
    "set_conflict",
    "thread_env",
    "tracked_container",
    "tracked_run",
]

KEY_PACKAGES = ("numpy", "scipy", "numba", "pandas", "pyarrow", "hydra-core", "omegaconf",
                "matplotlib")
RECORD_NAME = "run.json"
#: Environment variables that set a job's thread count and numba's compile cache.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "NUMBA_NUM_THREADS", "NUMBA_CACHE_DIR")
#: Temporary files of :mod:`stppc.store.io` (``.<name>.<host>~<pid>~<random>.tmp``) left by a killed
#: writer.
PARTIAL_GLOB = ".*.tmp"
#: A temporary file of another host older than this is taken for a killed writer's.
FOREIGN_PARTIAL_AGE_S = 24 * 3600

_JOB = contextvars.ContextVar("stppc_job", default=None)
_SET = contextvars.ContextVar("stppc_result_set", default=None)




@lru_cache(maxsize=1)
def code_version() -> dict:
    """Git commit and dirty flag of the source tree (ignoring generated output), and the
    package version."""
    root = Path(__file__).resolve().parent.parent.parent
    commit, dirty = None, None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10, check=False).stdout.strip() or None
        st = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                             "stppc", "pipelines", "conf", "pyproject.toml"], cwd=root,
                            capture_output=True, text=True, timeout=10, check=False)
        dirty = bool(st.stdout.strip()) if st.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        version = metadata.version("stppc")
    except metadata.PackageNotFoundError:
        version = None
    return {"git_commit": commit, "git_dirty": dirty, "package_version": version}


#: Folders whose sources only present results (the figures, their style): excluded from the
#: fingerprint of the computing stages with everything they will hold; the figures and report
#: stages key on their own code (``stppc.stages.figures.CODE``, ``stppc.stages.report.CODE``).
PRESENTATION_DIRS = ("stppc/viz/",)
#: Single sources excluded likewise, each named because no presentation folder can hold it:
#: it belongs to a computing package's layer or is an entry point named by its command.
PRESENTATION_FILES = frozenset({
    "stppc/store/runs.py",  # python -m stppc.store.runs: lists and compares run records
    "stppc/store/catalog.py",  # the run catalog: reads records
    "stppc/store/mlflow_export.py",  # runs export: copies verified records to MLflow
    "stppc/engine/progress.py",  # progress bars of the engine's loops
    "stppc/engine/preflight.py",  # estimates before a run: refuses one, never changes it
    "stppc/analysis/bench.py",  # make bench: timings, beside the code it times
    "stppc/config/loader.py",  # composes configs: what it changes shows in the config hash
    "stppc/store/derived.py",  # the keys of the figures and report stages, in their own keys
    "stppc/stages/figures.py",  # keyed on its own code (its CODE)
    "stppc/stages/report.py",  # likewise
    "stppc/stages/provenance.py",  # the report's scenario table, part of the report's key
    "pipelines/figures.py",  # the figures stage's command line, nothing else
    "pipelines/report.py",  # likewise for the report stage
    "pipelines/reproduce.py",  # the driver: runs the stages, computes nothing itself
})


def presentation_only(rel: str) -> bool:
    """Whether the repository-relative source ``rel`` (``stppc/viz/figures.py``) only
    presents results: under one of :data:`PRESENTATION_DIRS` or one of
    :data:`PRESENTATION_FILES`. Such a source is not part of :func:`code_fingerprint`.
    """
    return rel in PRESENTATION_FILES or rel.startswith(PRESENTATION_DIRS)


def _root(root) -> Path:
    return Path(__file__).resolve().parent.parent.parent if root is None else Path(root)


def code_fingerprint(root=None) -> str:
    """Hash of the library and pipeline sources that compute results (all of ``stppc/`` and
    ``pipelines/`` but what is :func:`presentation_only`): the code version used for caching,
    which also changes with uncommitted edits.

    Parameters
    ----------
    root : path, optional
        The repository whose sources are hashed; this checkout by default.
    """
    root = _root(root)
    h = hashlib.sha256()
    for rel in fingerprint_files(root):
        h.update(rel.encode())
        h.update((root / rel).read_bytes())
    return h.hexdigest()[:16]


def fingerprint_files(root=None) -> list[str]:
    """Repository-relative paths of the sources :func:`code_fingerprint` hashes (of the
    repository ``root``, this checkout by default)."""
    root = _root(root)
    out = []
    for sub in ("stppc", "pipelines"):
        for p in sorted((root / sub).rglob("*.py")):
            rel = p.relative_to(root).as_posix()
            if not presentation_only(rel):
                out.append(rel)
    return out


@lru_cache(maxsize=1)
def package_versions() -> dict:
    """Versions of Python and the packages that decide the results."""
    out = {"python": platform.python_version()}
    for name in KEY_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def now_iso() -> str:
    # microseconds: a sweep tells the records it wrote from older ones by start time
    """The time now (UTC, ISO 8601, microseconds)."""
    return datetime.now(UTC).isoformat(timespec="microseconds")


class Timer:
    """Start, end and wall time of a run, for its record."""
    def __init__(self):
        self.start_iso = now_iso()
        self._t0 = time.perf_counter()

    def stop(self) -> dict:
        return {"start": self.start_iso, "end": now_iso(),
                "wall_time_s": round(time.perf_counter() - self._t0, 6)}


@contextmanager
def job_context(info: dict | None):
    """Attach the launching job (Hydra job name, number, id, sweep dir, launcher) to every run
    record assembled inside the block."""
    token = _JOB.set(dict(info) if info else None)
    try:
        yield
    finally:
        _JOB.reset(token)


def current_job() -> dict | None:
    """The job set by the innermost :func:`job_context`, or None."""
    return _JOB.get()


@contextmanager
def result_set(info: dict | None):
    """Mark every run record assembled inside the block as a stage of a result set
    (``make reproduce``): ``info`` is the set's identity, ``{"results": root, "overrides":
    the user's overrides of the stage, "driver_defaults": the driver's own overrides}``.
    Inside the block the driver has already applied the named-set rule
    (:func:`overrides_conflict`), so the stages do not apply it again."""
    token = _SET.set(dict(info) if info else None)
    try:
        yield
    finally:
        _SET.reset(token)


def current_set() -> dict | None:
    """The result set of the innermost :func:`result_set`, or None."""
    return _SET.get()


def override_key(override: str) -> str:
    """The config key of a Hydra override (``+a.b=1`` -> ``a.b``)."""
    return override.partition("=")[0].strip().lstrip("+~")


def semantic_overrides(items, driver_defaults=()) -> list[str]:
    """The overrides among ``items`` that change what a stage computes: without output and
    control keys (:data:`NON_SEMANTIC_KEYS`) and without the driver's own defaults of the
    stage."""
    return [o.strip() for o in items or () if override_key(o) not in NON_SEMANTIC_KEYS
            and o.strip() not in driver_defaults]


def overrides_conflict(old: dict, new: dict) -> bool:
    """The named-set rule: replacing the runs whose recorded user overrides are ``old``
    (``{stage: [override, ...]}``) with runs of the overrides ``new`` (same stages) needs
    the user's say-so when any old run carries overrides and they are not the new ones. A
    set built without overrides (the paper scenario) may be rebuilt."""
    return any(old.values()) and not all(sorted(old[s]) == sorted(new.get(s, [])) for s in old)


def set_conflict(target, stage: str, overrides, cfg: dict) -> str | None:
    """Why a stage run outside ``make reproduce`` into ``target`` would replace a run of a
    result set built with other overrides (:func:`overrides_conflict`), as the reason of one
    line about ``out_dir``; None
    when it would not, when ``force`` is set, or inside :func:`result_set` (the driver
    checked the whole set)."""
    if cfg.get("force") or current_set() is not None:
        return None
    rec = read_record_quietly(target)
    if rec is None or not isinstance(rec.get("result_set"), dict):
        return None
    rs = rec["result_set"]
    defaults = tuple(rs.get("driver_defaults") or ())
    was = semantic_overrides(rec.get("overrides"), defaults)
    now = semantic_overrides(overrides, defaults)
    if not overrides_conflict({stage: was}, {stage: now}):
        return None
    this = f"this run (overrides {' '.join(now)})" if now else "this run (no overrides)"
    return (f"is the {stage} stage of the result set {rs.get('results')}, built with "
            f"overrides {' '.join(was)}; {this} would replace it. To keep it, choose another "
            "out_dir; to replace it, add force=true")


def thread_env() -> dict:
    """The thread-count and compile-cache environment of this process, and the number of
    threads numba was configured with (None when numba is not loaded)."""
    out = {k: os.environ.get(k) for k in THREAD_ENV}
    numba = sys.modules.get("numba")
    out["numba_threads"] = int(numba.config.NUMBA_NUM_THREADS) if numba is not None else None
    return out


def run_record(cfg: dict, stage: str, status: str, timer: Timer, overrides=None,
               extra: dict | None = None) -> dict:
    """Assemble the run record of one run."""
    rec = {
        "stage": stage,
        "config": cfg,
        "config_hash": config_hash(cfg),
        "code": {**code_version(), "fingerprint": code_fingerprint()},
        "packages": package_versions(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "status": status,
        "overrides": list(overrides or []),
        "job": current_job(),
        "env": thread_env(),
        **timer.stop(),
    }
    if current_set() is not None:
        rec["result_set"] = current_set()
    if extra:
        rec.update(extra)
    return rec


TERMINAL_STATUSES = ("ok", "singular", "diverged")


class StageFailed(RuntimeError):
    """A stage raised an unexpected error: its attempt is recorded, the last good run of the
    directory is kept. The message is one line; the traceback is in the attempt record."""

    def __init__(self, message: str, attempt: str | None = None):
        self.attempt = attempt
        super().__init__(message)

    def __reduce__(self):  # picklable, so it can come back from joblib/submitit workers
        return (type(self), (str(self), self.attempt))


def load_record(out_dir) -> dict | None:
    """The run record in ``out_dir``, or None when absent or unreadable."""
    path = Path(out_dir) / RECORD_NAME
    if not path.is_file():
        return None
    try:
        rec = io.read_json(path)
    except io.CorruptFileError as exc:
        _warn(f"{exc}; recomputing")
        return None
    if not isinstance(rec, dict):
        _warn(f"{path} is not a run record; recomputing")
        return None
    return rec


def read_record_quietly(out_dir) -> dict | None:
    """The run record in ``out_dir`` as a dict, or None (absent, unreadable, not a dict),
    without a warning: for checks that only ask what a record says."""
    path = Path(out_dir) / RECORD_NAME
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr)


def reusable(out_dir, cfg: dict, force: bool = False, quiet: bool = False,
             stage: str | None = None) -> dict | None:
    """The finished record in ``out_dir`` if it was computed by the same ``stage`` (when
    given: two stages' configs may hash alike, their outputs differ), from the same config
    (hash) and the same code (fingerprint) and the run verifies (:func:`stppc.store.commit.verify`: every file
    byte for byte as its record lists it, the parquet files carrying the record's config
    hash, the record sealed, nothing unlisted); else None. A run of this config that does
    not verify is reported file by file on stderr (unless ``quiet``): it will be recomputed."""
    if force:
        return None
    rec = load_record(out_dir)
    if rec is None or rec.get("status") not in TERMINAL_STATUSES:
        return None
    if stage is not None and rec.get("stage") != stage:
        return None
    if rec.get("config_hash") != config_hash(cfg):
        return None
    if rec.get("code", {}).get("fingerprint") != code_fingerprint():
        return None
    problems = store.verify(out_dir, strict="children" not in rec)
    if problems:
        if not quiet:
            for p in problems:
                _warn(f"{p}; recomputing")
        return None
    return rec


def reused_record(out_dir, cfg: dict, stage: str | None = None) -> dict | None:
    """The finished record of ``out_dir`` marked ``reused`` when :func:`reusable` (honouring
    the config's ``force``), else None."""
    rec = reusable(out_dir, cfg, force=bool(cfg.get("force")), stage=stage)
    if rec is not None:
        rec["reused"] = True
    return rec


def remove_partial(out_dir) -> list[Path]:
    """Delete the temporary files a killed writer left in ``out_dir``: never a finished file
    (:mod:`stppc.store.io` renames a temporary file onto its name only once it is complete), never
    the temporary file of a write still in progress in another process of this host, nor one
    of another host younger than :data:`FOREIGN_PARTIAL_AGE_S`. Returns the removed paths.
    (A run is written in a staging directory, :mod:`stppc.store.commit`; this is for the files a
    container run writes at its own level.)"""
    out = Path(out_dir)
    removed = []
    if not out.is_dir():
        return removed
    for p in out.glob(PARTIAL_GLOB):
        if not p.is_file():
            continue
        who = io.tmp_writer(p)
        if who is not None and io.writer_alive(p):
            if who[0] == io.host_name():
                continue  # a write in progress
            try:
                if time.time() - p.stat().st_mtime < FOREIGN_PARTIAL_AGE_S:
                    continue
            except FileNotFoundError:
                continue
        p.unlink(missing_ok=True)
        removed.append(p)
    return removed


def _failed(stage: str, cfg: dict, target, timer: Timer, overrides, exc: Exception) -> StageFailed:
    """Record a failed attempt beside the run (never over it) and the one-line error."""
    rec = run_record(cfg, stage, "failed", timer, overrides,
                     extra={"error": f"{type(exc).__name__}: {exc}",
                            "traceback": traceback.format_exc(limit=30)})
    try:
        where = f"attempt recorded in {store.record_attempt(target, rec)}"
    except OSError as werr:
        where = f"the attempt could not be recorded ({werr.strerror or werr})"
    kept = (f"the last good run in {target} is kept" if (Path(target) / RECORD_NAME).is_file()
            else f"nothing was written to {target}")
    return StageFailed(f"{stage} failed: {type(exc).__name__}: {exc}; {kept}; {where}",
                       attempt=where)


def tracked_run(stage: str, cfg: dict, out_dir, produce, overrides=None, n_runs: int = 1,
                validate=None, wait_s: float | None = None) -> dict:
    """The one path of every computing stage that writes a run directory.

    In order, nothing written until the lock: the output location is checked
    (:func:`stppc.store.commit.check_target`), a verified finished run of the same config and code
    returned as it is, the size of the work (:func:`stppc.engine.preflight.check`)
    and the config (``validate(cfg)``, e.g. building the problem) too; then the writer's
    lock is taken (a second writer with another config stops with the holder named), a
    killed writer's leftovers recovered, a finished run of the same config and code that
    verifies is reused, and
    ``produce(cfg, staging)`` writes the files into a :class:`stppc.store.commit.Staging` directory
    and returns ``(status, extra record fields)``, and the run is committed in one step.
    Bad input (:class:`~stppc.errors.ConfigError`) writes nothing; any other error discards
    the staging directory, keeps the previous run and raises :class:`StageFailed` after the
    attempt was recorded.

    Parameters
    ----------
    n_runs : int
        Closed-loop runs the stage simulates (for the preflight estimate).
    validate : callable, optional
        ``validate(cfg)`` raises :class:`~stppc.errors.ConfigError` on bad input.
    """
    target = store.check_target(cfg.get("out_dir") if out_dir is None else out_dir,
                                stage=stage)
    cached = reuse(target, cfg, stage)
    if cached is not None:
        return cached
    _refuse_set_replacement(target, stage, overrides, cfg, out_dir)
    _preflight(cfg, target, n_runs)
    if validate is not None:
        validate(cfg)
    h = config_hash(cfg)
    with store.lock(target, h, stage, wait_s=wait_s):
        for line in store.recover(target):
            _warn(line)
        cached = reused_record(target, cfg, stage)
        if cached is not None:
            return cached
        timer = Timer()
        staging = store.Staging(target, h)
        try:
            status, extra = produce(cfg, staging)
            record = run_record(cfg, stage, status, timer, overrides, extra)
            if moved := store.set_aside_strays(target):
                _note(moved)
            rec = staging.commit(record)
        except ConfigError:
            staging.discard()
            raise
        except Exception as exc:
            staging.discard()
            raise _failed(stage, cfg, target, timer, overrides, exc) from exc
        except BaseException:
            staging.discard()
            raise
    return {**rec, "reused": False}


def tracked_container(stage: str, cfg: dict, out_dir, produce, overrides=None) -> dict:
    """Like :func:`tracked_run` for a container run (a sweep directory whose jobs are runs
    committed on their own, so that an interrupted sweep resumes): ``produce(cfg, target)``
    returns ``(status, extra, files, children)``; its own files are written atomically in
    place and the record, listing their sha256 and each child record's sha256, last
    (:func:`stppc.store.commit.commit_container`). A status outside :data:`TERMINAL_STATUSES`
    records an attempt and raises :class:`StageFailed`; the previous record stays."""
    target = store.check_target(out_dir, container=True, stage=stage)
    cached = reuse(target, cfg, stage)
    if cached is not None:
        return cached
    _refuse_set_replacement(target, stage, overrides, cfg, out_dir)
    _preflight(cfg, target, 1)
    h = config_hash(cfg)
    with store.lock(target, h, stage):
        for line in store.recover(target):
            _warn(line)
        remove_partial(target)
        cached = reused_record(target, cfg, stage)
        if cached is not None:
            return cached
        timer = Timer()
        try:
            status, extra, files, children = produce(cfg, target)
            if status not in TERMINAL_STATUSES:
                raise RuntimeError(extra.get("error") or f"status {status}")
            rec = store.commit_container(target, run_record(cfg, stage, status, timer,
                                                            overrides, extra),
                                         files=files, children=children)
        except ConfigError:
            raise
        except Exception as exc:
            raise _failed(stage, cfg, target, timer, overrides, exc) from exc
    return {**rec, "reused": False}


def reuse(target, cfg: dict, stage: str | None = None) -> dict | None:
    """A verified finished run of ``stage`` and ``cfg``, read without the lock (a committed
    run is immutable and replaced in one step, so what verifies is one complete run), marked
    ``reused``; what dead writers left beside it is cleaned when its lock is free at this
    instant (:func:`stppc.store.commit.tidy`: never waiting, never touching a live writer's
    staging). Quiet: a damaged run is reported once, under the lock, where it is
    recomputed."""
    rec = reusable(target, cfg, force=bool(cfg.get("force")), quiet=True, stage=stage)
    if rec is not None:
        rec["reused"] = True
        for line in store.tidy(target):
            _note(line)
    return rec



def _refuse_set_replacement(target, stage: str, overrides, cfg: dict, given=None) -> None:
    """Bad input: the named-set rule (:func:`set_conflict`) would be broken (the line
    names ``out_dir`` as the user gave it)."""
    if why := set_conflict(target, stage, overrides, cfg):
        shown = cfg.get("out_dir") if given is None else given
        raise ConfigError("out_dir", str(shown if shown is not None else target), why)


def _note(msg: str) -> None:
    print(f"note: {msg}", file=sys.stderr)


def _preflight(cfg: dict, target, n_runs: int) -> None:
    """Refuse work too large for the machine before it starts (:mod:`stppc.engine.preflight`)."""
    if "solver" not in cfg:
        return
    # deferred: the engine's layout loads numba (the designs); only the preflight needs it
    from ..engine import preflight

    preflight.check(cfg, target, n_runs=n_runs)


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def headline_metrics(table, cfg: dict) -> dict:
    """A few run-level numbers computed directly from a tidy trajectories table (so that the
    catalog can be rebuilt from run directories alone): the largest |zeta| and |y - y_0| after
    the settling time T_b, the smallest barrier margin after T_a, the largest fraction of
    samples in saturation of any follower, the largest |u| and the last sample time.

    Names and values are those of :mod:`stppc.analysis.metrics` reduced to the worst follower
    (:func:`stppc.analysis.metrics.worst_over_agents`) where that module defines the metric
    (``max_abs_zeta_after_T_b``, ``max_tracking_error_after_T_b``, ``sat_fraction``,
    ``peak_abs_u``; tested); ``min_margin_after_T_a`` and ``t_last`` are the record's own. A
    metric whose window holds no sample (the run stopped earlier) is None."""
    ctrl = cfg.get("controller", {})
    t = table["t"].to_numpy()
    after_b = t >= float(ctrl.get("T_b", 0.0))
    after_a = t >= float(ctrl.get("T_a", 0.0))

    def peak(values, mask, fn=np.max):
        return _finite(fn(values[mask])) if mask.any() else None

    zeta = np.abs(table["zeta"].to_numpy())
    err = np.abs(table["y"].to_numpy() - table["y_leader"].to_numpy())
    return {
        "max_abs_zeta_after_T_b": peak(zeta, after_b),
        "max_tracking_error_after_T_b": peak(err, after_b),
        "min_margin_after_T_a": peak(table["margin"].to_numpy(), after_a, np.min),
        "sat_fraction": (_finite(table.groupby("agent")["saturated"].mean().max())
                         if len(t) else None),
        "peak_abs_u": peak(np.abs(table["u"].to_numpy()), np.ones_like(after_a)),
        "t_last": _finite(t.max()) if len(t) else None,
    }
