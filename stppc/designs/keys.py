"""Config values read, checked and converted; each refusal is a ``ConfigError`` naming the key.

Shared by the problem builder (:mod:`stppc.config.scenario`) and the designs' own array
builders, which validate their keys only when their design is selected.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError

__all__ = [
    "boolean",
    "choice",
    "integer",
    "levels",
    "number",
    "per_agent",
    "per_agent_order",
    "require_off",
]


def number(key, value, *, positive=False, nonneg=False, finite=True) -> float:
    """``value`` as a float; refused if it is not a number (a bool is not one), not finite
    (unless ``finite=False``), or not > 0 / >= 0 when ``positive`` / ``nonneg``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(key, value, "must be a number")
    v = float(value)
    if finite and not math.isfinite(v):
        raise ConfigError(key, value, "must be finite")
    if positive and not v > 0:
        raise ConfigError(key, value, "must be > 0")
    if nonneg and not v >= 0:
        raise ConfigError(key, value, "must be >= 0")
    return v


def choice(key, value, options):
    """One of ``options`` (a dict: its value for ``value``; a sequence: ``value`` itself)."""
    if value not in options:
        raise ConfigError(key, value, f"unknown option; choose one of {sorted(options)}")
    return options[value] if isinstance(options, dict) else value


def boolean(key, value) -> bool:
    """``value`` if it is ``true`` or ``false`` (not 0, 1 or a string)."""
    if not isinstance(value, bool):
        raise ConfigError(key, value, "must be true or false")
    return value


def per_agent_order(key, value, n_agents, order, **kw) -> np.ndarray:
    """A length-n list (same for every agent) or an N x n nested list -> (N, n) array; each
    entry checked by :func:`number` with ``kw``."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(key, value, f"must be a list of {order} values (one per order j) "
                          f"or {n_agents} such lists (one per agent)")
    if len(value) and all(isinstance(r, (list, tuple)) for r in value):
        if len(value) != n_agents or any(len(r) != order for r in value):
            raise ConfigError(key, value, f"expected {n_agents} lists of {order} values")
        rows = [[number(f"{key}[{i}][{j}]", x, **kw) for j, x in enumerate(r)]
                for i, r in enumerate(value)]
        return np.array(rows, dtype=float)
    if len(value) != order:
        raise ConfigError(key, value, f"expected {order} values (system order n = {order})")
    row = [number(f"{key}[{j}]", x, **kw) for j, x in enumerate(value)]
    return np.tile(np.array(row, dtype=float), (n_agents, 1))


def per_agent(key, value, n_agents, **kw) -> np.ndarray:
    """A scalar (every agent) or one value per agent -> (N,) array."""
    if isinstance(value, (list, tuple)):
        if len(value) != n_agents:
            raise ConfigError(key, value, f"expected one value per agent ({n_agents})")
        return np.array([number(f"{key}[{i}]", x, **kw) for i, x in enumerate(value)])
    return np.full(n_agents, number(key, value, **kw))


def integer(key, value, *, low=0) -> int:
    """An integer >= ``low`` (a bool is not one)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ConfigError(key, value, f"must be an integer >= {low}")
    return int(value)


def levels(key, value, n_agents, order, **kw) -> np.ndarray:
    """A per-level list for the levels j = 2..n (n - 1 values, or one such list per agent)
    -> (N, n - 1) array."""
    what = (f"{order - 1} values, one per level j = 2..{order} (level 1 uses controller.F_0, "
            "controller.F_inf)")
    nested = isinstance(value, (list, tuple)) and len(value) and all(
        isinstance(r, (list, tuple)) for r in value)
    if not isinstance(value, (list, tuple)) or (not nested and len(value) != order - 1):
        raise ConfigError(key, value, f"must be a list of {what}")
    return per_agent_order(key, value, n_agents, order - 1, **kw)


def require_off(ctl: dict, design: str, keys, why: str) -> None:
    """Refuse a switch of the STPPC structure (``controller.<key>`` true) that ``design``
    does not have; ``why`` says what the design has instead."""
    for key in keys:
        if boolean(f"controller.{key}", ctl.get(key)):
            raise ConfigError(f"controller.{key}", ctl.get(key),
                              f"must be false for controller.name={design}: {why}")
