"""The controller designs: one module per design, each holding its equations (scalar compiled
functions), its config schema, its array builder and how it derives from STPPC's switches,
declared by its :class:`~stppc.designs.base.Design` record; :data:`REGISTRY` lists them.

Everything else is derived from the registry: the kernel's design codes and parameter columns
(:mod:`stppc.engine.layout`), :class:`stppc.config.schema.ControllerConfig`, the problem
builder, and the design benchmark of the compare and robustness stages. A new design is its
module in this package, found by :func:`_discover` (docs/EXTENDING.md).
"""

from __future__ import annotations

import importlib
import pkgutil

from .base import Design

__all__ = ["BENCHMARKED", "REGISTRY", "Design", "by_name", "design_of"]

#: Modules of this package that are not designs.
_NOT_DESIGNS = frozenset({"base", "keys"})


def _discover() -> tuple[Design, ...]:
    """The ``DESIGN`` record of every module of this package, ordered by kernel code."""
    found = []
    for info in pkgutil.iter_modules(__path__):
        if info.name not in _NOT_DESIGNS and not info.name.startswith("_"):
            module = importlib.import_module(f"{__name__}.{info.name}")
            found.append(module.DESIGN)
    return tuple(sorted(found, key=lambda d: d.code))


#: Every design (each module's ``DESIGN``), in the order of their kernel codes
#: (``flags[F_CTRL]`` = :attr:`Design.code` = position).
REGISTRY: tuple[Design, ...] = _discover()

#: Names of the designs benchmarked against each other, in registry order.
BENCHMARKED = tuple(d.name for d in REGISTRY if d.benchmarked)


def by_name() -> dict[str, Design]:
    """The registry as ``controller.name -> Design``."""
    return {d.name: d for d in REGISTRY}


def design_of(name: str) -> Design:
    """The record of ``controller.name=<name>`` (KeyError if none)."""
    return by_name()[name]


def _check_registry() -> None:
    """Names and kernel columns must be unique (the layout gives each column one index) and
    the codes 0, 1, ... in order (the kernel's code of a design is its position)."""
    names = [d.name for d in REGISTRY]
    if len(set(names)) != len(names):
        raise ValueError(f"design names are not unique: {names}")
    codes = [d.code for d in REGISTRY]
    if codes != list(range(len(REGISTRY))):
        raise ValueError(f"design codes must be 0..{len(REGISTRY) - 1}, one each: "
                         f"{dict(zip(names, codes))}")
    for what in ("gains", "scen", "flags"):
        cols = [c for d in REGISTRY for c in getattr(d, what)]
        if len(set(cols)) != len(cols):
            raise ValueError(f"design {what} columns are not unique: {cols}")


_check_registry()
