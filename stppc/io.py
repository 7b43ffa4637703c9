"""File I/O of the library: atomic writes of parquet tables and JSON records.

A file is written to a temporary name in its destination directory, flushed and fsynced, then
renamed over the destination (``os.replace`` is atomic on POSIX), so a reader sees either the
old complete file or the new complete file, never a truncated one.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq


def _tmp_path(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    return Path(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_replace(tmp: Path, path: Path) -> None:
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the usual permissions
    os.replace(tmp, path)


def write_parquet(df: pd.DataFrame, path, metadata: dict | None = None) -> Path:
    """Write ``df`` to ``path`` atomically (deterministic: no pandas index, fixed row groups).
    ``metadata`` is stored as JSON in the schema's key-value metadata under ``stppc``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta.pop(b"pandas", None)  # carries library versions; keep files byte-stable across envs
    if metadata is not None:
        meta[b"stppc"] = json.dumps(metadata, sort_keys=True, default=str).encode()
    table = table.replace_schema_metadata(meta)
    tmp = _tmp_path(path)
    try:
        pq.write_table(table, tmp, compression="zstd", write_statistics=True,
                       row_group_size=1 << 20)
        _fsync_replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_parquet(path) -> pd.DataFrame:
    """Read a parquet table; raises :class:`CorruptFileError` naming the file when it is
    truncated or not parquet."""
    path = Path(path)
    try:
        return pq.read_table(path).to_pandas()
    except (pa.ArrowInvalid, pa.ArrowIOError, OSError) as exc:
        raise CorruptFileError(path, str(exc)) from exc


def parquet_metadata(path) -> dict:
    meta = pq.read_schema(path).metadata or {}
    raw = meta.get(b"stppc")
    return json.loads(raw) if raw else {}


def write_json(obj, path) -> Path:
    """Write ``obj`` as pretty, key-sorted JSON, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    try:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=2, sort_keys=True, default=_json_default)
            fh.write("\n")
        _fsync_replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_json(path) -> dict:
    path = Path(path)
    try:
        with open(path) as fh:
            return json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CorruptFileError(path, str(exc)) from exc


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class CorruptFileError(OSError):
    """A results file that cannot be read (truncated or corrupt)."""

    def __init__(self, path, reason):
        self.path = Path(path)
        super().__init__(f"corrupt or truncated file {self.path}: {reason}")
