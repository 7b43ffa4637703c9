"""Closed-loop engine: one compiled right-hand side, a batched fixed-step RK4 integrator and a
``scipy.integrate.solve_ivp`` reference path that calls the same right-hand side.

Every equation lives in its part module (performance, plant, leader, auxiliary, observer,
controller, baseline, and the benchmark designs lcppc, awbs and funnel); :func:`closed_loop_rhs` only
wires them together for all agents.

Designs. The registry :data:`stppc.designs.REGISTRY` (as :data:`stppc.engine.layout.CONTROLLERS`)
maps ``controller.name`` to the value of ``flags[F_CTRL]``, so one compiled kernel runs every design and a batch may mix them. In
:func:`_rhs` each agent's controls and controller-state rates are one ``if ctrl == ...`` block
per design family: lcppc, funnel, and the STPPC backstepping shared by stppc, ptftc (+ predefined-time
terms and actuator fault), awbs (fixed bounds, lambda of Chen-Ge-Ren in the slot of U_n) and
the open-loop fixture; the level-1 bound of each design is chosen in :func:`_bound`.
docs/EXTENDING.md describes how to add one.

Only scalars reach the functions called inside the right-hand side. An inlined helper that
takes an array (or a call that LLVM does not inline) leaves numba's reference counting of the
kernel's arrays unpruned in the hot loop: moving the designs into helpers that take arrays made
the paper run 2.5 to 5 times slower (measured; NRT_incref/NRT_decref took a third of the time),
and a bound function taking ``scen`` and ``flags`` (inlined or not) alone made it
twice as slow.

Work that depends on t only (leader y_0, shift T(t), bound F(t) when F_0 and F_inf are the same
for every agent, disturbances that are the same for every agent) is evaluated once per distinct
time by :func:`time_terms` and shared by all agents; the RK4 integrator evaluates it twice per
step (at t_k + dt/2 for stages 2 and 3, and at t_{k+1} = t_0 + (k+1) dt for stage 4, whose
terms are those of the next step's stage 1).

Kernel functions are compiled with ``error_model="numpy"`` (a division by zero gives inf/nan,
which the integrator records as ``singular`` or ``diverged``, instead of raising inside the
compiled loop) and the right-hand side is inlined into the RK4 loop at a single call site, so
that no array arguments are passed (and reference-counted) per stage. The right-hand side is one
pass over the agents: the neighbour sums read a separate vector of every agent's y, the rest only
the agent's own row, so each agent's RK4 stage update is done right after its slopes (no extra
passes over the state). The arithmetic and its order are those of the textbook scheme, so the
trajectories are bit-identical to it (tests/test_engine_kernel.py).
"""

from __future__ import annotations

import contextlib
import functools
import math
from pathlib import Path

import numba
import numpy as np
from numba import njit, prange

from ..designs import awbs, baseline, funnel, lcppc
from ..model import auxiliary, controller, leader, observer, performance, plant
from . import layout
from .layout import (
    A_BETA,
    A_F0,
    A_FINF,
    A_GU,
    A_RHO,
    A_TAU,
    A_UBAR,
    A_UMAX,
    A_UMIN,
    BLOCK_INDEX,
    CHANNEL,
    CONTROLLERS,
    F_ADAPT,
    F_AUX,
    F_AUXTOP,
    F_CTRL,
    F_FFORM,
    F_OBS,
    F_OBSBASE,
    F_SHIFT,
    F_THETA,
    FLAG,
    G_BL,
    G_BU,
    G_C,
    G_GAMMA,
    G_KCUB,
    G_KD,
    G_KLIN,
    G_KSIN,
    G_R,
    G_SIGMA,
    G_TH0,
    G_X0,
    GAIN,
    NLEADER,
    NSC,
    S_AF,
    S_KAPPA,
    S_LEADER,
    S_LKIND,
    S_PTG,
    S_TA,
    S_TB,
    S_TP,
    SCEN,
    ST_AGENT,
    ST_CODE,
    ST_NSAMP,
    ST_TIME,
    STATE_OFFSET,
)

__all__ = [
    "KERNEL_OPTIONS",
    "NTT",
    "TIME_TERMS_PER_STEP",
    "TT_F",
    "TT_FD",
    "TT_T",
    "TT_TD",
    "TT_Y0",
    "actuator_fault",
    "adaptive_rate",
    "auxiliary_rate",
    "auxiliary_top",
    "barrier_partials",
    "barrier_transform",
    "closed_loop_rhs",
    "compensator_rate",
    "control_law",
    "disturbance",
    "dsc_filter_rate",
    "error_coordinate",
    "funnel_control_law",
    "funnel_derivative_funnel",
    "funnel_distance",
    "funnel_gain",
    "initial_state",
    "lcppc_level_error",
    "lcppc_normalized",
    "lcppc_performance",
    "lcppc_transformed",
    "lcppc_virtual",
    "leader_signal",
    "nonlinearity",
    "observe_flat",
    "observer_estimate",
    "observer_rate",
    "order_cache_dir",
    "performance_bound",
    "predefined_time_term",
    "prescribed_time_bound",
    "rhs_flat",
    "rk4_chunk_kernels",
    "rk4_integrate",
    "rk4_kernels",
    "saturation",
    "shared_terms",
    "shift_function",
    "time_terms",
    "virtual_control",
    "virtual_control_first",
]

