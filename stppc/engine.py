"""Closed-loop engine: one compiled right-hand side, a batched fixed-step RK4 integrator and a
``scipy.integrate.solve_ivp`` reference path that calls the same right-hand side.

Every equation lives in its part module (performance, plant, leader, auxiliary, observer,
controller, baseline); :func:`closed_loop_rhs` only wires them together for all agents.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .auxiliary import auxiliary_rate, auxiliary_top
from .baseline import actuator_fault, predefined_time_term, prescribed_time_bound
from .controller import (
    adaptive_rate,
    control_law,
    dsc_filter_rate,
    error_coordinate,
    saturation,
    virtual_control,
    virtual_control_first,
)
from .layout import (
    A_BETA, A_F0, A_FINF, A_GU, A_RHO, A_TAU, A_UBAR, A_UMAX, A_UMIN,
    F_ADAPT, F_AUX, F_AUXTOP, F_CTRL, F_FFORM, F_OBS, F_OBSBASE, F_SHIFT, F_THETA,
    G_BL, G_BU, G_C, G_GAMMA, G_KCUB, G_KD, G_KLIN, G_KSIN, G_R, G_SIGMA, G_TH0, G_X0,
    NSC, NST, S_AF, S_KAPPA, S_LAMP, S_LOFF, S_LOM, S_LPH, S_PTG, S_TA, S_TB, S_TP,
    ST_AGENT, ST_CODE, ST_NSAMP, ST_TIME, n_channels, n_states,
)
from .leader import leader_derivative
from .observer import observer_estimate, observer_rate
from .performance import barrier_partials, barrier_transform, performance_bound, shift_function
from .plant import disturbance, nonlinearity


@njit(cache=True)
def closed_loop_rhs(t, X, dX, obs, want_obs, gains, agent, scen, flags, dist,
                    indptr, indices, weights, pins, scratch):
    """Right-hand side of the whole closed loop for one parameter set.

    Parameters
    ----------
    t : float
    X : ndarray (N, 6n+1)
        States of all agents (layout :func:`stppc.layout.state_slices`).
    dX : ndarray (N, 6n+1)
        Output: time derivatives.
    obs : ndarray (N, C)
        Output (when ``want_obs``): observation channels (:func:`stppc.layout.channel_names`).
    gains, agent, scen, flags, dist : ndarray
        Parameters of this set (see :mod:`stppc.layout`).
    indptr, indices, weights, pins : ndarray
        CSR adjacency A and leader pins b.
    scratch : ndarray (4, n)
        Work space.

    Returns
    -------
    margin : float
        ``min_i min(P_l + eta, P_u - eta)``, the distance to the barrier (<= 0: singular).
    agent : int
        Index of the agent attaining it.
    """
    N = X.shape[0]
    n = gains.shape[1]
    ctrl = flags[F_CTRL]
    obs_on = flags[F_OBS] != 0
    aux_on = flags[F_AUX] != 0
    aux_top = flags[F_AUXTOP]
    obs_base = flags[F_OBSBASE]
    placement = flags[F_THETA]
    aform = flags[F_ADAPT]
    fform = flags[F_FFORM]
    # time-only work, once per call
    if flags[F_SHIFT] != 0:
        T, Td = shift_function(t, scen[S_TA])
    else:
        T, Td = 1.0, 0.0
    y0 = leader_derivative(t, scen[S_LAMP], scen[S_LOM], scen[S_LPH], scen[S_LOFF], 0)
    t_b = scen[S_TB]
    t_p = scen[S_TP]
    ptg = scen[S_PTG]
    kappa = scen[S_KAPPA]
    a_f = scen[S_AF]
    iw = n
    i_f = 2 * n - 1
    ith = 3 * n - 1
    iL = 4 * n - 1
    iU = 5 * n - 1
    iLt = 6 * n - 1
    iUt = 6 * n
    Q = scratch[0]
    alpha = scratch[1]
    dhat = scratch[2]
    wdot = scratch[3]
    best = np.inf
    best_i = -1
    for i in range(N):
        g = gains[i]
        p = agent[i]
        y_i = X[i, 0]
        acc = 0.0
        deg = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            w = weights[k]
            acc += w * (y_i - X[indices[k], 0])
            deg += w
        b_i = pins[i]
        zeta = acc + b_i * (y_i - y0)  # eq. (3)
        delta = deg + b_i
        if ctrl == 0:
            F, Fd = performance_bound(t, p[A_F0], p[A_FINF], t_b, fform, a_f)
        else:
            F, Fd = prescribed_time_bound(t, p[A_F0], p[A_FINF], t_p, kappa)
        if aux_on:
            L1 = X[i, iL]
            U1 = X[i, iU]
        else:
            L1 = 0.0
            U1 = 0.0
        p_l = F + L1  # eq. (8)
        p_u = F + U1
        eta = T * zeta  # eq. (6)
        margin = min(p_l + eta, p_u - eta)
        if ctrl == 2:  # open loop: no barrier to respect
            margin = np.inf
        if margin != margin:  # NaN: report the first agent that produced it
            if best == best:
                best = margin
                best_i = i
        elif best == best and margin < best:
            best = margin
            best_i = i
        s = barrier_transform(zeta, T, p_l, p_u)
        psi, psi_l, psi_u, psi_t = barrier_partials(zeta, T, p_l, p_u)
        # coordinates (eq. 21), observer estimates (eq. 18), virtual controls (40, 56), v (71)
        v = 0.0
        for j in range(n):
            if j == 0:
                Q[0] = s
            else:
                lj = X[i, iL + j] if aux_on else 0.0
                uj = X[i, iU + j] if aux_on else 0.0
                Q[j] = error_coordinate(X[i, j], X[i, iw + j - 1], lj, uj)
            if obs_on:
                z = X[i, 0] if (j == 0 and obs_base == 0) else Q[j]
                dhat[j] = observer_estimate(g[j, G_KD], z, X[i, i_f + j])
            else:
                dhat[j] = 0.0
            th = X[i, ith + j]
            if j == 0:
                a = virtual_control_first(Q[0], th, g[0, G_R], psi, delta, dhat[0], g[0, G_C],
                                          psi_l, psi_u, psi_t, Fd, g[0, G_BL], g[0, G_BU],
                                          L1, U1, Td, placement)
            elif j < n - 1:
                a = virtual_control(Q[j], th, g[j, G_R], dhat[j], g[j, G_C])
            else:
                a = control_law(Q[j], th, g[j, G_R], dhat[j], g[j, G_C])
            if ctrl == 1:
                a += predefined_time_term(Q[j], ptg, t_p)
            alpha[j] = a
        v = alpha[n - 1] if ctrl != 2 else 0.0  # ctrl 2: open loop (plant checks)
        u = saturation(v, p[A_UMIN], p[A_UMAX])  # eq. (2)
        if ctrl == 1:
            u = actuator_fault(u, p[A_RHO], p[A_UBAR])
        # auxiliary system, eq. (9)
        if aux_on:
            if aux_top == 0:
                l_top, u_top = auxiliary_top(v, u)
                dX[i, iLt] = 0.0
                dX[i, iUt] = 0.0
            else:
                l_top = X[i, iLt]
                u_top = X[i, iUt]
                dlt, dut = auxiliary_top(v, u)
                dX[i, iLt] = dlt
                dX[i, iUt] = dut
            for j in range(n):
                l_next = X[i, iL + j + 1] if j < n - 1 else l_top
                u_next = X[i, iU + j + 1] if j < n - 1 else u_top
                dX[i, iL + j] = auxiliary_rate(X[i, iL + j], l_next, g[j, G_BL])
                dX[i, iU + j] = auxiliary_rate(X[i, iU + j], u_next, g[j, G_BU])
        else:
            for j in range(n):
                dX[i, iL + j] = 0.0
                dX[i, iU + j] = 0.0
            dX[i, iLt] = 0.0
            dX[i, iUt] = 0.0
        # DSC filters, eq. (22)
        wdot[0] = 0.0
        for j in range(1, n):
            wd = dsc_filter_rate(alpha[j - 1], X[i, iw + j - 1], p[A_TAU], p[A_BETA])
            wdot[j] = wd
            dX[i, iw + j - 1] = wd
        # adaptive laws (41), (57), (72)
        for j in range(n):
            dX[i, ith + j] = adaptive_rate(Q[j], X[i, ith + j], g[j, G_GAMMA], g[j, G_SIGMA],
                                           g[j, G_R], aform)
        # plant, eq. (1), and observer rates, eqs. (19)-(20)
        x1 = X[i, 0]
        for j in range(n):
            xj = X[i, j]
            h = nonlinearity(x1, xj, g[j, G_KSIN], g[j, G_KLIN], g[j, G_KCUB])
            d = disturbance(t, dist[i, j])
            if j < n - 1:
                drive = X[i, j + 1]
                dX[i, j] = drive + h + d
                d_true = h + d
            else:
                drive = u
                dX[i, j] = p[A_GU] * u + h + d
                d_true = h + d + (p[A_GU] - 1.0) * u
            if obs_on:
                if j == 0 and obs_base == 0:
                    df = observer_rate(g[j, G_KD], drive, dhat[j], 0.0, 0.0, 0.0)
                else:
                    df = observer_rate(g[j, G_KD], drive, dhat[j], wdot[j],
                                       dX[i, iL + j], dX[i, iU + j])
            else:
                df = 0.0
            dX[i, i_f + j] = df
            if want_obs:
                obs[i, NSC + j] = xj
                obs[i, NSC + n + j] = dhat[j]
                obs[i, NSC + 2 * n + j] = d_true
                obs[i, NSC + 3 * n + j] = X[i, iL + j]
                obs[i, NSC + 4 * n + j] = X[i, iU + j]
                obs[i, NSC + 5 * n + j] = X[i, ith + j]
                obs[i, NSC + 6 * n + j] = Q[j]
                obs[i, NSC + 7 * n + j] = alpha[j]
        if want_obs:
            obs[i, 0] = y_i
            obs[i, 1] = y0
            obs[i, 2] = zeta
            obs[i, 3] = eta
            obs[i, 4] = -p_l
            obs[i, 5] = p_u
            obs[i, 6] = v
            obs[i, 7] = u
            obs[i, 8] = 1.0 if (v > p[A_UMAX] or v < p[A_UMIN]) else 0.0
            obs[i, 9] = F
            obs[i, 10] = T
            obs[i, 11] = s
            obs[i, 12] = margin
    return best, best_i


@njit(cache=True)
def initial_state(gains, agent, scen, flags, dist, indptr, indices, weights, pins, t0):
    """Initial state: x(0), theta(0) from the parameters, L = U = 0, each DSC filter started
    at its input (``w_{j,f}(0) = alpha_{j-1}(0)``, eq. 22) and each observer variable chosen
    so that ``D_hat_j(0) = 0``. Levels are set in order because alpha_{j} depends on the
    lower levels only."""
    N = gains.shape[0]
    n = gains.shape[1]
    S = n_states(n)
    X = np.zeros((N, S))
    for i in range(N):
        for j in range(n):
            X[i, j] = gains[i, j, G_X0]
            X[i, 3 * n - 1 + j] = gains[i, j, G_TH0]
    dX = np.zeros((N, S))
    obs = np.zeros((N, n_channels(n)))
    scratch = np.zeros((4, n))
    NSCn = NSC
    for j in range(n):
        closed_loop_rhs(t0, X, dX, obs, True, gains, agent, scen, flags, dist,
                        indptr, indices, weights, pins, scratch)
        for i in range(N):
            z = X[i, 0] if (j == 0 and flags[F_OBSBASE] == 0) else obs[i, NSCn + 6 * n + j]
            X[i, 2 * n - 1 + j] = gains[i, j, G_KD] * z
        if j < n - 1:
            closed_loop_rhs(t0, X, dX, obs, True, gains, agent, scen, flags, dist,
                            indptr, indices, weights, pins, scratch)
            for i in range(N):
                X[i, n + j] = obs[i, NSCn + 7 * n + j]
    return X


@njit(cache=True)
def _all_finite(X):
    for v in X.ravel():
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def rk4_integrate(X0, t0, dt, n_steps, stride, gains, agent, scen, flags, dist,
                  indptr, indices, weights, pins, out, status):
    """Fixed-step classical RK4 of one parameter set, sampling every ``stride`` steps into
    ``out`` (n_samples, N, C). Stops at a barrier crossing (any stage; status 1 ``singular``)
    or a non-finite state (status 2 ``diverged``), keeping the samples before it."""
    N, S = X0.shape
    n = gains.shape[1]
    X = X0.copy()
    k1 = np.empty((N, S))
    k2 = np.empty((N, S))
    k3 = np.empty((N, S))
    k4 = np.empty((N, S))
    tmp = np.empty((N, S))
    obs = np.empty((N, out.shape[2]))
    scratch = np.zeros((4, n))
    status[ST_CODE] = 0.0
    status[ST_TIME] = np.nan
    status[ST_AGENT] = -1.0
    ns = 0
    h2 = 0.5 * dt
    for step in range(n_steps + 1):
        t = t0 + step * dt
        want = (step % stride) == 0
        m, a = closed_loop_rhs(t, X, k1, obs, want, gains, agent, scen, flags, dist,
                               indptr, indices, weights, pins, scratch)
        if not (m > 0.0):
            status[ST_CODE] = 1.0 if math.isfinite(m) else 2.0
            status[ST_TIME] = t
            status[ST_AGENT] = a
            break
        if want:
            out[ns] = obs
            ns += 1
        if step == n_steps:
            break
        for q in range(N):
            for r in range(S):
                tmp[q, r] = X[q, r] + h2 * k1[q, r]
        m, a = closed_loop_rhs(t + h2, tmp, k2, obs, False, gains, agent, scen, flags, dist,
                               indptr, indices, weights, pins, scratch)
        if not (m > 0.0):
            status[ST_CODE] = 1.0 if math.isfinite(m) else 2.0
            status[ST_TIME] = t + h2
            status[ST_AGENT] = a
            break
        for q in range(N):
            for r in range(S):
                tmp[q, r] = X[q, r] + h2 * k2[q, r]
        m, a = closed_loop_rhs(t + h2, tmp, k3, obs, False, gains, agent, scen, flags, dist,
                               indptr, indices, weights, pins, scratch)
        if not (m > 0.0):
            status[ST_CODE] = 1.0 if math.isfinite(m) else 2.0
            status[ST_TIME] = t + h2
            status[ST_AGENT] = a
            break
        for q in range(N):
            for r in range(S):
                tmp[q, r] = X[q, r] + dt * k3[q, r]
        m, a = closed_loop_rhs(t + dt, tmp, k4, obs, False, gains, agent, scen, flags, dist,
                               indptr, indices, weights, pins, scratch)
        if not (m > 0.0):
            status[ST_CODE] = 1.0 if math.isfinite(m) else 2.0
            status[ST_TIME] = t + dt
            status[ST_AGENT] = a
            break
        c = dt / 6.0
        for q in range(N):
            for r in range(S):
                X[q, r] += c * (k1[q, r] + 2.0 * k2[q, r] + 2.0 * k3[q, r] + k4[q, r])
        if not _all_finite(X):
            status[ST_CODE] = 2.0
            status[ST_TIME] = t + dt
            for q in range(N):
                bad = False
                for r in range(S):
                    if not math.isfinite(X[q, r]):
                        bad = True
                if bad:
                    status[ST_AGENT] = q
                    break
            break
    status[ST_NSAMP] = ns


@njit(cache=True, parallel=True)
def rk4_batch(t0, dt, n_steps, stride, gains, agent, scen, flags, dist,
              indptr, indices, weights, pins, out, status):
    """Batched RK4: parameter set b uses ``gains[b]``, ``agent[b]``, ... and writes
    ``out[b]`` and ``status[b]``. Parallel over the batch (numba prange)."""
    B = gains.shape[0]
    for b in prange(B):
        X0 = initial_state(gains[b], agent[b], scen[b], flags[b], dist[b],
                           indptr[b], indices[b], weights[b], pins[b], t0)
        rk4_integrate(X0, t0, dt, n_steps, stride, gains[b], agent[b], scen[b], flags[b],
                      dist[b], indptr[b], indices[b], weights[b], pins[b], out[b], status[b])


@njit(cache=True)
def rk4_batch_serial(t0, dt, n_steps, stride, gains, agent, scen, flags, dist,
                     indptr, indices, weights, pins, out, status):
    """Same as :func:`rk4_batch` on one thread (reference for the parallel speed-up)."""
    B = gains.shape[0]
    for b in range(B):
        X0 = initial_state(gains[b], agent[b], scen[b], flags[b], dist[b],
                           indptr[b], indices[b], weights[b], pins[b], t0)
        rk4_integrate(X0, t0, dt, n_steps, stride, gains[b], agent[b], scen[b], flags[b],
                      dist[b], indptr[b], indices[b], weights[b], pins[b], out[b], status[b])


@njit(cache=True)
def rhs_flat(t, y, N, gains, agent, scen, flags, dist, indptr, indices, weights, pins):
    """Flat-vector wrapper of :func:`closed_loop_rhs` for ``solve_ivp``; returns (dy, margin)."""
    n = gains.shape[1]
    S = n_states(n)
    X = y.reshape((N, S))
    dX = np.empty((N, S))
    obs = np.empty((1, 1))
    scratch = np.zeros((4, n))
    m, a = closed_loop_rhs(t, X, dX, obs, False, gains, agent, scen, flags, dist,
                           indptr, indices, weights, pins, scratch)
    return dX.ravel(), m


@njit(cache=True)
def observe_flat(t, y, N, gains, agent, scen, flags, dist, indptr, indices, weights, pins):
    """Observation channels (N, C) at one state, through the same right-hand side."""
    n = gains.shape[1]
    S = n_states(n)
    X = y.reshape((N, S)).copy()
    dX = np.empty((N, S))
    obs = np.empty((N, n_channels(n)))
    scratch = np.zeros((4, n))
    closed_loop_rhs(t, X, dX, obs, True, gains, agent, scen, flags, dist,
                    indptr, indices, weights, pins, scratch)
    return obs
