"""The run store: how a stage's output becomes a run, and when a run may be reused.

A *run* is a directory (the target, e.g. ``results/paper/simulate``) holding a record
``run.json`` and the files that record lists. It is immutable once committed; a newer run
replaces it as a whole. Everything the store needs besides the run lives in a hidden sidecar
directory beside it, ``.<name>.stppc/`` (:func:`sidecar`):

``lock``
    The writer's lock (:func:`lock`): ``flock`` on this file, held for the whole stage and
    released by the kernel when the process dies, so a dead writer's lock is free at once.
    The file carries the holder (pid, host, config hash, stage, since when) for the message a
    second writer gets.
``staging-<host>~<pid>~<token>/``
    A run being written (:class:`Staging`). Only the lock holder writes here; every staging
    directory found by a new holder is a dead writer's and is removed (:func:`recover`).
``attempts/<time>-<host>-<pid>/run.json``
    The record of a failed attempt (:func:`record_attempt`): a failure never touches the run.
``moved-aside/<time>/``
    What the store keeps instead of deleting (:func:`set_aside`): files a user dropped into a
    run (moved before a commit replaces it) and a finished sweep of another identity.
``sweep.json``
    For a sweep directory: the sweep it holds (``pipelines.common.claim_sweep_dir``).

A location is bound to its stage (:func:`check_target`): a run of another stage there is
refused, as is any location inside a ``.git`` directory or too long for the file system.
A run that is only reused still cleans dead writers' leftovers (:func:`tidy`), never
waiting for the lock and never touching a live writer's staging.

Commit (:meth:`Staging.commit`): every file is written and fsynced inside the staging
directory, the record is written last with the size and sha256 of every file (the manifest)
and a seal (sha256 of the record itself), then the staging directory becomes the target in
one step: ``rename`` when the target is absent or empty, else an atomic exchange
(``renameat2(RENAME_EXCHANGE)``, Linux) followed by removing the old run. Where the exchange
is not supported the old run is first renamed to ``old-<token>`` in the sidecar; a target
found missing beside an ``old-*`` directory is the old run of a commit that was cut short,
and :func:`recover` puts it back. At every instant the target is the old complete run or the
new complete run, never a mix.

Reuse (:func:`verify`): the record parses and its seal holds, its config hash is the hash of
its config, every listed file has the listed size and sha256 (which covers every byte) and
each parquet file carries the record's config hash in its metadata, no unlisted file is in
the run, and a container run (a sweep directory) lists the sha256 of each child run's record
and every child verifies in turn. Anything else is recomputed, with a line naming the file
and the reason.

Fault injection for the tests: ``STPPC_FAULT=kill@K`` sends SIGKILL to the process at its
K-th write point (every atomic file write and every commit rename), ``STPPC_FAULT=enospc@K``
raises ``OSError(ENOSPC)`` there, ``sleep@K`` pauses ``STPPC_FAULT_SLEEP`` seconds there
(holding the writer's lock), ``kind@K:TEXT`` counts only the write points whose label
(the path written) contains TEXT, and ``STPPC_FAULT_LOG=PATH`` appends one line per write
point (to count them).
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import hashlib
import io as _io
import json
import os
import secrets
import shutil
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from ..errors import ConfigError
from . import io
from .osutil import _FAULT, fault_point, host_name, process_alive  # noqa: F401  (re-exported)

__all__ = [
    "ATTEMPTS",
    "CONTAINER_EXTRAS",
    "FRONTIER_RUNS",
    "LOCK_NAME",
    "MOVED_ASIDE",
    "NAME_MAX",
    "NON_SEMANTIC_KEYS",
    "OLD_PREFIX",
    "PATH_MAX",
    "RECORD_NAME",
    "ROBUSTNESS_RUNS",
    "SIDECAR_SUFFIX",
    "STAGING_PREFIX",
    "SWEEP_LOCK_NAME",
    "UNSEALED_KEYS",
    "Holder",
    "RunBusy",
    "RunDamaged",
    "Staging",
    "attempts",
    "cached_sha256",
    "canonical_config",
    "check_target",
    "commit_container",
    "config_hash",
    "damage_text",
    "discard_open_staging",
    "discard_staging_of",
    "file_sha256",
    "forget_digests",
    "frontier_run",
    "holder",
    "leftovers",
    "load_verified",
    "lock",
    "manifest",
    "preferred_run",
    "read_table",
    "record_attempt",
    "record_stage",
    "recover",
    "robustness_run",
    "run_state",
    "seal_of",
    "sealed",
    "set_aside",
    "set_aside_strays",
    "sidecar",
    "strays",
    "swap_in",
    "tidy",
    "tradeoff_run",
    "verified_run",
    "verify",
]

RECORD_NAME = "run.json"
#: The robustness stage's runs in a result set, the preferred first: the full design of
#: ``make robustness`` (``robustness_full/``), then the reduced one of ``make reproduce``.
ROBUSTNESS_RUNS = ("robustness_full", "robustness")
#: The tradeoff stage's runs, the same way: the full grid of ``make tradeoff``
#: (``tradeoff_full/``), then the reduced sweep of ``make reproduce``.
TRADEOFF_RUNS = ("tradeoff_full", "tradeoff")
#: The frontier stage's runs in a result set, likewise: ``make frontier``'s full study
#: (``frontier_full/``), then the reduced one of ``make reproduce``.
FRONTIER_RUNS = ("frontier_full", "frontier")
SIDECAR_SUFFIX = ".stppc"
LOCK_NAME = "lock"
SWEEP_LOCK_NAME = "sweep.lock"
ATTEMPTS = "attempts"
STAGING_PREFIX = "staging-"
OLD_PREFIX = "old-"
#: Record keys left out of its seal: whether it was reused is said by the reader.
#: Config keys that say where output goes, not what is computed.
NON_SEMANTIC_KEYS = ("out_dir", "force", "force_size", "max_hours", "hydra", "results_root",
                     "progress")
def canonical_config(cfg: dict) -> dict:
    """The resolved config without output-location keys."""
    return {k: v for k, v in cfg.items() if k not in NON_SEMANTIC_KEYS}


def config_hash(cfg: dict) -> str:
    """sha256 of the canonical JSON (sorted keys, no whitespace) of the resolved config,
    excluding output paths."""
    blob = json.dumps(canonical_config(cfg), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


UNSEALED_KEYS = ("record_sha256", "reused")
#: Entries a container run (a sweep directory) may hold besides its manifest and children.
CONTAINER_EXTRAS = ("multirun.yaml", "catalog.parquet", ".submitit")


class RunBusy(RuntimeError):
    """Another process holds the run (or sweep) directory with a different config."""


class RunDamaged(RuntimeError):
    """A run that does not verify where one is required (the message names the file;
    ``run_dir``, when the raiser knows it, is the run's directory)."""

    def __init__(self, message: str = "", run_dir=None):
        super().__init__(message)
        self.run_dir = None if run_dir is None else Path(run_dir)

    def __reduce__(self):  # pickled whole: an error raised in a worker keeps its run
        return type(self), (str(self), self.run_dir)


# --------------------------------------------------------------------------- fault points



# --------------------------------------------------------------------------- locations

def sidecar(target) -> Path:
    """The hidden directory beside ``target`` holding its lock, staging and attempts."""
    t = Path(target).absolute()
    return t.parent / f".{t.name}{SIDECAR_SUFFIX}"



def _is_ours(entry: Path) -> bool:
    """A leftover of an older writer inside a target: a temporary file of :mod:`stppc.store.io`."""
    return entry.name.startswith(".") and entry.name.endswith(".tmp")


#: Longest path (bytes) and path component a run location may have: the file system's limits
#: less what the store adds (the sidecar's ``.`` and ``.stppc``, a staging directory and a
#: file name inside it).
PATH_MAX, NAME_MAX = 4096, 255
_PATH_RESERVE = 160


def _path_problem(target: Path) -> str | None:
    """Why ``target`` is too long to hold a run (its path or one of its names), or None."""
    raw = os.fsencode(str(target))
    if len(raw) + _PATH_RESERVE >= PATH_MAX:
        return (f"is {len(raw)} bytes long; a run location must be shorter than "
                f"{PATH_MAX - _PATH_RESERVE} bytes")
    for part in target.parts:
        n = len(os.fsencode(part))
        if n + len(SIDECAR_SUFFIX) + 1 > NAME_MAX:
            shown = part[:24] + "..."
            return (f"has a name of {n} bytes ({shown}); each name in a run location must "
                    f"be at most {NAME_MAX - len(SIDECAR_SUFFIX) - 1} bytes")
    return None


def _in_git(target: Path) -> Path | None:
    """The ``.git`` directory ``target`` lies in (as given or once symlinks are resolved)."""
    for p in (target, target.resolve()):
        for q in [p, *p.parents]:
            if q.name == ".git":
                return q
    return None


def record_stage(record_path: Path) -> str | None:
    """The stage named by the record at ``record_path``, or None when it is absent or does
    not parse (a damaged record proves nothing and is recomputed)."""
    try:
        rec = json.loads(record_path.read_text())
    except (OSError, ValueError):
        return None
    return rec.get("stage") if isinstance(rec, dict) else None


def check_target(out_dir, key: str = "out_dir", container: bool = False,
                 stage: str | None = None) -> Path:
    """The run directory ``out_dir`` as an absolute path, checked before any compute.

    Raises :class:`~stppc.errors.ConfigError` naming ``key`` when it is unset or empty, is a
    file or lies under a file, is too long for the file system, lies inside a ``.git``
    directory or inside another (immutable) run, holds a run of another stage than
    ``stage`` (it would be replaced by a run of a different kind), holds files that are
    not a stppc run (they would be replaced; a ``container``, a sweep directory, holds its
    jobs), or cannot be written. Writes nothing."""
    if out_dir is None or (isinstance(out_dir, str) and not out_dir.strip()):
        raise ConfigError(key, out_dir, "must name a directory for the run's output")
    try:
        target = Path(str(out_dir)).expanduser().absolute()
    except (OSError, RuntimeError, ValueError) as exc:
        raise ConfigError(key, str(out_dir), f"is not a usable path ({exc})") from None
    if problem := _path_problem(target):
        raise ConfigError(key, _short(out_dir), problem)
    try:
        return _checked(target, str(out_dir), key, container, stage)
    except OSError as exc:  # e.g. a name the file system refuses
        raise ConfigError(key, _short(out_dir), f"cannot be used ({exc.strerror or exc})") \
            from None


def _short(value) -> str:
    text = str(value)
    return text if len(text) <= 120 else f"{text[:60]}...{text[-40:]} ({len(text)} chars)"


def _checked(target: Path, given: str, key: str, container: bool, stage: str | None) -> Path:
    if target.is_symlink():  # commit where the data lives, not over the link
        target = target.resolve()
    if (git := _in_git(target)) is not None:
        raise ConfigError(key, given, f"lies inside the git directory {git}; choose a "
                          "directory outside it")
    for p in [target, *target.parents]:
        if p.exists() and not p.is_dir():
            what = "is a file" if p == target else f"lies under the file {p}"
            raise ConfigError(key, given, f"{what}; a run directory is needed")
        if p != target and p.is_dir() and (p / RECORD_NAME).is_file() \
                and not _container(p / RECORD_NAME):
            raise ConfigError(key, given, f"lies inside the run directory {p}, which "
                              "is immutable; choose a directory outside it")
    if target.is_dir():
        held = record_stage(target / RECORD_NAME)
        if stage is not None and held is not None and held != stage:
            raise ConfigError(key, given, f"holds a run of the {held} stage; a {stage} run "
                              f"would replace it: choose another directory")
        foreign = sorted(e.name for e in target.iterdir() if not _is_ours(e))
        if foreign and not container and not (target / RECORD_NAME).is_file():
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise ConfigError(key, given, f"holds files that are not a stppc run "
                              f"({shown}); they would be replaced: choose a new or empty "
                              "directory")
    # writable: the target itself when it exists (a commit renames it), and the nearest
    # existing directory above, where the sidecar and the staging directory go
    base = next(p for p in target.parents if p.exists())
    for p in ([target] if target.is_dir() else []) + [sidecar(target) if sidecar(
            target).is_dir() else base]:
        if not os.access(p, os.W_OK | os.X_OK):
            raise ConfigError(key, given, f"cannot be written ({p} is not writable)")
    return target


def _container(record_path: Path) -> bool:
    """Whether a record is a container's (a sweep directory holding job runs; records of
    older versions of the ablation stage say so by their ``sweeps``). An unreadable record
    counts as one: it proves nothing, and refusing the jobs under it would strand them."""
    try:
        rec = json.loads(record_path.read_text())
    except (OSError, ValueError):
        return True
    return not isinstance(rec, dict) or "children" in rec or "sweeps" in rec


# --------------------------------------------------------------------------- locking

@dataclass(frozen=True)
class Holder:
    """The process holding a run's lock, as its lock file names it."""
    pid: int
    host: str
    config_hash: str
    stage: str
    since: str

    def describe(self) -> str:
        return (f"pid {self.pid} on {self.host} ({self.stage}, config hash "
                f"{self.config_hash[:12]}, since {self.since})")


def _read_holder(fd: int) -> Holder | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        raw = os.read(fd, 4096)
        d = json.loads(raw) if raw.strip() else None
        return Holder(**d) if d else None
    except (OSError, ValueError, TypeError):
        return None


def _write_holder(fd: int, holder: Holder | None) -> None:
    data = json.dumps(holder.__dict__).encode() if holder else b""
    os.ftruncate(fd, 0)
    os.pwrite(fd, data, 0)


@contextmanager
def lock(target, config_hash: str, stage: str, name: str = LOCK_NAME, wait_s: float | None = None):
    """Hold the writer's lock of ``target`` for the block.

    A second writer with a *different* ``config_hash`` raises :class:`RunBusy` at once, naming
    the holder; one with the same config waits (at most ``wait_s`` seconds when given) and
    then runs, normally to find the first writer's run and reuse it. The lock is ``flock`` on
    ``<sidecar>/<name>``: released by the kernel when the holder exits or is killed, so a
    stale lock of a dead process is taken over safely (the holder line it left is rewritten);
    on NFS, Linux maps ``flock`` to POSIX byte-range locks, which hold across hosts. Where
    the file system refuses ``flock``, ``<name>.held`` created with ``O_EXCL`` is the lock
    (:func:`_exclusive_file`)."""
    path = sidecar(target) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    me = Holder(os.getpid(), host_name(), config_hash, stage,
                datetime.now(UTC).isoformat(timespec="seconds"))
    held = False  # the holder line is ours to clear only once we hold the lock: a writer
    try:          # refused, or interrupted while it waits, leaves the holder's line intact
        if _flocked(fd, me, target, wait_s):
            held = True
            _write_holder(fd, me)
            os.fsync(fd)
            yield me
        else:  # a file system without locks: an exclusively created file instead
            with _exclusive_file(path.with_suffix(".held"), me, target, wait_s):
                held = True
                _write_holder(fd, me)
                yield me
    finally:
        if held:
            try:
                _write_holder(fd, None)
            except OSError:
                pass
        os.close(fd)  # releases the flock


def _flocked(fd: int, me: Holder, target, wait_s: float | None) -> bool:
    """Take the flock (waiting for a holder of the same config, refusing another); False
    when the file system has no flock."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        pass
    except OSError:
        return False
    held = _read_holder(fd)
    if held is not None and held.config_hash != me.config_hash:
        raise RunBusy(f"{Path(target)} is being written by {held.describe()} with a "
                      f"different config (this one: {me.config_hash[:12]}); wait for it "
                      "or choose another directory")
    who = held.describe() if held else "another process"
    print(f"waiting: {Path(target)} is being written by {who} with the same config",
          file=sys.stderr, flush=True)
    _wait(fd, wait_s, target, held)
    return True


@contextmanager
def _exclusive_file(path: Path, me: Holder, target, wait_s: float | None):
    """The lock where ``flock`` is not available: ``path`` created with ``O_EXCL`` holds the
    holder. A holder of this host whose process is gone is stale and is taken over (renamed
    aside first, so two takers cannot both remove it); one of another host cannot be checked
    from here and is named, with the file to remove if that process is gone."""
    deadline = None if wait_s is None else time.monotonic() + wait_s
    while True:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            try:
                held = Holder(**json.loads(path.read_text() or "{}"))
            except (OSError, ValueError, TypeError):
                held = None
            if held is not None and held.host == host_name() and not process_alive(held.pid):
                aside = path.with_name(f"{path.name}.stale-{secrets.token_hex(4)}")
                try:
                    os.rename(path, aside)
                    os.unlink(aside)
                except FileNotFoundError:
                    pass
                continue
            if held is not None and held.config_hash != me.config_hash:
                raise RunBusy(f"{Path(target)} is being written by {held.describe()} with a "
                              f"different config (this one: {me.config_hash[:12]}); if that "
                              f"process is gone, remove {path}") from None
            if deadline is not None and time.monotonic() > deadline:
                raise RunBusy(f"{Path(target)} is still being written ({path})") from None
            time.sleep(0.2)
            continue
        try:
            os.write(fd, json.dumps(me.__dict__).encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            yield
        finally:
            path.unlink(missing_ok=True)
        return


def _wait(fd: int, wait_s: float | None, target, held) -> None:
    if wait_s is None:
        fcntl.flock(fd, fcntl.LOCK_EX)
        return
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() > deadline:
                who = held.describe() if held else "another process"
                raise RunBusy(f"{Path(target)} is still being written by {who} after "
                              f"{wait_s:.0f} s") from None
            time.sleep(0.05)


def holder(target, name: str = LOCK_NAME) -> Holder | None:
    """The current holder of ``target``'s lock, or None when it is free (read-only)."""
    path = sidecar(target) / name
    if not path.is_file():
        return None
    fd = os.open(path, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read_holder(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- recovery

def recover(target) -> list[str]:
    """Under the lock: finish or undo what a killed writer left. Staging directories are
    removed (a dead writer's: only the lock holder writes them); a missing target beside an
    ``old-*`` directory gets that old run back (a commit cut short between its renames);
    ``old-*`` directories beside a present target are removed. Returns what was done."""
    target = Path(target).absolute()
    side = sidecar(target)
    done = []
    if not side.is_dir():
        return done
    olds = sorted((p for p in side.iterdir() if p.name.startswith(OLD_PREFIX)),
                  key=lambda p: p.stat().st_mtime)
    if olds and not target.exists():
        os.rename(olds[-1], target)
        done.append(f"restored the previous run of {target} (a commit was cut short)")
        olds = olds[:-1]
    for p in olds + [p for p in side.iterdir() if p.name.startswith(STAGING_PREFIX)]:
        shutil.rmtree(p, ignore_errors=True)
        done.append(f"removed {p.name} (left by a killed writer)")
    return done


MOVED_ASIDE = "moved-aside"


def set_aside(target, entries, root=None) -> Path | None:
    """Move ``entries`` (paths) into ``<sidecar of root or target>/moved-aside/<time>/``,
    keeping their names: what the store did not write, or a finished sweep of another
    identity, is kept there, never deleted. Returns the folder (None when nothing moved)."""
    entries = [Path(e) for e in entries if os.path.lexists(e)]
    if not entries:
        return None
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    dest = sidecar(root if root is not None else target) / MOVED_ASIDE / stamp
    dest.mkdir(parents=True, exist_ok=True)
    for e in entries:
        os.rename(e, dest / e.name)
    _fsync_dir(Path(target).absolute())
    return dest


def strays(target) -> list[Path]:
    """Entries of the run ``target`` its record does not list (a user's file dropped into
    it): empty when the record does not parse (a damaged record lists nothing to trust; the
    store's own files are replaced) or when the run is a container (its jobs are its own)."""
    target = Path(target)
    try:
        rec = json.loads((target / RECORD_NAME).read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(rec, dict) or "children" in rec or not isinstance(rec.get("files"), dict):
        return []
    listed = set(rec["files"]) | {RECORD_NAME}
    return sorted(e for e in target.iterdir() if e.name not in listed and not _is_ours(e))


def set_aside_strays(target) -> str | None:
    """Under the lock, before a commit replaces the run ``target``: move the files its
    record does not list into the sidecar (:func:`set_aside`); one line saying where, or
    None."""
    found = strays(target)
    dest = set_aside(target, found)
    if dest is None:
        return None
    return (f"{target} held files its record does not list ({', '.join(p.name for p in found)}); "
            f"moved them to {dest}")


def leftovers(target) -> list[Path]:
    """Staging directories and ``old-*`` runs in the sidecar of ``target``."""
    side = sidecar(target)
    if not side.is_dir():
        return []
    return [p for p in side.iterdir() if p.name.startswith((STAGING_PREFIX, OLD_PREFIX))]


def tidy(target) -> list[str]:
    """Clean what dead writers left beside ``target`` (:func:`recover`) without waiting: only
    when its lock is free at this instant (a live writer holds it for its whole stage, so its
    staging survives), else nothing. For a run that is only reused. Returns what was done."""
    if not leftovers(target):
        return []
    path = sidecar(target) / LOCK_NAME
    try:  # the sidecar exists (it holds the leftovers); its lock file may not
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return []
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held (a live writer), or no flock here: leave it to the next writer
            return []
        try:
            if not Path(target).exists():  # a cut commit: the next writer restores it
                return []
            return recover(target)
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- manifests

def file_sha256(path) -> str:
    """sha256 of a file's bytes (hashed once per process while the file is unchanged:
    :func:`cached_sha256`)."""
    return cached_sha256(path)


def manifest(run_dir, names) -> dict:
    """``{name: {"size": bytes, "sha256": hex}}`` of the files ``names`` in ``run_dir``."""
    out = {}
    for name in names:
        p = Path(run_dir) / name
        out[name] = {"size": p.stat().st_size, "sha256": file_sha256(p)}
    return out


def seal_of(record: dict) -> str:
    """sha256 of a record without its unsealed keys (the seal)."""
    body = {k: v for k, v in record.items() if k not in UNSEALED_KEYS}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def sealed(record: dict) -> dict:
    """``record`` with its seal ``record_sha256`` (any later edit of the record shows)."""
    rec = {k: v for k, v in record.items() if k not in UNSEALED_KEYS}
    return {**rec, "record_sha256": seal_of(rec)}


def verify(run_dir, strict: bool = True, record_name: str = RECORD_NAME) -> list[str]:
    """What is wrong with the run in ``run_dir``: an empty list when it verifies (see the
    module doc for every check). ``strict``: unlisted files count as a fault (leaf runs);
    ``record_name``: the record's file name (the report keeps ``report.json`` beside its
    HTML file)."""
    run_dir = Path(run_dir)
    rp = run_dir / record_name
    if not rp.is_file():
        return [f"{rp}: missing"]
    try:
        rec = io.read_json(rp)
    except (OSError, io.CorruptFileError) as exc:
        return [f"{rp}: unreadable ({exc})"]
    if not isinstance(rec, dict):
        return [f"{rp}: not a run record"]
    probs = []
    if rec.get("record_sha256") != seal_of(rec):
        probs.append(f"{rp}: the record was altered after it was written (seal differs)"
                     if "record_sha256" in rec else
                     f"{rp}: written by an older version, without checksums")
        return probs
    if "config" in rec and rec.get("config_hash") not in (None, config_hash(rec["config"])):
        probs.append(f"{rp}: its config does not hash to its config hash")
    files = rec.get("files")
    if not isinstance(files, dict):
        return probs + [f"{rp}: no file manifest"]
    for name, want in files.items():
        p = run_dir / name
        if not p.is_file():
            probs.append(f"{p}: missing")
            continue
        size = p.stat().st_size
        if size != want.get("size"):
            probs.append(f"{p}: {size} bytes, the record says {want.get('size')}")
            continue
        if file_sha256(p) != want.get("sha256"):
            probs.append(f"{p}: content differs from the record (sha256)")
            continue
        if p.suffix == ".parquet" and rec.get("config_hash"):
            try:
                meta = io.parquet_metadata(p)
            except io.CorruptFileError as exc:
                probs.append(f"{p}: {exc}")
                continue
            if meta.get("config_hash") != rec["config_hash"]:
                probs.append(f"{p}: carries config hash {str(meta.get('config_hash'))[:12]}, "
                             f"the record {rec['config_hash'][:12]}")
    children = rec.get("children") or {}
    for child, digest in children.items():
        cp = run_dir / child / RECORD_NAME
        if not cp.is_file():
            probs.append(f"{cp}: missing (a run the record lists)")
        elif file_sha256(cp) != digest:
            probs.append(f"{cp}: not the run the record lists (sha256 differs)")
        else:
            probs += verify(run_dir / child)
    if strict and "children" not in rec:
        listed = set(files) | {record_name}
        extra = sorted(e.name for e in run_dir.iterdir()
                       if e.name not in listed and not _is_ours(e))
        if extra:
            probs.append(f"{run_dir}: holds files its record does not list ({', '.join(extra)})")
    return probs


def load_verified(run_dir) -> tuple[dict | None, list[str]]:
    """(record, problems): the record of ``run_dir`` when it verifies, else None and why."""
    probs = verify(run_dir)
    if probs:
        return None, probs
    return io.read_json(Path(run_dir) / RECORD_NAME), []


# --------------------------------------------------------------------------- writing

def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); False where it is not supported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def swap_in(staging: Path, target: Path) -> None:
    """Make the complete directory ``staging`` the run ``target`` in one step (see the
    module doc); the old run, if any, is removed afterwards."""
    fault_point(f"commit {target}")
    side = staging.parent
    if not target.exists() or (target.is_dir() and not any(target.iterdir())):
        if target.is_dir():
            target.rmdir()
        os.rename(staging, target)
    elif _exchange(staging, target):
        shutil.rmtree(staging, ignore_errors=True)  # now the old run
    else:
        old = side / f"{OLD_PREFIX}{secrets.token_hex(4)}"
        os.rename(target, old)
        fault_point(f"commit {target} (second rename)")
        os.rename(staging, target)
        shutil.rmtree(old, ignore_errors=True)
    _fsync_dir(target.parent)


#: The staging directories this process has open (created, neither committed nor discarded),
#: with the pid that created them (a forked child inherits the mapping, not the directories).
_OPEN: dict[Path, tuple[int, Staging]] = {}


def discard_open_staging() -> list[Path]:
    """Remove every staging directory this process has open and is not swapping in: called
    when a stop signal arrives, so that a stage that does not come back soon from where the
    signal found it (numba loading a kernel, say) and is then killed leaves none behind. A
    commit under way is left to finish or to be undone by :func:`recover`."""
    gone = []
    for d, (pid, st) in list(_OPEN.items()):
        if pid == os.getpid() and not st.committing:
            shutil.rmtree(d, ignore_errors=True)
            _OPEN.pop(d, None)
            gone.append(d)
    return gone


def discard_staging_of(pids, roots) -> list[Path]:
    """Remove the staging directories that the processes ``pids`` of this host created for
    the runs under ``roots`` (each root's own sidecar and every sidecar inside the root):
    for a parent that had to kill its children (a sweep's workers) with SIGKILL, because
    their own stop handler (:func:`discard_open_staging`) did not run in time. Only the dead
    writers' directories go (the pid is in the name), never a live writer's; the old run
    that a commit cut short between its renames set aside stays for :func:`recover` to put
    back. Returns the directories removed."""
    heads = tuple(f"{STAGING_PREFIX}{host_name()}~{int(pid)}~" for pid in pids)
    if not heads:
        return []
    sides = []
    for root in (Path(r).absolute() for r in roots):
        sides.append(sidecar(root))
        for dirpath, dirnames, _ in os.walk(root):
            found = [d for d in dirnames if d.startswith(".") and d.endswith(SIDECAR_SUFFIX)]
            sides += [Path(dirpath) / d for d in found]
            dirnames[:] = [d for d in dirnames if d not in found]  # runs, not their sidecars
    gone = []
    for side in dict.fromkeys(sides):
        try:
            entries = list(side.iterdir())
        except OSError:
            continue
        for p in entries:
            if p.name.startswith(heads):
                shutil.rmtree(p, ignore_errors=True)
                gone.append(p)
    return gone


class Staging:
    """A new run being written beside its target; :meth:`commit` makes it the run.

    Parameters
    ----------
    target : path
        The run directory (checked by :func:`check_target`, locked by :func:`lock`).
    config_hash : str or None
        Written into every parquet file's metadata (verified on reuse).
    """

    def __init__(self, target, config_hash: str | None):
        self.target = Path(target).absolute()
        self.config_hash = config_hash
        side = sidecar(self.target)
        side.mkdir(parents=True, exist_ok=True)
        self.dir = side / f"{STAGING_PREFIX}{host_name()}~{os.getpid()}~{secrets.token_hex(4)}"
        self.committing = False
        _OPEN[self.dir] = (os.getpid(), self)  # before it exists: a signal finds it at once
        self.dir.mkdir()
        self.names: list[str] = []

    def path(self, name: str) -> Path:
        return self.dir / name

    def _add(self, name: str) -> None:
        if name not in self.names:
            self.names.append(name)

    def write_parquet(self, df, name: str, metadata: dict | None = None) -> Path:
        meta = dict(metadata or {})
        if self.config_hash is not None:
            meta["config_hash"] = self.config_hash
        self._add(name)
        return io.write_parquet(df, self.dir / name, metadata=meta)

    def write_bytes(self, data: bytes, name: str) -> Path:
        self._add(name)
        return io.write_bytes(data, self.dir / name)

    def commit(self, record: dict) -> dict:
        """Write the record (with the manifest of every file written here, and its seal)
        and swap the staging directory into the target. Returns the sealed record."""
        rec = sealed({**record, "files": manifest(self.dir, self.names)})
        io.write_json(rec, self.dir / RECORD_NAME)
        _fsync_dir(self.dir)
        self.committing = True
        swap_in(self.dir, self.target)
        _OPEN.pop(self.dir, None)
        return rec

    def discard(self) -> None:
        _OPEN.pop(self.dir, None)
        shutil.rmtree(self.dir, ignore_errors=True)


def commit_container(run_dir, record: dict, files=(), children=()) -> dict:
    """Commit the record of a container run (a sweep directory whose children are runs
    committed on their own): ``files`` of its own (already written atomically) and the
    sha256 of each child's record go into the manifest; the record is written last, so a
    kill before it leaves the previous record, which then no longer verifies."""
    run_dir = Path(run_dir)
    kids = {c: file_sha256(run_dir / c / RECORD_NAME) for c in children}
    rec = sealed({**record, "files": manifest(run_dir, files), "children": kids})
    io.write_json(rec, run_dir / RECORD_NAME)
    return rec


def record_attempt(target, record: dict) -> Path:
    """Keep the record of a failed attempt in the sidecar; the run itself is untouched."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    path = sidecar(target) / ATTEMPTS / f"{stamp}-{host_name()}-{os.getpid()}" / RECORD_NAME
    io.write_json(sealed(record), path)
    return path


def attempts(target) -> list[Path]:
    """Records of failed attempts at ``target``, oldest first."""
    d = sidecar(target) / ATTEMPTS
    return sorted(d.glob(f"*/{RECORD_NAME}")) if d.is_dir() else []


# --------------------------------------------------------------------------- verified reads
#
# The one way a reader (the figures and report stages, the report notebook, the run tools and
# the catalog) gets at another stage's output: the run must verify (:func:`verify`) and a
# table must be listed in its record, or :class:`RunDamaged` says which file and why. The
# digests of files already hashed in this process are kept by identity and stat
# (:func:`cached_sha256`), so a driver that verifies a run for reuse and then reads it hashes
# each file once.

#: (path, device, inode, size, mtime_ns, ctime_ns) -> sha256 of the files hashed so far. A
#: rewritten or replaced file has another inode or ctime (which a user cannot set back).
_DIGESTS: dict[tuple, str] = {}


def _stat_key(path: Path, st: os.stat_result) -> tuple:
    return (str(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def cached_sha256(path) -> str:
    """sha256 of the file ``path``, hashed at most once per process while its inode, size,
    mtime and ctime are unchanged."""
    p = Path(path).absolute()
    with open(p, "rb") as fh:
        key = _stat_key(p, os.fstat(fh.fileno()))
        if key not in _DIGESTS:
            _DIGESTS[key] = hashlib.file_digest(fh, "sha256").hexdigest()
    return _DIGESTS[key]


def forget_digests() -> None:
    """Drop the digests kept by :func:`cached_sha256` (tests)."""
    _DIGESTS.clear()


def damage_text(problems: list[str]) -> str:
    """One line for the problems :func:`verify` found: the first, and how many more."""
    more = len(problems) - 1
    return problems[0] + (f" (and {more} more problem{'s' * (more > 1)})" if more else "")


def run_state(run_dir, record_name: str = RECORD_NAME) -> tuple[str, dict | None, str]:
    """(state, record, why) of the run in ``run_dir`` for a reader: ``"absent"`` (no record
    and nothing else there: the stage was not run), ``"ok"`` (it verifies; the record),
    ``"legacy"`` (a record of an older version, without seal or manifest, or files without any
    record: nothing to check them against; the record or ``{}``, and why) or ``"damaged"``
    (why, naming the file: :func:`verify`). Readers that must show only verified data treat
    ``"legacy"`` as unusable; the report shows it under a note saying it is unverified."""
    run_dir = Path(run_dir)
    rp = run_dir / record_name
    if not rp.is_file():
        present = run_dir.is_dir() and any(not _is_ours(e) for e in run_dir.iterdir())
        if not present:
            return "absent", None, f"{run_dir}: not run"
        return "legacy", {}, f"{rp}: missing (files without a run record: nothing to verify)"
    problems = verify(run_dir, record_name=record_name)
    if problems:
        try:
            rec = io.read_json(rp)
        except (OSError, io.CorruptFileError):
            rec = None
        if isinstance(rec, dict) and "record_sha256" not in rec:
            return "legacy", rec, damage_text(problems)
        return "damaged", None, damage_text(problems)
    try:
        return "ok", io.read_json(rp), ""
    except (OSError, io.CorruptFileError) as exc:  # replaced since it was verified
        return "damaged", None, f"{rp}: unreadable ({exc})"


def verified_run(run_dir, record_name: str = RECORD_NAME) -> dict:
    """The record of the run in ``run_dir`` when it verifies (:func:`verify`); else raises
    :class:`RunDamaged` with ``"<file>: <why>"`` (an absent run too: ``run.json: missing``)."""
    state, rec, why = run_state(run_dir, record_name)
    if state == "legacy":
        raise RunDamaged(why)
    if state == "absent":
        raise RunDamaged(f"{Path(run_dir) / record_name}: missing (the stage was not run)")
    if state != "ok":
        raise RunDamaged(why)
    return rec


def robustness_run(results) -> Path | None:
    """The robustness run of the result set ``results`` that its readers show (the figures,
    the report and its provenance table all show this one run).

    The rule: the first of :data:`ROBUSTNESS_RUNS` under ``results`` that is not absent
    (:func:`run_state`: a record, or any file the store did not write), so the full design
    in ``robustness_full/`` whenever anything is there, else the reduced one in
    ``robustness/``. The choice is by presence only, never by which tables a run holds or
    whether it verifies: a damaged full run raises, it is never passed over for the reduced
    one, and a table the chosen run lacks is missing, not taken from the other run.

    Parameters
    ----------
    results : path
        The result set's directory (``results/paper``).

    Returns
    -------
    Path or None
        ``results/robustness_full`` or ``results/robustness``; None when neither holds
        anything (no robustness stage was run). A run of an older version without seal or
        manifest (state ``"legacy"``) is returned: the caller decides whether it may show
        it (:func:`read_table` refuses it).

    Raises
    ------
    RunDamaged
        When the chosen run does not verify (:func:`verify`) or is a run of another stage:
        the message names the file and why, ``run_dir`` is the chosen run.
    """
    return preferred_run(results, ROBUSTNESS_RUNS, "robustness")


def tradeoff_run(results) -> Path | None:
    """The tradeoff run of the result set ``results`` that its readers show: the first of
    :data:`TRADEOFF_RUNS` that is not absent (``tradeoff_full/`` of ``make tradeoff``, else
    the reduced ``tradeoff/``), by the rule of :func:`robustness_run`; None when neither holds
    anything. Raises :class:`RunDamaged` when the chosen run does not verify."""
    return preferred_run(results, TRADEOFF_RUNS, "tradeoff")


def frontier_run(results) -> Path | None:
    """The frontier run of the result set ``results`` that its readers show: the full study
    in ``frontier_full/`` whenever anything is there, else the reduced one in ``frontier/``
    (the rule of :func:`robustness_run`, :data:`FRONTIER_RUNS`); None when neither holds
    anything. Raises :class:`RunDamaged` as :func:`robustness_run` does."""
    return preferred_run(results, FRONTIER_RUNS, "frontier")


def preferred_run(results, names, stage: str) -> Path | None:
    """The first of the run directories ``names`` under ``results`` that is not absent
    (:func:`run_state`), by presence only; None when all are absent.

    Raises
    ------
    RunDamaged
        When that run does not verify or is a run of a stage other than ``stage``.
    """
    for name in names:
        run_dir = Path(results) / name
        state, rec, why = run_state(run_dir)
        if state == "absent":
            continue
        if state == "damaged":
            raise RunDamaged(why, run_dir)
        if state == "ok" and rec.get("stage") not in (None, stage):
            raise RunDamaged(f"{run_dir / RECORD_NAME}: a run of the {rec.get('stage')} "
                             f"stage, not of {stage}", run_dir)
        return run_dir
    return None


def read_table(run_dir, name: str, record: dict | None = None):
    """The parquet table ``name`` of the run in ``run_dir``, read only when the run verifies
    (:func:`verified_run`, or its already ``record``) and the record lists the file; the bytes
    read are the bytes checked against the record's sha256. Raises :class:`RunDamaged`
    naming the file otherwise, :class:`FileNotFoundError` when the run does not list it (a
    table that stage did not write)."""
    # deferred: pyarrow takes ~0.6 s to load and not every caller reads parquet
    import pyarrow.parquet as pq

    run_dir = Path(run_dir)
    rec = verified_run(run_dir) if record is None else record
    path = (run_dir / name).absolute()
    want = (rec.get("files") or {}).get(name)
    if want is None:
        raise FileNotFoundError(f"{path}: not a table of this run (its record does not list it)")
    try:
        with open(path, "rb") as fh:
            key = _stat_key(path, os.fstat(fh.fileno()))
            data = fh.read()
    except OSError as exc:
        raise RunDamaged(f"{path}: unreadable ({exc.strerror or exc})") from None
    digest = _DIGESTS.get(key) or hashlib.sha256(data).hexdigest()  # once per process
    if digest != want.get("sha256"):
        raise RunDamaged(f"{path}: content differs from the record (sha256)")
    _DIGESTS[key] = digest
    try:
        return pq.read_table(_io.BytesIO(data)).to_pandas()
    except Exception as exc:  # noqa: BLE001 - any parse failure of checked bytes is damage
        raise RunDamaged(f"{path}: not a readable parquet table ({exc})") from None
