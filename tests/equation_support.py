"""Independent reference of the STPPC closed loop for the equation tests.

Everything here is written from the paper (Chang, Bai, Wen, Wei, Electronics 2025) and the
readings of ``reports/reconstruction.md``; nothing is imported from the stppc equation modules
(controller, observer, auxiliary, baseline, leader, performance, plant). The barrier function
and its partials come from sympy. The compiled engine (``stppc.engine.kernel``) is only called through
:func:`engine_eval`, to compare its right-hand side and observation channels with
:func:`reference` at random states.

Readings used (reconstruction.md ids):

* eq. (3): ``zeta_i = sum_j a_ij (y_i - y_j) + b_i (y_i - y_0)``, ``Delta_i = sum_j a_ij + b_i``;
* eq. (4): ``T = sin^2(pi t / (2 T_a))`` for t < T_a, 1 after (``shift=false``: T = 1);
* eq. (5) (R3): paper / normalized / exponential forms of F;
* eqs. (6)-(8): ``eta = T zeta``, ``P_l = F + L_1``, ``P_u = F + U_1``, barrier s;
* eq. (9) (R5): ``L_j' = -b_{j,l} L_j + L_{j+1}``, top ``(3/2 +- 1/2 sign(v - u)) |v - u|``,
  algebraic (default) or integrated;
* eq. (18)-(20) (R7, R8): ``D_hat = k_d z - f``, ``f' = k_d (drive + D_hat - w' + L' - U')``,
  ``z_1 = x_1`` (state base) or ``Q_1`` (barrier base);
* eq. (21): ``Q_1 = s``, ``Q_j = x_j - w_{j,f} + L_j - U_j``;
* eq. (22) (R6): ``tau beta w' = alpha - w``;
* eqs. (40), (56), (71) (R9, R11), adaptive laws (41), (57), (72) (R10);
* eq. (2): ``u = clip(v, u_min, u_max)``;
* plant eq. (1) with the Section 4 pendulum ``J W' = u - m g l sin w - tau_f W`` (R12);
* the ref. [30] stand-in (``controller.name=ptftc``, reconstruction.md "The baseline stand-in").
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import sympy as sp

from stppc.config.schema import StppcConfig

# --------------------------------------------------------------------------- barrier (sympy)
_z, _T, _pl, _pu = sp.symbols("zeta T P_l P_u", real=True)
S_EXPR = _pl * _pu * _z / ((_pl + _T * _z) * (_pu - _T * _z))  # eq. (7) with eta = T zeta
_ARGS = (_z, _T, _pl, _pu)
barrier_s = sp.lambdify(_ARGS, S_EXPR, "numpy")
#: psi, psi_l, psi_u, psi_T (printed after eq. 27): ds/dzeta, ds/dP_l, ds/dP_u, ds/dT.
barrier_psi = sp.lambdify(_ARGS, [sp.diff(S_EXPR, v) for v in (_z, _pl, _pu, _T)], "numpy")

PAPER_DISTURBANCE = [
    {"agent": "all", "j": 1, "kind": "sine", "amplitude": 0.1, "omega": 1.0, "phase": 0.0},
    {"agent": "all", "j": 2, "kind": "sine", "amplitude": 0.5, "omega": 2.0, "phase": 0.0},
]


def paper_cfg() -> dict:
    """The paper scenario as a plain dict (schema defaults, which are the conf/ defaults, plus
    the paper's disturbance of conf/disturbance/paper.yaml)."""
    cfg = dataclasses.asdict(StppcConfig())
    cfg["disturbance"]["components"] = copy.deepcopy(PAPER_DISTURBANCE)
    return cfg


def variant(name: str) -> dict:
    """A configuration exercising one reading or option (see module docstring)."""
    cfg = paper_cfg()
    ctl = cfg["controller"]
    # gains that differ between levels and from 1 so that a dropped r^2, a swapped b_l/b_u or
    # a mixed-up level index changes the numbers
    generic = {"r": [0.8, 1.3], "b_l": [0.45, 0.7], "b_u": [0.35, 0.6],
               "gamma": [13.0, 17.0], "sigma": [13.0, 24.0], "k_d": [30.0, 50.0]}
    if name == "paper":
        return cfg
    ctl.update(generic)
    cfg["topology"].update(edges=[[2, 1, 0.7], [3, 2, 1.3], [3, 1, 0.4]], pins=[1.5, 0.0, 0.8])
    if name == "generic":
        pass
    elif name == "multiplied":
        ctl["theta_placement"] = "multiplied"
    elif name == "sigma_inside":
        ctl["adaptive_form"] = "sigma_inside"
    elif name == "barrier_base":
        ctl["observer_base"] = "barrier"
    elif name == "integrated":
        ctl["aux_top"] = "integrated"
    elif name == "aux_off":
        ctl["aux"] = False
    elif name == "observer_off":
        ctl["observer"] = False
    elif name == "shift_off":
        ctl["shift"] = False
    elif name == "beta_half":
        ctl["beta"] = 0.5
    elif name in ("normalized", "exponential"):
        ctl["F_form"] = name
    elif name == "inertia2":
        cfg["plant"]["inertia"] = 2.0
        cfg["plant"]["length"] = 0.8
        cfg["plant"]["mass"] = 1.3
    elif name == "chain3":
        cfg["plant"] = {"kind": "chain", "order": 3, "k_sin": [0.0, 0.5, -1.0],
                        "k_lin": [0.0, -0.2, -1.0], "k_cub": [0.0, 0.0, -0.1],
                        "input_gain": 1.0}  # conf/plant/chain3.yaml
        ctl.update(c=[3.0, 4.0, 5.0], gamma=[1.1, 1.2, 1.3], sigma=[0.5, 0.6, 0.7],
                   r=[0.9, 1.1, 1.3], k_d=[10.0, 20.0, 30.0], b_l=[0.5, 0.6, 0.7],
                   b_u=[0.4, 0.3, 0.2], theta0=[0.0, 0.0, 0.0])
        cfg["disturbance"]["components"].append(
            {"agent": 2, "j": 3, "kind": "sine", "amplitude": 0.3, "omega": 1.7, "phase": 0.2})
        cfg["scenario"]["initial_states"] = [[0.5, 0.1, 0.0], [0.4, 0.0, 0.1], [0.6, 0.2, 0.0]]
        cfg["saturation"].update(u_min=-4.0, u_max=3.0)
    elif name == "ptftc":
        ctl.update(name="ptftc", observer=False, aux=False, shift=False, T_p=2.5, g_pt=0.4,
                   kappa=2.5, fault_rho=0.8, fault_bias=0.3)
    else:
        raise KeyError(name)
    return cfg


# --------------------------------------------------------------------------- reference RHS
def _per(ctl, key, N):
    v = np.asarray(ctl[key], dtype=float)
    return np.tile(v, (N, 1)) if v.ndim == 1 else v


def leader_y0(t, lead):
    """Section 4 leader ``y_0 = A sin(omega t + phase) + offset`` and its derivative."""
    a, om, ph, off = lead["amplitude"], lead["omega"], lead["phase"], lead["offset"]
    return a * math.sin(om * t + ph) + off, a * om * math.cos(om * t + ph)


def shift_T(t, t_a, on=True):
    """Eq. (4) and its derivative."""
    if not on or t >= t_a:
        return 1.0, 0.0
    a = math.pi * t / (2.0 * t_a)
    return math.sin(a) ** 2, 2.0 * math.sin(a) * math.cos(a) * math.pi / (2.0 * t_a)


def bound_F(t, ctl):
    """F(t), F'(t): eq. (5) (STPPC, form by ``F_form``) or the stand-in's prescribed-time
    bound ``(F_0 - F_inf)(1 - t/T_p)^kappa + F_inf``."""
    f0, finf = ctl["F_0"], ctl["F_inf"]
    if ctl["name"] == "ptftc":
        tp, k = ctl["T_p"], ctl["kappa"]
        if t >= tp:
            return finf, 0.0
        return ((f0 - finf) * (1 - t / tp) ** k + finf,
                -(f0 - finf) * k * (1 - t / tp) ** (k - 1) / tp)
    form, tb = ctl["F_form"], ctl["T_b"]
    if form == "exponential":
        a = ctl["a_F"]
        return (f0 - finf) * math.exp(-a * t) + finf, -a * (f0 - finf) * math.exp(-a * t)
    if t >= tb:
        return finf, 0.0
    e = math.exp(1.0 - tb / (tb - t))
    de = e * (-tb / (tb - t) ** 2)
    if form == "paper":
        g, dg = f0 - t / tb, -1.0 / tb
    else:
        g, dg = (f0 - finf) * (1.0 - t / tb), -(f0 - finf) / tb
    return g * e + finf, dg * e + g * de


def plant_terms(cfg, t, x, u):
    """h_{i,j}, d_{i,j}(t) and the input gain of eq. (1) / the Section 4 pendulum."""
    plant = cfg["plant"]
    N, n = x.shape
    h = np.zeros((N, n))
    if plant["kind"] == "pendulum":
        m, g, l_, J, tf = (plant[k] for k in ("mass", "gravity", "length", "inertia", "friction"))
        h[:, 1] = -(m * g * l_ / J) * np.sin(x[:, 0]) - (tf / J) * x[:, 1]
        gu = 1.0 / J
    else:
        for j in range(n):
            h[:, j] = (plant["k_sin"][j] * np.sin(x[:, 0]) + plant["k_lin"][j] * x[:, j]
                       + plant["k_cub"][j] * x[:, j] ** 3)
        gu = plant["input_gain"]
    d = np.zeros((N, n))
    for comp in cfg["disturbance"]["components"]:
        agents = range(N) if comp.get("agent", "all") == "all" else [comp["agent"] - 1]
        j = comp.get("j", 1) - 1
        t_on, t_off = comp.get("t_on", 0.0), comp.get("t_off", math.inf)
        kind, amp = comp.get("kind", "sine"), comp.get("amplitude", 0.0)
        if kind == "sine":
            val = amp * math.sin(comp.get("omega", 0.0) * t + comp.get("phase", 0.0)) \
                if t_on <= t < t_off else 0.0
        elif kind == "step":
            val = amp if t >= t_on else 0.0
        else:
            val = amp if t_on <= t < t_off else 0.0
        for i in agents:
            d[i, j] += val
    return h, d, gu


def sig(x, a):
    """``sig^a(x) = |x|^a sign(x)``."""
    return np.sign(x) * np.abs(x) ** a


def reference(cfg: dict, t: float, X: np.ndarray) -> dict:
    """Right-hand side and observation quantities of the closed loop at (t, X), from the paper.

    Returns a dict with ``dX`` (N, 6n+1) and the named quantities (arrays over agents, or
    (N, n) per level)."""
    plant, ctl, topo = cfg["plant"], cfg["controller"], cfg["topology"]
    n = plant["order"]
    N = topo["n_agents"]
    A = np.zeros((N, N))
    for rcv, snd, wt in topo["edges"]:
        A[rcv - 1, snd - 1] += wt
    b = np.asarray(topo["pins"], dtype=float)
    c, gam, sgm, r, kd, bl, bu = (_per(ctl, k, N) for k in
                                  ("c", "gamma", "sigma", "r", "k_d", "b_l", "b_u"))
    tau, beta = ctl["tau"], ctl["beta"]
    ptftc = ctl["name"] == "ptftc"
    aux, obs = ctl["aux"], ctl["observer"]

    x = X[:, :n]
    w = X[:, n:2 * n - 1]
    f = X[:, 2 * n - 1:3 * n - 1]
    th = X[:, 3 * n - 1:4 * n - 1]
    L = X[:, 4 * n - 1:5 * n - 1] if aux else np.zeros((N, n))
    U = X[:, 5 * n - 1:6 * n - 1] if aux else np.zeros((N, n))
    Ltop, Utop = X[:, 6 * n - 1], X[:, 6 * n]

    y0, y0d = leader_y0(t, cfg["leader"])
    y = x[:, 0]
    zeta = A.sum(axis=1) * y - A @ y + b * (y - y0)  # eq. (3)
    delta = A.sum(axis=1) + b
    T, Td = shift_T(t, ctl["T_a"], ctl["shift"])
    F, Fd = bound_F(t, ctl)
    Pl, Pu = F + L[:, 0], F + U[:, 0]  # eq. (8)
    s = barrier_s(zeta, T, Pl, Pu)
    psi, psi_l, psi_u, psi_t = (np.asarray(p, dtype=float) * np.ones(N)
                                for p in barrier_psi(zeta, T, Pl, Pu))

    Q = np.empty((N, n))
    Q[:, 0] = s
    Q[:, 1:] = x[:, 1:] - w + L[:, 1:] - U[:, 1:]  # eq. (21)
    z = Q.copy()
    if ctl["observer_base"] == "state":
        z[:, 0] = x[:, 0]
    dhat = kd * z - f if obs else np.zeros((N, n))  # eq. (18)

    alpha = np.empty((N, n))
    pd = psi * delta
    if ctl["theta_placement"] == "divided":
        th1 = Q[:, 0] * th[:, 0] / (2 * r[:, 0] ** 2 * pd)
    else:
        th1 = pd * Q[:, 0] * th[:, 0] / (2 * r[:, 0] ** 2)
    alpha[:, 0] = (-th1 - dhat[:, 0] - c[:, 0] * Q[:, 0]
                   - psi_l / pd * (Fd - bl[:, 0] * L[:, 0])
                   - psi_u / pd * (Fd - bu[:, 0] * U[:, 0])
                   - psi_t / pd * Td - 1.5 * Q[:, 0])  # eq. (40)
    for j in range(1, n - 1):  # eq. (56)
        alpha[:, j] = (-Q[:, j] * th[:, j] / (2 * r[:, j] ** 2) - dhat[:, j] - c[:, j] * Q[:, j]
                       - 1.5 * Q[:, j])
    alpha[:, n - 1] = (-Q[:, -1] * th[:, -1] / (2 * r[:, -1] ** 2) - dhat[:, -1]
                       - c[:, -1] * Q[:, -1] - 0.5 * Q[:, -1])  # eq. (71)
    if ptftc:
        g, tp = ctl["g_pt"], ctl["T_p"]
        alpha += -(math.pi / (g * tp)) * (sig(Q, 1 - g) + sig(Q, 1 + g))
    v = alpha[:, n - 1].copy()
    sat = cfg["saturation"]
    u = np.clip(v, np.broadcast_to(sat["u_min"], (N,)), np.broadcast_to(sat["u_max"], (N,)))
    if ptftc:
        u = ctl["fault_rho"] * u + ctl["fault_bias"]

    e = v - u
    top_l = (1.5 + 0.5 * np.sign(e)) * np.abs(e)  # eq. (9)
    top_u = (1.5 - 0.5 * np.sign(e)) * np.abs(e)
    dL = np.zeros((N, n))
    dU = np.zeros((N, n))
    dLt = np.zeros(N)
    dUt = np.zeros(N)
    if aux:
        if ctl["aux_top"] == "algebraic":
            Lnext, Unext = top_l, top_u
        else:
            Lnext, Unext = Ltop, Utop
            dLt, dUt = top_l, top_u
        for j in range(n):
            ln = L[:, j + 1] if j < n - 1 else Lnext
            un = U[:, j + 1] if j < n - 1 else Unext
            dL[:, j] = -bl[:, j] * L[:, j] + ln
            dU[:, j] = -bu[:, j] * U[:, j] + un

    wdot = (alpha[:, :n - 1] - w) / (tau * beta)  # eq. (22)
    if ctl["adaptive_form"] == "sigma_outside":  # eqs. (41), (57), (72)
        dth = gam * Q ** 2 / (2 * r ** 2) - sgm * th
    else:
        dth = gam * (Q ** 2 / (2 * r ** 2) - sgm * th)

    h, d, gu = plant_terms(cfg, t, x, u)
    dx = np.empty((N, n))
    dx[:, :n - 1] = x[:, 1:] + h[:, :n - 1] + d[:, :n - 1]
    dx[:, n - 1] = gu * u + h[:, n - 1] + d[:, n - 1]
    d_true = h + d
    d_true[:, n - 1] += (gu - 1.0) * u

    drive = np.concatenate([x[:, 1:], u[:, None]], axis=1)
    wd_full = np.concatenate([np.zeros((N, 1)), wdot], axis=1)
    df = kd * (drive + dhat - wd_full + dL - dU)  # eqs. (19)-(20)
    if ctl["observer_base"] == "state":
        df[:, 0] = kd[:, 0] * (drive[:, 0] + dhat[:, 0])
    if not obs:
        df[:] = 0.0

    dX = np.concatenate([dx, wdot, df, dth, dL, dU, dLt[:, None], dUt[:, None]], axis=1)
    return {"dX": dX, "zeta": zeta, "delta": delta, "eta": T * zeta, "T": T, "Td": Td,
            "F": F, "Fd": Fd, "Pl": Pl, "Pu": Pu, "s": s, "psi": psi, "psi_l": psi_l,
            "psi_u": psi_u, "psi_t": psi_t, "Q": Q, "dhat": dhat, "alpha": alpha, "v": v,
            "u": u, "h": h, "d": d, "d_true": d_true, "y0": y0, "y0d": y0d, "dx": dx,
            "wdot": wdot, "dL": dL, "dU": dU, "dLt": dLt, "dUt": dUt, "df": df, "dth": dth,
            "A": A, "b": b, "margin": np.minimum(Pl + T * zeta, Pu - T * zeta)}


def random_state(cfg: dict, rng: np.random.Generator, t: float) -> np.ndarray:
    """A random state (N, 6n+1) strictly inside the barrier at time t."""
    n = cfg["plant"]["order"]
    N = cfg["topology"]["n_agents"]
    y0, _ = leader_y0(t, cfg["leader"])
    for k in range(1000):
        x = rng.uniform(-1.0, 1.0, (N, n))
        x[:, 0] = y0 + rng.uniform(-1.0, 1.0, N) * 0.7 ** (k // 10)  # shrink until inside
        w = rng.uniform(-3.0, 3.0, (N, n - 1))
        f = rng.uniform(-3.0, 3.0, (N, n))
        th = rng.uniform(0.0, 3.0, (N, n))
        L = rng.uniform(0.0, 2.0, (N, n))
        U = rng.uniform(0.0, 2.0, (N, n))
        tops = rng.uniform(0.0, 3.0, (N, 2))
        X = np.concatenate([x, w, f, th, L, U, tops], axis=1)
        ref = reference(cfg, t, X)
        if np.all(ref["margin"] > 0.2 * np.minimum(ref["Pl"], ref["Pu"])):
            return X
    raise RuntimeError("no state inside the barrier found")


def engine_eval(cfg: dict, t: float, X: np.ndarray):
    """The compiled engine at (t, X): (observation channels by name, dX)."""
    from stppc.config.scenario import build_problem
    from stppc.engine.kernel import observe_flat, rhs_flat
    from stppc.engine.layout import channel_names

    p = build_problem(cfg)
    N, S = X.shape
    obs = observe_flat(t, X.ravel().copy(), N, *p.args(0))
    dy, _ = rhs_flat(t, X.ravel().copy(), N, *p.args(0))
    names = channel_names(cfg["plant"]["order"])
    chan = {name: obs[:, k] for k, name in enumerate(names)}
    return chan, dy.reshape(N, S)


def block(chan: dict, name: str, n: int) -> np.ndarray:
    """Per-level channel block (N, n), e.g. ``block(chan, "Q", n)``."""
    return np.stack([chan[f"{name}_{j + 1}"] for j in range(n)], axis=1)


def flow_derivative(cfg: dict, t: float, X: np.ndarray, name: str, h: float = 1e-6):
    """d/dt of an engine observation channel along the engine's own flow, by a central
    difference ``(o(t + h, X + h X') - o(t - h, X - h X')) / (2 h)``."""
    _, dX = engine_eval(cfg, t, X)
    cp, _ = engine_eval(cfg, t + h, X + h * dX)
    cm, _ = engine_eval(cfg, t - h, X - h * dX)
    return (cp[name] - cm[name]) / (2 * h)


VARIANTS = ("paper", "generic", "multiplied", "sigma_inside", "barrier_base", "integrated",
            "aux_off", "observer_off", "shift_off", "beta_half", "normalized", "exponential",
            "inertia2", "chain3", "ptftc")
#: Times: inside the shift (T' != 0), inside T_b (F' != 0), after T_b (F' = 0).
TIMES = (0.13, 0.41, 1.7, 3.6)


# --------------------------------------------------------------------------- module functions
def module_values(cfg: dict, t: float, X: np.ndarray) -> dict:
    """The engine's quantities at (t, X) recomputed by calling the stppc part modules'
    functions directly (controller, observer, auxiliary, baseline, leader, performance), wired
    as reconstruction.md describes.

    Comparing the engine against this catches an engine that does not run the current module
    code: numba's on-disk cache of the engine's kernels is keyed on engine.py alone, so after
    an edit of e.g. controller.py a warm cache (``NUMBA_CACHE_DIR``) keeps running the old
    inlined equations while the module functions themselves recompile."""
    from stppc.designs import baseline
    from stppc.model import auxiliary, controller, leader, observer, performance
    from stppc.model.auxiliary import AUX_TOP_READINGS
    from stppc.model.controller import ADAPTIVE_FORMS, THETA_PLACEMENTS
    from stppc.model.performance import F_FORMS

    plant, ctl, topo, lead = cfg["plant"], cfg["controller"], cfg["topology"], cfg["leader"]
    n = plant["order"]
    N = topo["n_agents"]
    A = np.zeros((N, N))
    for rcv, snd, wt in topo["edges"]:
        A[rcv - 1, snd - 1] += wt
    b = np.asarray(topo["pins"], dtype=float)
    c, gam, sgm, r, kd, bl, bu = (_per(ctl, k, N) for k in
                                  ("c", "gamma", "sigma", "r", "k_d", "b_l", "b_u"))
    ptftc = ctl["name"] == "ptftc"
    aux, obs = ctl["aux"], ctl["observer"]
    placement = THETA_PLACEMENTS[ctl["theta_placement"]]
    aform = ADAPTIVE_FORMS[ctl["adaptive_form"]]
    top_reading = AUX_TOP_READINGS[ctl["aux_top"]]
    sat = cfg["saturation"]
    u_min = np.broadcast_to(np.asarray(sat["u_min"], dtype=float), (N,))
    u_max = np.broadcast_to(np.asarray(sat["u_max"], dtype=float), (N,))

    y0 = leader.leader_derivative(t, lead["amplitude"], lead["omega"], lead["phase"],
                                  lead["offset"], 0)
    T, Td = performance.shift_function(t, ctl["T_a"]) if ctl["shift"] else (1.0, 0.0)
    if ptftc:
        F, Fd = baseline.prescribed_time_bound(t, ctl["F_0"], ctl["F_inf"], ctl["T_p"],
                                               ctl["kappa"])
    else:
        F, Fd = performance.performance_bound(t, ctl["F_0"], ctl["F_inf"], ctl["T_b"],
                                              F_FORMS[ctl["F_form"]], ctl["a_F"])
    y = X[:, 0]
    out = {k: np.zeros((N, n)) for k in ("Q", "dhat", "alpha", "dth", "dL", "dU", "df")}
    out.update(v=np.zeros(N), u=np.zeros(N), wdot=np.zeros((N, n - 1)), dLt=np.zeros(N),
               dUt=np.zeros(N), y0=y0, F=F)
    iw, i_f, ith, iL, iU = n, 2 * n - 1, 3 * n - 1, 4 * n - 1, 5 * n - 1
    for i in range(N):
        zeta = sum(A[i, j] * (y[i] - y[j]) for j in range(N)) + b[i] * (y[i] - y0)
        delta = A[i].sum() + b[i]
        L = X[i, iL:iL + n] if aux else np.zeros(n)
        U = X[i, iU:iU + n] if aux else np.zeros(n)
        pl, pu = F + L[0], F + U[0]
        psi, psi_l, psi_u, psi_t = performance.barrier_partials(zeta, T, pl, pu)
        Q = out["Q"][i]
        Q[0] = performance.barrier_transform(zeta, T, pl, pu)
        for j in range(1, n):
            Q[j] = controller.error_coordinate(X[i, j], X[i, iw + j - 1], L[j], U[j])
        for j in range(n):
            z = X[i, 0] if (j == 0 and ctl["observer_base"] == "state") else Q[j]
            out["dhat"][i, j] = observer.observer_estimate(kd[i, j], z, X[i, i_f + j]) if obs \
                else 0.0
        dh, th = out["dhat"][i], X[i, ith:ith + n]
        for j in range(n):
            if j == 0:
                a = controller.virtual_control_first(Q[0], th[0], r[i, 0], psi, delta, dh[0],
                                                     c[i, 0], psi_l, psi_u, psi_t, Fd,
                                                     bl[i, 0], bu[i, 0], L[0], U[0], Td,
                                                     placement)
            elif j < n - 1:
                a = controller.virtual_control(Q[j], th[j], r[i, j], dh[j], c[i, j])
            else:
                a = controller.control_law(Q[j], th[j], r[i, j], dh[j], c[i, j])
            if ptftc:
                a += baseline.predefined_time_term(Q[j], ctl["g_pt"], ctl["T_p"])
            out["alpha"][i, j] = a
            out["dth"][i, j] = controller.adaptive_rate(Q[j], th[j], gam[i, j], sgm[i, j],
                                                        r[i, j], aform)
        v = out["alpha"][i, n - 1]
        u = controller.saturation(v, u_min[i], u_max[i])
        if ptftc:
            u = baseline.actuator_fault(u, ctl["fault_rho"], ctl["fault_bias"])
        out["v"][i], out["u"][i] = v, u
        if aux:
            lt, ut = auxiliary.auxiliary_top(v, u)
            if top_reading == 1:
                out["dLt"][i], out["dUt"][i] = lt, ut
                lt, ut = X[i, 6 * n - 1], X[i, 6 * n]
            for j in range(n):
                out["dL"][i, j] = auxiliary.auxiliary_rate(L[j], L[j + 1] if j < n - 1 else lt,
                                                           bl[i, j])
                out["dU"][i, j] = auxiliary.auxiliary_rate(U[j], U[j + 1] if j < n - 1 else ut,
                                                           bu[i, j])
        wd = [0.0]
        for j in range(1, n):
            wd.append(controller.dsc_filter_rate(out["alpha"][i, j - 1], X[i, iw + j - 1],
                                                 ctl["tau"], ctl["beta"]))
            out["wdot"][i, j - 1] = wd[j]
        for j in range(n):
            if not obs:
                continue
            drive = X[i, j + 1] if j < n - 1 else u
            if j == 0 and ctl["observer_base"] == "state":
                out["df"][i, j] = observer.observer_rate(kd[i, j], drive, dh[j], 0.0, 0.0, 0.0)
            else:
                out["df"][i, j] = observer.observer_rate(kd[i, j], drive, dh[j], wd[j],
                                                         out["dL"][i, j], out["dU"][i, j])
    return out
