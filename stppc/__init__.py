"""stppc: reproduction of saturation-tolerant prescribed performance control.

Importing the package sets one place for numba's compiled-code cache, ``<repository
root>/.numba_cache``, unless ``NUMBA_CACHE_DIR`` is already set in the environment (which
then wins). numba reads the variable when it is first imported, and every way into the
project (``make``, ``python -m pipelines.*``, ``python -m stppc.*``, :func:`stppc.config.loader.load`,
the tests, the launchers' worker processes) imports this package before numba, so all of them
share the kernels compiled once instead of compiling them again (tens of seconds each).
Outside a source checkout (no ``pyproject.toml`` beside the package) numba's own default is
left alone. Inside that directory the compiled code lives in a subdirectory named by the hash
of the sources numba compiles (:func:`compiled_sources_key`), so an edited equation is never
served from a stale cache.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

__all__ = ["NUMBA_CACHE_DIR", "ROOT", "compiled_sources_key"]

#: The repository root of a source checkout (the parent of this package).
ROOT = Path(__file__).resolve().parent.parent
#: numba's compile cache of a source checkout; ``NUMBA_CACHE_DIR`` overrides it.
NUMBA_CACHE_DIR = ROOT / ".numba_cache"



#: Sources of the kernel's compile-time constants (the array layout, the design registry's
#: codes and columns), which use no ``njit`` themselves.
_CONSTANT_SOURCES = ("engine/layout.py", "designs/", "model/leader_family.py")


def compiled_sources_key(package_dir=None) -> str:
    """Hash of the package's sources that numba compiles (those that use ``njit``, and those
    whose constants the kernels bake in: the layout and the designs).

    The engine's kernels inline the equation functions of other modules, and numba's disk
    cache checks only the file that defines each kernel: after an edit of, say,
    ``controller.py`` a filled cache would keep running the old equations. Keying the cache
    directory by this hash makes any such edit compile afresh."""
    h = hashlib.sha256()
    here = Path(package_dir) if package_dir else Path(__file__).resolve().parent
    for p in sorted(here.rglob("*.py")):  # every subpackage
        text = p.read_bytes()
        rel = p.relative_to(here).as_posix()
        if b"njit" in text or rel.startswith(_CONSTANT_SOURCES):
            h.update(rel.encode() + b"\0" + text)
    return h.hexdigest()[:16]


def _set_numba_cache() -> None:
    base = os.environ.get("NUMBA_CACHE_DIR")
    if not base:
        if not (ROOT / "pyproject.toml").is_file():
            return  # not a source checkout: numba's own default
        base = str(NUMBA_CACHE_DIR)
    key = compiled_sources_key()
    if Path(base).name != key:  # a child process inherits the keyed directory as it is
        base = str(Path(base) / key)
    os.environ["NUMBA_CACHE_DIR"] = base
    numba = sys.modules.get("numba")
    if numba is not None:  # imported before this package: tell its config too
        numba.config.CACHE_DIR = base


_set_numba_cache()
