"""Auxiliary system of eq. (9) that widens the performance bounds under saturation."""

from __future__ import annotations

from numba import njit

__all__ = ["AUX_TOP_READINGS", "auxiliary_rate", "auxiliary_top"]

#: Readings of the top of the chain (L_{n+1}, U_{n+1}).
AUX_TOP_READINGS = {"algebraic": 0, "integrated": 1}


@njit(cache=True)
def auxiliary_top(v, u):
    """Top of the auxiliary chain, eq. (9):
    ``L_{n+1} = (3/2 + 1/2 sign(v - u)) |v - u|``, ``U_{n+1} = (3/2 - 1/2 sign(v - u)) |v - u|``.

    Read as algebraic signals (default) these satisfy ``L_{n+1} - U_{n+1} = v - u``; under the
    ``integrated`` reading the same expressions are the derivatives of L_{n+1}, U_{n+1}.
    """
    e = v - u
    ae = abs(e)
    sg = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
    return (1.5 + 0.5 * sg) * ae, (1.5 - 0.5 * sg) * ae


@njit(cache=True)
def auxiliary_rate(state_j, state_next, b_j):
    """One link of the chain of eq. (9): ``L_j' = -b_{j,l} L_j + L_{j+1}`` (same for U)."""
    return -b_j * state_j + state_next
