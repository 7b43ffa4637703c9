"""Helpers of the stage tests: compose the compare/check configs like their entry points do
(plain dicts), and run an entry point in its own process."""

import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import compose_plain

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
