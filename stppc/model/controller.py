"""Virtual controls, control law, adaptive laws, DSC filter and saturation of the STPPC
design (eqs. 2, 21, 22, 40, 41, 56, 57, 71, 72)."""

from __future__ import annotations

from numba import njit

__all__ = [
    "ADAPTIVE_FORMS",
    "THETA_PLACEMENTS",
    "adaptive_rate",
    "control_law",
    "dsc_filter_rate",
    "error_coordinate",
    "saturation",
    "virtual_control",
    "virtual_control_first",
]

#: Where the theta term of eq. (40) sits.
THETA_PLACEMENTS = {"divided": 0, "multiplied": 1}
#: Grouping of the adaptive laws (41), (57), (72).
ADAPTIVE_FORMS = {"sigma_outside": 0, "sigma_inside": 1}


@njit(cache=True)
def saturation(v, u_min, u_max):
    """Asymmetric input saturation, eq. (2): u = u_max if v > u_max, u_min if v < u_min, else v."""
    if v > u_max:
        return u_max
    if v < u_min:
        return u_min
    return v


@njit(cache=True)
def error_coordinate(x_j, w_f, l_j, u_j):
    """Coordinate transform of eq. (21) for j >= 2: ``Q_j = x_j - w_{j,f} + L_j - U_j``."""
    return x_j - w_f + l_j - u_j


@njit(cache=True)
def dsc_filter_rate(alpha_prev, w_f, tau, beta):
    """First-order DSC filter, eq. (22): ``tau beta w_{j,f}' = alpha_{j-1} - w_{j,f}``.

    The text sets beta_i = 1 while the parameter list gives beta = 0.5; beta scales the time
    constant (see the reconstruction notes).
    """
    return (alpha_prev - w_f) / (tau * beta)


@njit(cache=True)
def virtual_control_first(q1, theta1, r1, psi, delta, d_hat1, c1, psi_l, psi_u, psi_t,
                          f_dot, b_l1, b_u1, l1, u1, t_dot, placement):
    """First virtual control alpha_{i,1}, eq. (40).

    ``alpha_1 = -Q_1 theta_1 / (2 r_1^2 psi Delta) - D_hat_1 - c_1 Q_1
    - psi_l/(psi Delta) (F' - b_{1,l} L_1) - psi_u/(psi Delta) (F' - b_{1,u} U_1)
    - psi_T/(psi Delta) T' - (3/2) Q_1``.
    ``placement`` 1 uses ``-psi Delta Q_1 theta_1 / (2 r_1^2)`` for the theta term instead.
    """
    pd = psi * delta
    if placement == 0:
        th = q1 * theta1 / (2.0 * r1 * r1 * pd)
    else:
        th = pd * q1 * theta1 / (2.0 * r1 * r1)
    return (-th - d_hat1 - c1 * q1
            - (psi_l / pd) * (f_dot - b_l1 * l1)
            - (psi_u / pd) * (f_dot - b_u1 * u1)
            - (psi_t / pd) * t_dot - 1.5 * q1)


@njit(cache=True)
def virtual_control(q, theta, r, d_hat, c):
    """Intermediate virtual control alpha_{i,j}, eq. (56):
    ``-Q_j theta_j / (2 r_j^2) - D_hat_j - c_j Q_j - (3/2) Q_j``."""
    return -q * theta / (2.0 * r * r) - d_hat - c * q - 1.5 * q


@njit(cache=True)
def control_law(q, theta, r, d_hat, c):
    """Designed control signal v_i, eq. (71):
    ``-Q_n theta_n / (2 r_n^2) - D_hat_n - c_n Q_n - (1/2) Q_n``."""
    return -q * theta / (2.0 * r * r) - d_hat - c * q - 0.5 * q


@njit(cache=True)
def adaptive_rate(q, theta, gamma, sigma, r, form):
    """Adaptive laws (41), (57), (72).

    ``form`` 0 (default): ``theta' = gamma Q^2 / (2 r^2) - sigma theta``;
    ``form`` 1: ``theta' = gamma (Q^2 / (2 r^2) - sigma theta)``.
    """
    if form == 0:
        return gamma * q * q / (2.0 * r * r) - sigma * theta
    return gamma * (q * q / (2.0 * r * r) - sigma * theta)
