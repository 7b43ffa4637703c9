"""Finished chunks of a long stage, kept beside its run so that an interrupted stage resumes.

A stage that computes its result in chunks (the frontier study) keeps each finished chunk as
one parquet file in the sidecar of its run (:func:`stppc.store.commit.sidecar`), under
``chunks/<key>/chunk-<k>.parquet``: ``key`` names what the chunks are of (the stage's config
without the keys that only say where it runs, and the code fingerprint), so chunks of another
config or code are never mixed in. Each file is written atomically
(:func:`stppc.store.io.write_parquet`: temporary file, fsync, rename; a write point of the
fault injection, label ``write <path>``) and carries the key and its index in its metadata;
a chunk that is absent, damaged or of another key counts as not done and is computed again.
Only the holder of the run's lock writes here (the stage function, inside
:func:`stppc.store.tracking.tracked_run`). The chunks are removed once the run they belong to is
committed (:meth:`ChunkStore.clear`); chunk folders of other keys are removed when a stage
opens its own (:meth:`ChunkStore.open`), under the lock.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from . import io
from .commit import sidecar

__all__ = ["CHUNKS_DIR", "ChunkStore"]

#: Folder of the sidecar holding the chunk folders, one per key.
CHUNKS_DIR = "chunks"


class ChunkStore:
    """The finished chunks of one computation (``key``) of the run ``target``.

    Parameters
    ----------
    target : path
        The run directory (the chunks live in its sidecar).
    key : str
        What the chunks are of (a hash; a file name).
    """

    def __init__(self, target, key: str):
        self.target = Path(target).absolute()
        self.key = str(key)
        self.dir = sidecar(self.target) / CHUNKS_DIR / self.key

    def path(self, k: int) -> Path:
        """The file of chunk ``k``."""
        return self.dir / f"chunk-{int(k):06d}.parquet"

    def open(self) -> list[str]:
        """Under the lock, before computing: remove the chunk folders of other keys and the
        temporary files killed writers left in this one. Returns what was done."""
        done = []
        root = self.dir.parent
        if root.is_dir():
            for p in root.iterdir():
                if p != self.dir:
                    shutil.rmtree(p, ignore_errors=True)
                    done.append(f"removed the chunks {p.name} (another config or code)")
        if self.dir.is_dir():
            for p in self.dir.glob(".*.tmp"):
                p.unlink(missing_ok=True)
        return done

    def done(self, k: int) -> bool:
        """Whether chunk ``k`` is finished: its file exists, reads with its checksums and
        carries this key and index."""
        p = self.path(k)
        if not p.is_file():
            return False
        try:
            meta = io.parquet_metadata(p)
            io.verify_parquet(p)
        except io.CorruptFileError:
            return False
        return meta.get("chunk_key") == self.key and meta.get("chunk") == int(k)

    def finished(self, chunks) -> list[int]:
        """The chunks of ``chunks`` that are finished (:meth:`done`)."""
        return [k for k in chunks if self.done(k)]

    def write(self, k: int, df) -> Path:
        """Keep chunk ``k`` (a DataFrame), atomically."""
        return io.write_parquet(df, self.path(k), metadata={"chunk_key": self.key,
                                                            "chunk": int(k)})

    def read(self, k: int):
        """The rows of chunk ``k`` (raises :class:`stppc.store.io.CorruptFileError`)."""
        return io.read_parquet(self.path(k))

    def clear(self) -> None:
        """Remove this key's chunks (after the run they belong to is committed)."""
        shutil.rmtree(self.dir, ignore_errors=True)
        root = self.dir.parent
        if root.is_dir() and not any(root.iterdir()):
            root.rmdir()
