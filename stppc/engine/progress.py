"""Progress bars (tqdm) that show on a terminal and stay quiet in CI logs and pipes.

A bar is shown when stderr is a terminal and the ``CI`` environment variable is unset;
``STPPC_PROGRESS=1`` forces bars on (e.g. under a pager that is a TTY for you but not for
Python), ``STPPC_PROGRESS=0`` forces them off.
"""

from __future__ import annotations

import os
import sys
import threading

from tqdm import tqdm

__all__ = ["Poller", "bar", "enabled", "track"]

_ON = ("1", "true", "yes", "on")
_OFF = ("0", "false", "no", "off")


def enabled(stream=None) -> bool:
    """Whether bars are shown on ``stream`` (default: stderr)."""
    forced = os.environ.get("STPPC_PROGRESS", "").strip().lower()
    if forced in _ON:
        return True
    if forced in _OFF or os.environ.get("CI"):
        return False
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def bar(total: int | None = None, desc: str | None = None, unit: str = "run", **kwargs):
    """A tqdm bar on stderr, disabled (no output at all) when :func:`enabled` is false or
    ``disable=True`` is given."""
    kwargs.setdefault("file", sys.stderr)
    kwargs.setdefault("dynamic_ncols", True)
    off = bool(kwargs.pop("disable", False)) or not enabled(kwargs["file"])
    return tqdm(total=total, desc=desc, unit=unit, disable=off, **kwargs)


def track(iterable, total: int | None = None, desc: str | None = None, unit: str = "run",
          **kwargs):
    """Iterate over ``iterable`` with a bar (see :func:`bar`)."""
    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)
    with bar(total=total, desc=desc, unit=unit, **kwargs) as b:
        for item in iterable:
            yield item
            b.update(1)


class Poller:
    """A bar fed by a background thread that calls ``count()`` every ``interval`` seconds;
    used for work done in other processes (the jobs of a parallel sweep), where the only
    shared signal is what has appeared on disk.

    Parameters
    ----------
    count : callable
        Returns the number of finished items so far.
    total : int or None
        Number of items, when known.
    desc : str
        Label of the bar.
    interval : float
        Seconds between two calls of ``count``.
    file : stream, optional
        Where the bar goes (default: stderr).
    """

    def __init__(self, count, total: int | None = None, desc: str | None = None,
                 interval: float = 0.5, file=None):
        self._count = count
        self._interval = interval
        self._stop = threading.Event()
        self._bar = bar(total=total, desc=desc, unit="job", file=file or sys.stderr)
        self._thread = None
        if not self._bar.disable:
            self._thread = threading.Thread(target=self._loop, daemon=True,
                                            name="stppc-progress")
            self._thread.start()

    def _refresh(self) -> None:
        try:
            n = int(self._count())
        except Exception:  # noqa: BLE001 - a progress bar never stops the work it watches
            return
        if n != self._bar.n:
            self._bar.n = n
            self._bar.refresh()

    def _loop(self) -> None:
        while not self._stop.wait(self._interval):
            self._refresh()

    def close(self) -> None:
        """Stop polling, show the final count and close the bar."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._refresh()
        self._bar.close()