#: Options of every kernel function: division by zero gives inf/nan (recorded as ``diverged`` or
#: ``singular`` by the integrator) instead of raising inside the compiled loop.
KERNEL_OPTIONS = {"cache": True, "error_model": "numpy"}


def _inline(part):
    """The part module's own function, compiled from its Python source for a call from the
    kernel (same code, one definition; only the compilation options differ), left to LLVM's
    inliner. Not numba's ``inline="always"``: that copies each function's numba IR into every
    call site and types the kernel again with it, which took half of a kernel variant's
    compile time (105 s against 56 s for the order-2 serial kernel); the results are
    bit-identical and the paper run 2-3 % slower (alternated in one process). Not cached on
    its own: the kernels that call it are, and a second cached copy of the part module's
    dispatcher (under its own ``error_model``) would share that one's cache index."""
    return njit(error_model="numpy")(part.py_func)


auxiliary_rate = _inline(auxiliary.auxiliary_rate)
auxiliary_top = _inline(auxiliary.auxiliary_top)
compensator_rate = _inline(awbs.compensator_rate)
actuator_fault = _inline(baseline.actuator_fault)
predefined_time_term = _inline(baseline.predefined_time_term)
prescribed_time_bound = _inline(baseline.prescribed_time_bound)
adaptive_rate = _inline(controller.adaptive_rate)
control_law = _inline(controller.control_law)
dsc_filter_rate = _inline(controller.dsc_filter_rate)
error_coordinate = _inline(controller.error_coordinate)
saturation = _inline(controller.saturation)
virtual_control = _inline(controller.virtual_control)
virtual_control_first = _inline(controller.virtual_control_first)
funnel_control_law = _inline(funnel.control_law)
funnel_derivative_funnel = _inline(funnel.derivative_funnel)
funnel_distance = _inline(funnel.funnel_distance)
funnel_gain = _inline(funnel.funnel_gain)
lcppc_level_error = _inline(lcppc.level_error)
lcppc_normalized = _inline(lcppc.normalized_error)
lcppc_performance = _inline(lcppc.performance_function)
lcppc_transformed = _inline(lcppc.transformed_error)
lcppc_virtual = _inline(lcppc.virtual_control)
leader_signal = _inline(leader.leader_signal)
observer_estimate = _inline(observer.observer_estimate)
observer_rate = _inline(observer.observer_rate)
barrier_partials = _inline(performance.barrier_partials)
barrier_transform = _inline(performance.barrier_transform)
performance_bound = _inline(performance.performance_bound)
shift_function = _inline(performance.shift_function)
disturbance = _inline(plant.disturbance)
nonlinearity = _inline(plant.nonlinearity)
#: State and channel counts of system order n (:mod:`stppc.engine.layout`), compiled.
n_states = njit(inline="always", **KERNEL_OPTIONS)(layout.n_states)
n_channels = njit(inline="always", **KERNEL_OPTIONS)(layout.n_channels)

# Offsets ``a n + b`` of the state blocks in an agent's row (layout.STATE_BLOCKS).
W_A, W_B = STATE_OFFSET["w_f"]
FO_A, FO_B = STATE_OFFSET["f"]
TH_A, TH_B = STATE_OFFSET["theta"]
L_A, L_B = STATE_OFFSET["L"]
U_A, U_B = STATE_OFFSET["U"]
LT_A, LT_B = STATE_OFFSET["L_top"]
UT_A, UT_B = STATE_OFFSET["U_top"]
# Output channels: the scalars, then block k of channels ``NSC + k n + j``.
(CH_Y, CH_Y0, CH_ZETA, CH_ETA, CH_LOWER, CH_UPPER, CH_V, CH_U, CH_SAT, CH_F, CH_T, CH_S,
 CH_MARGIN) = (CHANNEL[c] for c in ("y", "y_leader", "zeta", "eta", "lower", "upper", "v", "u",
                                    "saturated", "F", "T", "s", "margin"))
(B_X, B_DHAT, B_DTRUE, B_L, B_U, B_THETA, B_Q, B_ALPHA) = (
    BLOCK_INDEX[b] for b in ("x", "d_hat", "d_true", "L", "U", "theta", "Q", "alpha"))

# Design codes the kernel branches on (``flags[F_CTRL]``, positions in the design registry).
C_STPPC, C_PTFTC, C_OPEN, C_LCPPC, C_AWBS, C_FUNNEL = (
    CONTROLLERS[k] for k in ("stppc", "ptftc", "open_loop", "lcppc", "awbs", "funnel"))
# lcppc's columns (stppc.designs.lcppc)
G_K, G_RHO0, G_RHOINF = GAIN["k"], GAIN["rho_0"], GAIN["rho_inf"]
S_RHOL = SCEN["rho_decay"]
# awbs's columns (stppc.designs.awbs)
S_CLAM, S_MU = SCEN["c_lambda"], SCEN["mu"]
F_LAMFORM = FLAG["lambda_form"]
# funnel's columns (stppc.designs.funnel)
S_FS0, S_FS1, S_FD1, S_FK1 = (
    SCEN[k] for k in ("funnel_s0", "funnel_s1", "funnel_delta1", "funnel_kappa1"))

# Layout of the time-only terms array ``tt`` (length NTT + n): T, T', y_0, F, F' (F, F' only
# when shared by all agents), then d_j(t) for each order j whose disturbance is shared.
TT_T, TT_TD, TT_Y0, TT_F, TT_FD = range(5)
NTT = 5

