"""What a controller design declares: the :class:`Design` record of its module."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["Design"]


@dataclass(frozen=True)
class Design:
    """One controller design, ``controller.name=<name>``: everything the rest of stppc derives
    from it (the kernel's design code and parameter columns, the config schema, the problem
    builder, the design benchmark of the compare and robustness stages).

    Parameters
    ----------
    name : str
        ``controller.name`` (and ``conf/controller/<name>.yaml``).
    code : int
        The kernel's ``flags[F_CTRL]`` value (the next free integer for a new design; the
        registry refuses gaps and duplicates).
    summary : str
        One line for listings.
    benchmarked : bool
        Compared in the design benchmark (the compare stage's ``designs.parquet``, the
        robustness stage's design tables); False for test fixtures.
    main_run : str or None
        The compare stage's main run that is the design's row (stppc, the baseline); None:
        a run ``design[<name>]`` derived from the STPPC node by ``switches``.
    switches : dict
        What turns the STPPC controller node into this design's (its YAML's switches).
    readings : tuple of (key, value)
        Other readings compared as extra rows ``<name>[key=value]``.
    schema : type or None
        A dataclass of the design's own ``controller`` keys (fields of
        :class:`stppc.config.schema.ControllerConfig`; defaults = its YAML's values).
    gains, scen, flags : tuple of str
        Its own kernel parameter columns: per agent and level (``gains[..., j, col]``), per run
        (``scen``) and per-run integer switches (``flags``); their indices follow the registry
        order (:mod:`stppc.engine.layout`).
    build : callable or None
        ``build(ctl, ctx)``: validate the design's keys (only when it is selected, each error a
        ``ConfigError`` naming the key) and fill its columns through ``ctx``
        (``ctx.n_agents``, ``ctx.order``, ``ctx.F_0``, ``ctx.F_inf``, ``ctx.gain(name, values)``,
        ``ctx.scen(name, value)``, ``ctx.flag(name, value)``; the core columns too, e.g. to
        zero a gain the design does not use).
    paper_bound : bool
        Its level-1 bound is eq. (5) (``controller.F_form``), which must stay positive.
    """

    name: str
    code: int
    summary: str
    benchmarked: bool = True
    main_run: str | None = None
    switches: dict = field(default_factory=dict)
    readings: tuple = ()
    schema: type | None = None
    gains: tuple = ()
    scen: tuple = ()
    flags: tuple = ()
    build: Callable | None = None
    paper_bound: bool = False
