"""Run records: config hash, code version, package versions, host, timing and outcome.

A run directory is complete when its ``run.json`` exists; it is written last and atomically,
so an interrupted run leaves no record and is recomputed.
"""

from __future__ import annotations

import hashlib
import json
import platform
import socket
import subprocess
import time
from datetime import datetime, timezone
from functools import lru_cache
from importlib import metadata
from pathlib import Path

#: Config keys that say where output goes, not what is computed.
NON_SEMANTIC_KEYS = ("out_dir", "force", "hydra", "results_root", "progress")
KEY_PACKAGES = ("numpy", "scipy", "numba", "pandas", "pyarrow", "hydra-core", "omegaconf",
                "matplotlib")
RECORD_NAME = "run.json"


def canonical_config(cfg: dict) -> dict:
    """The resolved config without output-location keys."""
    return {k: v for k, v in cfg.items() if k not in NON_SEMANTIC_KEYS}


def config_hash(cfg: dict) -> str:
    """sha256 of the canonical JSON (sorted keys, no whitespace) of the resolved config,
    excluding output paths."""
    blob = json.dumps(canonical_config(cfg), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


@lru_cache(maxsize=1)
def code_version() -> dict:
    """Git commit and dirty flag of the source tree (ignoring generated output), and the
    package version."""
    root = Path(__file__).resolve().parent.parent
    commit, dirty = None, None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
        st = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                             "stppc", "pipelines", "conf", "pyproject.toml"], cwd=root,
                            capture_output=True, text=True, timeout=10)
        dirty = bool(st.stdout.strip()) if st.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        version = metadata.version("stppc")
    except metadata.PackageNotFoundError:
        version = None
    return {"git_commit": commit, "git_dirty": dirty, "package_version": version}


def code_fingerprint() -> str:
    """Hash of the library and pipeline sources: the code version used for caching, which
    also changes with uncommitted edits."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for sub in ("stppc", "pipelines"):
        for p in sorted((root / sub).rglob("*.py")):
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def package_versions() -> dict:
    out = {"python": platform.python_version()}
    for name in KEY_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class Timer:
    def __init__(self):
        self.start_iso = now_iso()
        self._t0 = time.perf_counter()

    def stop(self) -> dict:
        return {"start": self.start_iso, "end": now_iso(),
                "wall_time_s": round(time.perf_counter() - self._t0, 6)}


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
        "status": status,
        "overrides": list(overrides or []),
        **timer.stop(),
    }
    if extra:
        rec.update(extra)
    return rec


TERMINAL_STATUSES = ("ok", "singular", "diverged")


def load_record(out_dir) -> dict | None:
    """The run record in ``out_dir``, or None when absent or unreadable."""
    from . import io

    path = Path(out_dir) / RECORD_NAME
    if not path.is_file():
        return None
    try:
        return io.read_json(path)
    except io.CorruptFileError as exc:
        _warn(f"{exc}; recomputing")
        return None


def _warn(msg: str) -> None:
    import sys

    print(f"warning: {msg}", file=sys.stderr)


def files_intact(out_dir, files) -> bool:
    """True when every listed file exists and its parquet footer (or JSON) parses; a corrupt
    file is reported by name."""
    import pyarrow.parquet as pq

    from . import io

    for name in files or []:
        p = Path(out_dir) / name
        if not p.is_file():
            return False
        try:
            if p.suffix == ".parquet":
                pq.read_metadata(p)
            elif p.suffix == ".json":
                io.read_json(p)
        except Exception as exc:  # noqa: BLE001 - any read failure means recompute
            _warn(f"corrupt or truncated file {p}: {exc}; recomputing")
            return False
    return True


def reusable(out_dir, cfg: dict, force: bool = False) -> dict | None:
    """The finished record in ``out_dir`` if it was computed from the same config (hash) and
    the same code (fingerprint) and all its files are intact; else None."""
    if force:
        return None
    rec = load_record(out_dir)
    if rec is None or rec.get("status") not in TERMINAL_STATUSES:
        return None
    if rec.get("config_hash") != config_hash(cfg):
        return None
    if rec.get("code", {}).get("fingerprint") != code_fingerprint():
        return None
    if not files_intact(out_dir, rec.get("files")):
        return None
    return rec