#: Evaluations of :func:`time_terms` per RK4 step in :func:`rk4_integrate` (at t_k + dt/2 and
#: t_{k+1}; the latter serves the next step's first stage).
TIME_TERMS_PER_STEP = 2


@njit(inline='always', **KERNEL_OPTIONS)
def _bound(t, f_0, f_inf, ctrl, t_b, f_form, a_f, t_p, kappa, rho_l):
    """Level-1 bound F(t), F'(t) of the design ``ctrl``: eq. (5) (form ``f_form``) for STPPC,
    awbs and funnel (its error funnel 1/phi_0), the exponential rho_1 of lcppc (:func:`stppc.designs.lcppc.performance_function`, rate
    ``rho_l``), the prescribed-time bound of the ref. [30] stand-in otherwise. Scalar
    arguments only (see :func:`_rhs`)."""
    if ctrl == C_STPPC or ctrl == C_AWBS or ctrl == C_FUNNEL:
        return performance_bound(t, f_0, f_inf, t_b, f_form, a_f)
    if ctrl == C_LCPPC:
        return lcppc_performance(t, f_0, f_inf, rho_l)
    return prescribed_time_bound(t, f_0, f_inf, t_p, kappa)


@njit(**KERNEL_OPTIONS)
def shared_terms(agent, dist, shared):
    """Which time-only terms are the same for every agent: ``shared[0]`` = 1 when F_0 and F_inf
    are equal across agents, ``shared[1 + j]`` = 1 when the disturbance rows of order j are."""
    N = agent.shape[0]
    n = dist.shape[1]
    shared[0] = 1
    for i in range(1, N):
        if agent[i, A_F0] != agent[0, A_F0] or agent[i, A_FINF] != agent[0, A_FINF]:
            shared[0] = 0
    for j in range(n):
        shared[1 + j] = 1
        for i in range(1, N):
            for m in range(dist.shape[2]):
                for c in range(dist.shape[3]):
                    if dist[i, j, m, c] != dist[0, j, m, c]:
                        shared[1 + j] = 0


@njit(inline='always', **KERNEL_OPTIONS)
def time_terms(t, agent, scen, flags, dist, shared, tt):
    """Fill ``tt`` with the terms that depend on t only (layout ``TT_*``)."""
    n = dist.shape[1]
    if flags[F_SHIFT] != 0:
        T, Td = shift_function(t, scen[S_TA])
    else:
        T, Td = 1.0, 0.0
    tt[TT_T] = T
    tt[TT_TD] = Td
    tt[TT_Y0] = leader_signal(t, scen[S_LKIND], scen[S_LEADER:S_LEADER + NLEADER], 0)
    if shared[0] != 0:
        F, Fd = _bound(t, agent[0, A_F0], agent[0, A_FINF], flags[F_CTRL], scen[S_TB],
                       flags[F_FFORM], scen[S_AF], scen[S_TP], scen[S_KAPPA], scen[S_RHOL])
        tt[TT_F] = F
        tt[TT_FD] = Fd
    for j in range(n):
        if shared[1 + j] != 0:
            tt[NTT + j] = disturbance(t, dist[0, j])


