"""Composite disturbance observer, eqs. (18)-(20).

``D_hat_j = k_d z_j - f_j`` with ``f_j' = k_d (x_{j+1} + W_hat Phi + D_hat_j - w_{j,f}' + L_j' - U_j')``
(``u`` in place of ``x_{j+1}`` for j = n), with ``z_j = Q_j``. The paper gives no update law for
W_hat, so ``W_hat Phi = 0`` and D_hat_j estimates the whole lumped term ``h_j + d_j``.
For j = 1 the base ``z_1`` is selectable: ``state`` (``z_1 = x_1``, default) or ``barrier``
(``z_1 = Q_1 = s``, the literal print, which does not fit the observer's form).
"""

from __future__ import annotations

from numba import njit

__all__ = ["OBSERVER_BASES", "observer_estimate", "observer_rate"]

OBSERVER_BASES = {"state": 0, "barrier": 1}


@njit(cache=True)
def observer_estimate(k_d, z, f):
    """Disturbance estimate of eq. (18): ``D_hat = k_d z - f``."""
    return k_d * z - f


@njit(cache=True)
def observer_rate(k_d, drive, d_hat, w_dot, l_dot, u_dot):
    """Auxiliary variable rate of eqs. (19)-(20):
    ``f' = k_d (drive + D_hat - w_f' + L' - U')`` where ``drive`` is x_{j+1} (or u for j = n)."""
    return k_d * (drive + d_hat - w_dot + l_dot - u_dot)
