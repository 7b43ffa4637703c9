"""File I/O of the library: atomic writes of parquet tables and JSON records.

A file is written to a temporary name in its destination directory, flushed and fsynced, then
renamed over the destination (``os.replace`` is atomic on POSIX), so a reader sees either the
old complete file or the new complete file, never a truncated one.

Parquet files carry a CRC32 checksum of every data page, and :func:`read_parquet` and
:func:`verify_parquet` check them: a file damaged after it was written (a truncated copy, a
flipped bit in a data page) raises :class:`CorruptFileError` naming it instead of being read:
without the checksums most damage inside a page decodes without error into different
numbers, and a check of the footer alone sees none of it.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .osutil import fault_point, host_name, process_alive

__all__ = [
    "TMP_NAME",
    "CorruptFileError",
    "parquet_metadata",
    "read_json",
    "read_parquet",
    "tmp_writer",
    "verify_parquet",
    "write_bytes",
    "write_json",
    "write_parquet",
    "writer_alive",
]

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

# pandas and pyarrow are imported where a table is read or written: the reuse check of a
# finished run needs only the record, the hashes and a parquet footer, and a rerun that finds
# everything finished should not pay for loading them.

#: Temporary file of a write in progress: ``.<name>.<host>~<pid>~<random>.tmp``, so that a
#: cleanup can tell a killed writer's leftovers from another live process's write.
TMP_NAME = re.compile(r"^\.(?P<name>.+)\.(?P<host>[A-Za-z0-9._-]+)~(?P<pid>\d+)~[^.~]+\.tmp$")



def _tmp_path(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{host_name()}~{os.getpid()}~", suffix=".tmp",
                               dir=path.parent)
    os.close(fd)
    return Path(tmp)


def tmp_writer(tmp) -> tuple[str, int] | None:
    """(host, pid) of the process writing the temporary file ``tmp``, or None when the name
    does not say (an older naming)."""
    m = TMP_NAME.match(Path(tmp).name)
    return (m["host"], int(m["pid"])) if m else None


def writer_alive(tmp) -> bool:
    """Whether the process that is writing ``tmp`` still runs on this host (a temporary file of
    another host counts as alive: it cannot be checked from here)."""
    who = tmp_writer(tmp)
    if who is None:
        return False
    host, pid = who
    if host != host_name():
        return True
    return pid == os.getpid() or process_alive(pid)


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
    # deferred: pyarrow takes ~0.6 s to load and not every caller reads parquet
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta.pop(b"pandas", None)  # carries library versions; keep files byte-stable across envs
    if metadata is not None:
        meta[b"stppc"] = json.dumps(metadata, sort_keys=True, default=str).encode()
    table = table.replace_schema_metadata(meta)
    fault_point(f"write {path}")
    tmp = _tmp_path(path)
    try:
        pq.write_table(table, tmp, compression="zstd", write_statistics=True,
                       row_group_size=1 << 20, write_page_checksum=True)
        _fsync_replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _read_errors() -> tuple:
    """What pyarrow raises on a damaged file: a bad footer, page header or checksum, short
    reads."""
    # deferred: pyarrow takes ~0.6 s to load and not every caller reads parquet
    import pyarrow as pa

    return (pa.ArrowException, OSError, ValueError, KeyError)


def _read_table(path: Path) -> pa.Table:
    # deferred: pyarrow takes ~0.6 s to load and not every caller reads parquet
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, page_checksum_verification=True)
    except _read_errors() as exc:
        raise CorruptFileError(path, str(exc)) from exc


def read_parquet(path) -> pd.DataFrame:
    """Read a parquet table, checking its page checksums; raises :class:`CorruptFileError`
    naming the file when it is truncated, damaged, not parquet or absent."""
    path = Path(path)
    table = _read_table(path)
    try:
        return table.to_pandas()
    except _read_errors() as exc:
        raise CorruptFileError(path, str(exc)) from exc


def verify_parquet(path) -> None:
    """Read the whole file with page-checksum verification, without converting it; raises
    :class:`CorruptFileError` naming the file when it is damaged."""
    _read_table(Path(path))


def parquet_metadata(path) -> dict:
    """The key-value metadata of a parquet file (raises CorruptFileError)."""
    # deferred: pyarrow takes ~0.6 s to load and not every caller reads parquet
    import pyarrow.parquet as pq

    path = Path(path)
    try:
        meta = pq.read_schema(path).metadata or {}
        raw = meta.get(b"stppc")
        return json.loads(raw) if raw else {}
    except _read_errors() as exc:
        raise CorruptFileError(path, str(exc)) from exc


def write_bytes(data: bytes, path) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fault_point(f"write {path}")
    tmp = _tmp_path(path)
    try:
        tmp.write_bytes(data)
        _fsync_replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_json(obj, path) -> Path:
    """Write ``obj`` as pretty, key-sorted JSON, atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n"
    return write_bytes(text.encode(), path)


def read_json(path) -> dict:
    """A JSON file (raises CorruptFileError when it does not parse)."""
    path = Path(path)
    try:
        with open(path) as fh:
            return json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CorruptFileError(path, str(exc)) from exc


def _json_default(o):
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
