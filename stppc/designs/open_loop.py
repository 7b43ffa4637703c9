"""``controller.name=open_loop``: v = 0 and no barrier (a test fixture for the plant and the
observer, not a design that is compared)."""

from __future__ import annotations

from .base import Design

__all__ = ["DESIGN"]

#: The registry record (:mod:`stppc.designs`).
DESIGN = Design(name="open_loop", code=2, summary="v = 0, no barrier (test fixture)",
                benchmarked=False)