@njit(inline='always', **KERNEL_OPTIONS)
def _rhs(t, tt, shared, Y, ys, yv, yc, dX, KS, upd, h_upd, out, ns, want_obs, gains, agent,
         scen, flags, dist, indptr, indices, weights, pins, Q, alpha, dhat, wdot, n):
    """Right-hand side at the state ``Y[ys]`` (N, S) with the time-only terms ``tt`` given
    (see :func:`closed_loop_rhs`); slopes into ``dX``, observation channels (when
    ``want_obs``) into ``out[ns]``. ``n`` is the system order (``gains.shape[1]``), passed in
    so that a caller compiled for one order makes it a constant (:func:`rk4_chunk_kernels`).

    One pass over the agents: neighbour sums (eq. 3), the level-1 bound, the design's block
    (controls, u = sat(v) of eq. 2, controller-state rates; see the module docstring), plant
    (eq. 1) with the observer rates, outputs. The neighbour sums read the y of every agent from
    ``yv[yc]`` (equal to ``Y[ys, :, 0]``; funnel's velocity error reads the x_2 of every agent
    from ``yv[2]``, copied from ``Y[ys, :, 1]`` before the pass, for funnel runs only);
    everything else reads only the agent's own row, so
    the RK4 stage update of that row follows at once (``upd``: -1 none; 0, 1, 2: ``KS = (0, KS, KS) +
    (1, 2, 2) dX`` and ``Y[1] = Y[0] + h_upd dX``; 3: ``Y[0] += h_upd (KS + dX)``, the
    classical ``X + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` in that order of operations), and the new
    y goes to ``yv[1 - yc]`` for the next stage.

    Returns
    -------
    margin, agent : float, int
        As :func:`closed_loop_rhs`.
    bad : int
        First agent whose updated state (``upd`` 3) is not finite, else -1.
    """
    N = Y.shape[1]
    S = Y.shape[2]
    ctrl = flags[F_CTRL]
    obs_on = flags[F_OBS] != 0
    aux_on = flags[F_AUX] != 0
    aux_top = flags[F_AUXTOP]
    obs_base = flags[F_OBSBASE]
    placement = flags[F_THETA]
    aform = flags[F_ADAPT]
    shared_f = shared[0] != 0
    T = tt[TT_T]
    Td = tt[TT_TD]
    y0 = tt[TT_Y0]
    t_p = scen[S_TP]
    ptg = scen[S_PTG]
    rho_l = scen[S_RHOL]
    awbs_on = ctrl == C_AWBS
    c_lam = scen[S_CLAM]
    mu = scen[S_MU]
    lam_form = flags[F_LAMFORM]
    funnel_on = ctrl == C_FUNNEL
    iw = W_A * n + W_B
    i_f = FO_A * n + FO_B
    ith = TH_A * n + TH_B
    iL = L_A * n + L_B
    iU = U_A * n + U_B
    iLt = LT_A * n + LT_B
    iUt = UT_A * n + UT_B
    best = np.inf
    best_i = -1
    bad = -1
    if funnel_on:  # x_2 of the stage input, before the pass overwrites the rows (funnel's e')
        for i in range(N):
            yv[2, i] = Y[ys, i, 1]
    for i in range(N):
        # neighbour sums (eq. 3) over the stage input's y of every agent, ``yv[yc]``
        y_i = yv[yc, i]
        acc = 0.0
        deg = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            w = weights[k]
            acc += w * (y_i - yv[yc, indices[k]])
            deg += w
        b_i = pins[i]
        zeta = acc + b_i * (y_i - y0)  # eq. (3)
        delta = deg + b_i
        if shared_f:
            F = tt[TT_F]
            Fd = tt[TT_FD]
        else:
            F, Fd = _bound(t, agent[i, A_F0], agent[i, A_FINF], ctrl, scen[S_TB],
                           flags[F_FFORM], scen[S_AF], t_p, scen[S_KAPPA], scen[S_RHOL])
        if ctrl == C_LCPPC:
            # ---- design lcppc (stppc.designs.lcppc): e_1 = zeta, rho_1 = F; per level the normalized
            # and transformed errors and alpha_j = -k_j eps_j; Q_j records e_j, s eps_1
            p_l = F
            p_u = F
            eta = zeta  # no shift function
            e = zeta
            rho = F
            margin = rho - abs(e)
            s = 0.0
            for j in range(n):
                if j > 0:
                    e = lcppc_level_error(Y[ys, i, j], alpha[j - 1])
                    rho, _ = lcppc_performance(t, gains[i, j, G_RHO0], gains[i, j, G_RHOINF],
                                               rho_l)
                    m_j = rho - abs(e)
                    # not min(): a NaN of a higher level (after |xi| >= 1 below it) must not win
                    if m_j < margin:  # noqa: PLR1730
                        margin = m_j
                eps = lcppc_transformed(lcppc_normalized(e, rho))
                if j == 0:
                    s = eps
                Q[j] = e
                dhat[j] = 0.0
                alpha[j] = lcppc_virtual(gains[i, j, G_K], eps)
            v = alpha[n - 1]
            u_min = agent[i, A_UMIN]
            u_max = agent[i, A_UMAX]
            u = saturation(v, u_min, u_max)  # eq. (2)
            for r in range(n, S):  # no controller state
                dX[i, r] = 0.0
        elif funnel_on:
            # ---- design funnel (stppc.designs.funnel): e = zeta, e' from the stage input's x_2
            # of every agent (yv[2], not Y[ys], whose rows before i already hold the next
            # stage); error funnel 1/phi_0 = F, derivative funnel 1/phi_1 = psi_1; Q records e, e'
            y0d = leader_signal(t, scen[S_LKIND], scen[S_LEADER:S_LEADER + NLEADER], 1)
            x2_i = yv[2, i]
            acc2 = 0.0
            for k in range(indptr[i], indptr[i + 1]):
                acc2 += weights[k] * (x2_i - yv[2, indices[k]])
            e_dot = acc2 + b_i * (x2_i - y0d)
            psi_1 = funnel_derivative_funnel(F, Fd, scen[S_FD1], scen[S_FK1])
            d_0 = funnel_distance(zeta, F)
            d_1 = funnel_distance(e_dot, psi_1)
            # not min(): a NaN must not lose against a number
            margin = d_1 if (d_1 < d_0 or math.isnan(d_1)) else d_0
            k_0 = funnel_gain(d_0)
            k_1 = funnel_gain(d_1)
            v = funnel_control_law(zeta, e_dot, k_0, k_1, scen[S_FS0], scen[S_FS1])
            p_l = F
            p_u = F
            eta = zeta  # no shift function
            s = k_0 * zeta  # transformed error e / (1 - phi_0^2 e^2)
            for j in range(n):
                Q[j] = 0.0
                dhat[j] = 0.0
                alpha[j] = 0.0
            Q[0] = zeta
            Q[1] = e_dot
            alpha[n - 1] = v
            u_min = agent[i, A_UMIN]
            u_max = agent[i, A_UMAX]
            u = saturation(v, u_min, u_max)  # eq. (2)
            for r in range(n, S):  # no controller state
                dX[i, r] = 0.0
        else:
            # ---- designs stppc, ptftc, awbs, open_loop: the STPPC backstepping
            if aux_on:
                L1 = Y[ys, i, iL]
                U1 = Y[ys, i, iU]
            else:
                L1 = 0.0
                U1 = 0.0
            p_l = F + L1  # eq. (8)
            p_u = F + U1
            eta = T * zeta  # eq. (6)
            margin = min(p_l + eta, p_u - eta)
            if ctrl == C_OPEN:  # open loop: no barrier to respect
                margin = np.inf
            s = barrier_transform(zeta, T, p_l, p_u)
            psi, psi_l, psi_u, psi_t = barrier_partials(zeta, T, p_l, p_u)
            # coordinates (eq. 21), observer estimates (eq. 18), virtual controls (40, 56),
            # v (71)
            for j in range(n):
                if j == 0:
                    Q[0] = s
                else:
                    lj = Y[ys, i, iL + j] if aux_on else 0.0
                    # awbs: lambda sits in the slot of U_n: Q_n = x_n - w_{n,f} - lambda
                    uj = Y[ys, i, iU + j] if (aux_on or (awbs_on and j == n - 1)) else 0.0
                    Q[j] = error_coordinate(Y[ys, i, j], Y[ys, i, iw + j - 1], lj, uj)
                if obs_on:
                    z = Y[ys, i, 0] if (j == 0 and obs_base == 0) else Q[j]
                    dhat[j] = observer_estimate(gains[i, j, G_KD], z, Y[ys, i, i_f + j])
                else:
                    dhat[j] = 0.0
                th = Y[ys, i, ith + j]
                if j == 0:
                    a = virtual_control_first(Q[0], th, gains[i, 0, G_R], psi, delta,
                                              dhat[0], gains[i, 0, G_C], psi_l, psi_u, psi_t,
                                              Fd, gains[i, 0, G_BL], gains[i, 0, G_BU],
                                              L1, U1, Td, placement)
                elif j < n - 1:
                    a = virtual_control(Q[j], th, gains[i, j, G_R], dhat[j], gains[i, j, G_C])
                else:
                    a = control_law(Q[j], th, gains[i, j, G_R], dhat[j], gains[i, j, G_C])
                if ctrl == C_PTFTC:
                    a += predefined_time_term(Q[j], ptg, t_p)
                alpha[j] = a
            v = alpha[n - 1] if ctrl != C_OPEN else 0.0  # open loop: v = 0 (plant checks)
            u_min = agent[i, A_UMIN]
            u_max = agent[i, A_UMAX]
            u = saturation(v, u_min, u_max)  # eq. (2)
            if ctrl == C_PTFTC:
                u = actuator_fault(u, agent[i, A_RHO], agent[i, A_UBAR])
            # auxiliary system, eq. (9)
            if aux_on:
                if aux_top == 0:
                    l_top, u_top = auxiliary_top(v, u)
                    dX[i, iLt] = 0.0
                    dX[i, iUt] = 0.0
                else:
                    l_top = Y[ys, i, iLt]
                    u_top = Y[ys, i, iUt]
                    dlt, dut = auxiliary_top(v, u)
                    dX[i, iLt] = dlt
                    dX[i, iUt] = dut
                for j in range(n):
                    l_next = Y[ys, i, iL + j + 1] if j < n - 1 else l_top
                    u_next = Y[ys, i, iU + j + 1] if j < n - 1 else u_top
                    dX[i, iL + j] = auxiliary_rate(Y[ys, i, iL + j], l_next, gains[i, j, G_BL])
                    dX[i, iU + j] = auxiliary_rate(Y[ys, i, iU + j], u_next, gains[i, j, G_BU])
            else:
                for j in range(n):
                    dX[i, iL + j] = 0.0
                    dX[i, iU + j] = 0.0
                dX[i, iLt] = 0.0
                dX[i, iUt] = 0.0
                if awbs_on:  # awbs: lambda of Chen-Ge-Ren (stppc.designs.awbs), Delta u = u - v
                    z_n = Y[ys, i, n - 1] - Y[ys, i, iw + n - 2]  # uncompensated x_n - w_{n,f}
                    dX[i, iU + n - 1] = compensator_rate(Y[ys, i, iU + n - 1], z_n, u - v,
                                                         c_lam, mu, lam_form)
            # DSC filters, eq. (22)
            tau = agent[i, A_TAU]
            beta = agent[i, A_BETA]
            wdot[0] = 0.0
            for j in range(1, n):
                wd = dsc_filter_rate(alpha[j - 1], Y[ys, i, iw + j - 1], tau, beta)
                wdot[j] = wd
                dX[i, iw + j - 1] = wd
            # adaptive laws (41), (57), (72)
            for j in range(n):
                dX[i, ith + j] = adaptive_rate(Q[j], Y[ys, i, ith + j], gains[i, j, G_GAMMA],
                                               gains[i, j, G_SIGMA], gains[i, j, G_R], aform)
        if math.isnan(margin):  # report the first agent that produced a NaN
            if not math.isnan(best):
                best = margin
                best_i = i
        elif not math.isnan(best) and margin < best:
            best = margin
            best_i = i
        # plant, eq. (1), and observer rates, eqs. (19)-(20)
        x1 = Y[ys, i, 0]
        g_u = agent[i, A_GU]
        for j in range(n):
            xj = Y[ys, i, j]
            k_sin = gains[i, j, G_KSIN]
            k_lin = gains[i, j, G_KLIN]
            k_cub = gains[i, j, G_KCUB]
            if k_sin != 0.0 or k_lin != 0.0 or k_cub != 0.0:
                h = nonlinearity(x1, xj, k_sin, k_lin, k_cub)
            else:  # h_j = 0 (e.g. the pendulum's first level): skip the sin
                h = 0.0
            if shared[1 + j] != 0:
                d = tt[NTT + j]
            else:
                d = disturbance(t, dist[i, j])
            if j < n - 1:
                drive = Y[ys, i, j + 1]
                dX[i, j] = drive + h + d
                d_true = h + d
            else:
                drive = u
                dX[i, j] = g_u * u + h + d
                d_true = h + d + (g_u - 1.0) * u
            if obs_on:
                if j == 0 and obs_base == 0:
                    df = observer_rate(gains[i, j, G_KD], drive, dhat[j], 0.0, 0.0, 0.0)
                else:
                    df = observer_rate(gains[i, j, G_KD], drive, dhat[j], wdot[j],
                                       dX[i, iL + j], dX[i, iU + j])
            else:
                df = 0.0
            dX[i, i_f + j] = df
            if want_obs:
                out[ns, i, NSC + B_X * n + j] = xj
                out[ns, i, NSC + B_DHAT * n + j] = dhat[j]
                out[ns, i, NSC + B_DTRUE * n + j] = d_true
                out[ns, i, NSC + B_L * n + j] = Y[ys, i, iL + j]
                out[ns, i, NSC + B_U * n + j] = Y[ys, i, iU + j]
                out[ns, i, NSC + B_THETA * n + j] = Y[ys, i, ith + j]
                out[ns, i, NSC + B_Q * n + j] = Q[j]
                out[ns, i, NSC + B_ALPHA * n + j] = alpha[j]
        if want_obs:
            out[ns, i, CH_Y] = y_i
            out[ns, i, CH_Y0] = y0
            out[ns, i, CH_ZETA] = zeta
            out[ns, i, CH_ETA] = eta
            out[ns, i, CH_LOWER] = -p_l
            out[ns, i, CH_UPPER] = p_u
            out[ns, i, CH_V] = v
            out[ns, i, CH_U] = u
            out[ns, i, CH_SAT] = 1.0 if (v > u_max or v < u_min) else 0.0
            out[ns, i, CH_F] = F
            out[ns, i, CH_T] = T
            out[ns, i, CH_S] = s
            out[ns, i, CH_MARGIN] = margin
        # RK4 stage update of this agent's row (see the docstring)
        if upd == 0:
            for r in range(S):
                k = dX[i, r]
                KS[i, r] = k
                Y[1, i, r] = Y[0, i, r] + h_upd * k
            yv[1 - yc, i] = Y[1, i, 0]
        elif upd == 1 or upd == 2:
            for r in range(S):
                k = dX[i, r]
                KS[i, r] = KS[i, r] + 2.0 * k
                Y[1, i, r] = Y[0, i, r] + h_upd * k
            yv[1 - yc, i] = Y[1, i, 0]
        elif upd == 3:
            for r in range(S):
                x = Y[0, i, r] + h_upd * (KS[i, r] + dX[i, r])
                Y[0, i, r] = x
                if bad < 0 and not math.isfinite(x):
                    bad = i
            yv[1 - yc, i] = Y[0, i, 0]
    return best, best_i, bad


