"""The leader family's names and packing, without numba (the engine's numba-free layout
reserves one slot per packed parameter): :data:`KINDS`, :data:`PARAMS` and :func:`pack`. The
equations are :mod:`stppc.model.leader`."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["KINDS", "MAX_ORDER", "MAX_TERMS", "PARAMS", "P_HEIGHT", "P_OFFSET", "P_TAU", "P_TSTEP",
           "pack"]

#: ``leader.kind`` -> the code the engine reads.
KINDS = {"sine": 0, "sines": 1, "smooth_step": 2}
#: Most sinusoids of a ``sines`` leader.
MAX_TERMS = 4
#: Highest derivative order of a ``smooth_step`` leader (the designs need at most n <= 3).
MAX_ORDER = 6
#: The packed leader parameters (:func:`pack`): term m's amplitude, frequency and phase for
#: m = 1..MAX_TERMS (the first term is the ``sine`` leader's), then offset, height, t_step, tau.
PARAMS = tuple(f"{name}_{m}" for m in range(1, MAX_TERMS + 1)
               for name in ("amplitude", "omega", "phase")) + (
    "offset", "height", "t_step", "tau")
#: Positions of the offset and the smooth step's parameters in :data:`PARAMS`.
P_OFFSET, P_HEIGHT, P_TSTEP, P_TAU = (PARAMS.index(c) for c in ("offset", "height", "t_step", "tau"))


def _finite(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def pack(leader: dict) -> tuple[int, np.ndarray]:
    """(kind code, packed parameters) of a config's ``leader`` section.

    Raises :class:`ValueError` with the arguments (key, value, reason) for a value outside the
    family; the config layer turns them into its one-line message."""
    kind = leader.get("kind", "sine")
    if kind not in KINDS:
        raise ValueError("leader.kind", kind, f"choose one of {list(KINDS)}")
    p = np.zeros(len(PARAMS))
    offset = leader.get("offset", 0.0)
    if not _finite(offset):
        raise ValueError("leader.offset", offset, "must be a finite number")
    p[P_OFFSET] = float(offset)
    if kind in ("sine", "sines"):
        terms = [{"amplitude": leader.get("amplitude"), "omega": leader.get("omega"),
                  "phase": leader.get("phase", 0.0)}]
        if kind == "sines":
            terms = leader.get("terms") or []
            if not isinstance(terms, list | tuple) or not 1 <= len(terms) <= MAX_TERMS or \
                    not all(isinstance(term, dict) for term in terms):
                raise ValueError("leader.terms", terms, f"a sines leader has 1 to {MAX_TERMS} "
                                 "terms, each {amplitude, omega, phase}")
        for m, term in enumerate(terms):
            for j, name in enumerate(("amplitude", "omega", "phase")):
                v = term.get(name, 0.0 if name == "phase" else None)
                key = "leader." + (f"terms[{m}].{name}" if kind == "sines" else name)
                if not _finite(v):
                    raise ValueError(key, v, "must be a finite number")
                p[3 * m + j] = float(v)
    else:
        for name in ("height", "t_step", "tau"):
            v = leader.get(name)
            if not _finite(v):
                raise ValueError(f"leader.{name}", v, "must be a finite number")
            p[PARAMS.index(name)] = float(v)
        if p[P_TAU] <= 0:
            raise ValueError("leader.tau", leader.get("tau"), "must be > 0")
    return KINDS[kind], p