@njit(**KERNEL_OPTIONS)
def closed_loop_rhs(t, X, dX, obs, want_obs, gains, agent, scen, flags, dist,
                    indptr, indices, weights, pins, scratch):
    """Right-hand side of the whole closed loop for one parameter set.

    Parameters
    ----------
    t : float
    X : ndarray (N, 6n+1)
        States of all agents (layout :func:`stppc.engine.layout.state_slices`).
    dX : ndarray (N, 6n+1)
        Output: time derivatives.
    obs : ndarray (N, C)
        Output (when ``want_obs``): observation channels (:func:`stppc.engine.layout.channel_names`).
    gains, agent, scen, flags, dist : ndarray
        Parameters of this set (see :mod:`stppc.engine.layout`).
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
    N, S = X.shape
    n = gains.shape[1]
    shared = np.empty(1 + n, dtype=np.int64)
    shared_terms(agent, dist, shared)
    tt = np.empty(NTT + n)
    time_terms(t, agent, scen, flags, dist, shared, tt)
    yv = np.empty((3, N))  # y of every agent (row 0; row 2: funnel's x_2, :func:`_rhs`)
    for i in range(N):
        yv[0, i] = X[i, 0]
    m, a, _ = _rhs(t, tt, shared, X.reshape((1, N, S)), 0, yv, 0, dX, dX, -1, 0.0,
                   obs.reshape((1,) + obs.shape), 0, want_obs, gains, agent, scen, flags, dist,
                   indptr, indices, weights, pins, scratch[0], scratch[1], scratch[2],
                   scratch[3], n)
    return m, a


@njit(**KERNEL_OPTIONS)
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
            X[i, TH_A * n + TH_B + j] = gains[i, j, G_TH0]
    dX = np.zeros((N, S))
    obs = np.zeros((N, n_channels(n)))
    scratch = np.zeros((4, n))
    for j in range(n):
        closed_loop_rhs(t0, X, dX, obs, True, gains, agent, scen, flags, dist,
                        indptr, indices, weights, pins, scratch)
        for i in range(N):
            z = X[i, 0] if (j == 0 and flags[F_OBSBASE] == 0) else obs[i, NSC + B_Q * n + j]
            X[i, FO_A * n + FO_B + j] = gains[i, j, G_KD] * z
        if j < n - 1:
            closed_loop_rhs(t0, X, dX, obs, True, gains, agent, scen, flags, dist,
                            indptr, indices, weights, pins, scratch)
            for i in range(N):
                X[i, W_A * n + W_B + j] = obs[i, NSC + B_ALPHA * n + j]
    return X


@njit(**KERNEL_OPTIONS)
def _stop(status, m, a, t):
    """Record a barrier crossing (non-finite margin: divergence) at time t."""
    status[ST_CODE] = 1.0 if math.isfinite(m) else 2.0
    status[ST_TIME] = t
    status[ST_AGENT] = a


@njit(inline='always', **KERNEL_OPTIONS)
def rk4_integrate(X, t0, dt, n_steps, stride, k0, k1, gains, agent, scen, flags, dist,
                  indptr, indices, weights, pins, out, status, n):
    """Fixed-step classical RK4 of one parameter set, sampling every ``stride`` steps into
    ``out`` (n_samples, N, C). Stops at a barrier crossing (any stage; status 1 ``singular``)
    or a non-finite state (status 2 ``diverged``), keeping the samples before it. ``n`` is
    the system order (``gains.shape[1]``); it is inlined into the kernels of
    :func:`rk4_chunk_kernels`, which make it a compile-time constant.

    Does the steps ``k0 <= k < min(k1, n_steps + 1)`` of the run (step ``n_steps`` only takes
    the last sample) from ``X`` (N, S), the state at t_{k0}, and leaves the state at the end
    in ``X``; ``k0 = 0`` starts the run (status reset), a later ``k0`` continues it from
    ``status`` (the sample count). Chunks are bit-identical to one call over all steps: every time is ``t0 + k dt`` from the step index, and the
    time-only terms of t_{k0} that a chunk's first stage evaluates anew are those the
    previous chunk's last stage 4 evaluated at the same t (a function of t alone).

    The four stages share one inlined call of the right-hand side, which also does each
    agent's stage update (:func:`_rhs`); samples are written straight into ``out`` at the first
    stage of every ``stride``-th step."""
    N, S = X.shape
    Y = np.empty((2, N, S))  # Y[0]: the state X, Y[1]: the stage state
    Y[0] = X
    K = np.empty((N, S))
    KS = np.empty((N, S))
    Q = np.zeros(n)
    alpha = np.zeros(n)
    dhat = np.zeros(n)
    wdot = np.zeros(n)
    yv = np.empty((3, N))  # y of the stage input (yv[yc]) and of the next one; 2: funnel's x_2
    for i in range(N):
        yv[0, i] = X[i, 0]
    yc = 0
    shared = np.empty(1 + n, dtype=np.int64)
    shared_terms(agent, dist, shared)
    tt = np.empty(NTT + n)
    if k0 == 0:
        status[ST_CODE] = 0.0
        status[ST_TIME] = np.nan
        status[ST_AGENT] = -1.0
        ns = 0
    else:
        ns = int(status[ST_NSAMP])
    h2 = 0.5 * dt
    c = dt / 6.0
    stop = False
    for step in range(k0, min(k1, n_steps + 1)):
        t = t0 + step * dt
        want = (step % stride) == 0
        last = step == n_steps
        for stage in range(4):
            if stage == 0:
                ts = t
                h_upd = h2
            elif stage == 1:
                ts = t + h2
            elif stage == 2:
                h_upd = dt
            else:
                ts = t0 + (step + 1) * dt  # t_{k+1}, the next step's t to the last bit
                h_upd = c
            # stages 2 and 3 share t_k + dt/2; stage 4's t_{k+1} terms serve the next stage 1
            # (a chunk's first stage 1 evaluates them at its t_{k0})
            if stage == 1 or stage == 3 or (stage == 0 and step == k0):
                time_terms(ts, agent, scen, flags, dist, shared, tt)
            m, a, bad = _rhs(ts, tt, shared, Y, 0 if stage == 0 else 1, yv, yc, K, KS,
                             -1 if last else stage, h_upd, out, ns, want and stage == 0,
                             gains, agent, scen, flags, dist, indptr, indices, weights, pins,
                             Q, alpha, dhat, wdot, n)
            yc = 1 - yc
            if not (m > 0.0):
                _stop(status, m, a, ts)
                stop = True
                break
            if stage == 0:
                if want:
                    ns += 1
                if last:
                    stop = True
                    break
        if stop:
            break
        if bad >= 0:
            status[ST_CODE] = 2.0
            status[ST_TIME] = t0 + (step + 1) * dt
            status[ST_AGENT] = bad
            break
    status[ST_NSAMP] = ns
    X[:] = Y[0]


@functools.cache
def rk4_kernels(n: int):
    """The batched RK4 kernels for system order ``n``, one call over all steps.

    Thin wrappers of :func:`rk4_chunk_kernels` (one chunk, the whole run), so that one
    compiled kernel serves the runs with and without a progress bar.

    Parameters
    ----------
    n : int
        System order (``gains.shape[1]``).

    Returns
    -------
    rk4_batch, rk4_batch_serial : callables
        ``f(t0, dt, n_steps, stride, gains, agent, scen, flags, dist, indptr, indices,
        weights, pins, out, status)``: parameter set b uses ``gains[b]``, ``agent[b]``, ...
        and writes ``out[b]`` and ``status[b]``; ``rk4_batch`` runs the batch in parallel
        (numba prange), ``rk4_batch_serial`` on one thread (the reference for the parallel
        speed-up).
    """
    S = n_states(int(n))

    def whole(kern):
        def run(t0, dt, n_steps, stride, gains, agent, scen, flags, dist, indptr, indices,
                weights, pins, out, status):
            X = np.empty((gains.shape[0], gains.shape[1], S))
            kern(t0, dt, n_steps, stride, 0, n_steps + 1, gains, agent, scen, flags, dist,
                 indptr, indices, weights, pins, out, status, X)
        return run

    par, ser = rk4_chunk_kernels(n)
    return whole(par), whole(ser)


@functools.cache
def rk4_chunk_kernels(n: int):
    """The batched RK4 kernels compiled for system order ``n``; they integrate the steps
    ``[k0, k1)`` of a run, so that a caller can advance it in chunks (and report progress
    between them) or in one call ``[0, n_steps + 1)``. Chunks called in order give results
    bit-identical to one call (every time is ``t0 + k dt`` from the step index; see
    :func:`rk4_integrate`; tested).

    The order is a constant of the compiled code (a closure variable, which numba's cache keys
    on), so the loops over the levels j = 1..n of :func:`_rhs` unroll and its small work
    arrays stay in registers; this halves the cost of a paper run against the same kernel with
    a run-time order (37.2 -> 16.8 ms measured in one process, identical output). Each order
    compiles once and is cached on disk.

    Parameters
    ----------
    n : int
        System order (``gains.shape[1]``).

    Returns
    -------
    rk4_chunk, rk4_chunk_serial : numba dispatchers
        ``f(t0, dt, n_steps, stride, k0, k1, gains, agent, scen, flags, dist, indptr,
        indices, weights, pins, out, status, X)``: steps ``k0 <= k < k1`` of every member
        (parameter set b uses ``gains[b]``, ... and writes ``out[b]``, ``status[b]``);
        ``X`` (B, N, 6n+1) carries the states from one chunk to the next (set from the
        initial state when ``k0 == 0``), ``status`` the outcome and sample count. A member
        stopped in an earlier chunk is skipped. ``rk4_chunk`` runs the batch in parallel
        (numba prange), ``rk4_chunk_serial`` on one thread.
    """
    order = int(n)
    with order_cache_dir(order):
        return _rk4_chunk_kernels(order)


@contextlib.contextmanager
def order_cache_dir(n: int):
    """Context in which the numba dispatchers created are cached under ``<cache>/order<n>``.

    numba files the compiled versions of one function in one index (by source file, name and
    line) and names a new version's data file by the next free number it sees in that index.
    Two processes compiling two orders' kernels at the same time (a sweep over plants, or
    :func:`stppc.engine.simulate.precompile_orders`) would both see an empty index, both write
    ``...1.nbc``, and leave an index that points one order at the other order's machine code.
    One directory per order gives each order its own index, so that cannot happen; processes
    compiling the same order store the same version under the same name. Without a cache
    directory (numba's default, beside the sources) nothing changes."""
    base = numba.config.CACHE_DIR
    if base:
        numba.config.CACHE_DIR = str(Path(base) / f"order{int(n)}")
    try:
        yield
    finally:
        numba.config.CACHE_DIR = base


def _rk4_chunk_kernels(order: int):
    @njit(parallel=True, **KERNEL_OPTIONS)
    def rk4_chunk(t0, dt, n_steps, stride, k0, k1, gains, agent, scen, flags, dist,
                  indptr, indices, weights, pins, out, status, X):
        for b in prange(gains.shape[0]):
            _run_member(b, t0, dt, n_steps, stride, k0, k1, gains, agent, scen, flags,
                        dist, indptr, indices, weights, pins, out, status, X, order)

    @njit(**KERNEL_OPTIONS)
    def rk4_chunk_serial(t0, dt, n_steps, stride, k0, k1, gains, agent, scen, flags, dist,
                         indptr, indices, weights, pins, out, status, X):
        for b in range(gains.shape[0]):
            _run_member(b, t0, dt, n_steps, stride, k0, k1, gains, agent, scen, flags,
                        dist, indptr, indices, weights, pins, out, status, X, order)

    return rk4_chunk, rk4_chunk_serial


@njit(inline='always', **KERNEL_OPTIONS)
def _run_member(b, t0, dt, n_steps, stride, k0, k1, gains, agent, scen, flags, dist,
                indptr, indices, weights, pins, out, status, X, n):
    """Steps [k0, k1) of batch member b, from its initial state when k0 = 0 (inlined into
    :func:`rk4_chunk_kernels`)."""
    if k0 == 0:
        X[b] = initial_state(gains[b], agent[b], scen[b], flags[b], dist[b],
                             indptr[b], indices[b], weights[b], pins[b], t0)
    if k0 == 0 or status[b, ST_CODE] == 0.0:  # else stopped in an earlier chunk
        rk4_integrate(X[b], t0, dt, n_steps, stride, k0, k1, gains[b], agent[b], scen[b],
                      flags[b], dist[b], indptr[b], indices[b], weights[b], pins[b], out[b],
                      status[b], n)


@njit(**KERNEL_OPTIONS)
def rhs_flat(t, y, N, gains, agent, scen, flags, dist, indptr, indices, weights, pins):
    """Flat-vector wrapper of :func:`closed_loop_rhs` for ``solve_ivp``; returns (dy, margin)."""
    n = gains.shape[1]
    S = n_states(n)
    X = y.reshape((N, S))
    dX = np.empty((N, S))
    obs = np.empty((1, 1))
    scratch = np.zeros((4, n))
    m, _ = closed_loop_rhs(t, X, dX, obs, False, gains, agent, scen, flags, dist,
                           indptr, indices, weights, pins, scratch)
    return dX.ravel(), m


@njit(**KERNEL_OPTIONS)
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
