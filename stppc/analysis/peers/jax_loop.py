"""The paper's STPPC closed loop in JAX, as a JAX user would write it: the right-hand side in
``jax.numpy`` over a leading batch axis, classical RK4 in ``lax.scan`` (an outer scan over
the output samples, an inner ``fori_loop`` over the steps between them), ``jax.jit``,
float64 on the CPU.

It is the benchmark's peer (:mod:`stppc.analysis.peers`), not a model: the equations are
those the engine integrates (eqs. 1-9, 18-22, 40, 56, 71, 41/57/72 and the saturation of
eq. 2, under the default readings of ``reports/reconstruction.md``), written again the way a
vectorising framework wants them, with the barrier's partial derivatives (printed after
eq. 27) in closed form. Only the paper's plant (the pendulum of Section 4), the sinusoidal
leader, sine disturbances and STPPC's default readings are written; any other config is
refused by :func:`unsupported` (the auxiliary system may be switched off, ``aux=false``). A member whose barrier margin reaches zero at any RK4 stage
stops there, as the engine's do: its state is frozen and its status and time recorded.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["available", "initial_state", "make_runner", "paper_batch", "unsupported"]

#: The readings the peer implements (the defaults); anything else is refused.
READINGS = {"name": "stppc", "F_form": "paper", "aux_top": "algebraic", "observer_base": "state",
            "theta_placement": "divided", "adaptive_form": "sigma_outside", "observer": True,
            "shift": True}


def available() -> str | None:
    """None when JAX can be imported, else why not (the bench prints it and skips the peer)."""
    try:
        import jax  # noqa: F401  (deferred: only whether it imports)
    except ImportError as exc:
        return f"JAX not installed ({exc.name}); pip install -e '.[peers]'"
    return None


def unsupported(cfg: dict) -> list[str]:
    """The config values the peer does not implement (empty: it runs ``cfg``)."""
    ctl = cfg["controller"]
    bad = [f"controller.{k}={ctl[k]!r}" for k, v in READINGS.items() if ctl.get(k) != v]
    if cfg["plant"]["kind"] != "pendulum":
        bad.append(f"plant.kind={cfg['plant']['kind']!r}")
    if cfg["leader"]["kind"] != "sine":
        bad.append(f"leader.kind={cfg['leader']['kind']!r}")
    for comp in cfg["disturbance"]["components"]:
        if comp.get("kind", "sine") != "sine" or comp.get("t_on", 0.0) != 0.0 or \
                math.isfinite(comp.get("t_off", math.inf)):
            bad.append(f"disturbance component {comp}")
    return bad


def _x64():
    """jax.numpy with float64 switched on (JAX computes in float32 unless told)."""
    import jax  # deferred: JAX is optional (the extra peers) and takes seconds to load

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp  # deferred: after float64 is switched on

    return jnp


def _per_level(ctl, key, N):
    v = np.asarray(ctl[key], dtype=float)
    return np.tile(v, (N, 1)) if v.ndim == 1 else v


def paper_batch(cfg: dict, c1, u_max) -> dict:
    """The parameters of a batch: ``cfg``'s for every member, with c_1 (the level-1 gain of
    every follower) and u_max given per member (arrays of the batch size), as the bench's
    batch draws them."""
    plant, ctl, topo = cfg["plant"], cfg["controller"], cfg["topology"]
    N, n = topo["n_agents"], plant["order"]
    A = np.zeros((N, N))
    for rcv, snd, wt in topo["edges"]:
        A[rcv - 1, snd - 1] += wt
    pins = np.asarray(topo["pins"], dtype=float)
    c1, u_max = np.asarray(c1, dtype=float), np.asarray(u_max, dtype=float)
    c = np.broadcast_to(_per_level(ctl, "c", N), (len(c1), N, n)).copy()
    c[:, :, 0] = c1[:, None]
    dist = np.zeros((n, 3))  # per level j: amplitude, omega, phase of one sine (all agents)
    for comp in cfg["disturbance"]["components"]:
        if comp.get("agent", "all") != "all":
            raise ValueError(f"the peer writes disturbances on every agent, not {comp}")
        j = comp.get("j", 1) - 1
        if dist[j, 0] != 0.0:
            raise ValueError("the peer writes one sine per level")
        dist[j] = comp.get("amplitude", 0.0), comp.get("omega", 0.0), comp.get("phase", 0.0)
    x0 = np.asarray(cfg["scenario"]["initial_states"], dtype=float)
    levels = {k: _per_level(ctl, k, N) for k in ("gamma", "sigma", "r", "k_d", "b_l", "b_u")}
    return {
        "N": N, "n": n, "A": A, "pins": pins, "deg": A.sum(axis=1), "delta": A.sum(axis=1) + pins,
        "c": [c[:, :, j] for j in range(n)],  # per level: (B, N)
        **{k: [v[:, j] for j in range(n)] for k, v in levels.items()},  # per level: (N,)
        "theta0": _per_level(ctl, "theta0", N),
        "tau_beta": ctl["tau"] * ctl["beta"], "F_0": ctl["F_0"], "F_inf": ctl["F_inf"],
        "T_a": ctl["T_a"], "T_b": ctl["T_b"], "u_min": float(cfg["saturation"]["u_min"]),
        "u_max": np.broadcast_to(u_max[:, None], (len(u_max), N)).copy(),
        "leader": tuple(float(cfg["leader"][k]) for k in ("amplitude", "omega", "phase",
                                                          "offset")),
        "mgl_J": plant["mass"] * plant["gravity"] * plant["length"] / plant["inertia"],
        "tf_J": plant["friction"] / plant["inertia"], "g_u": 1.0 / plant["inertia"],
        "dist": dist, "x0": x0, "aux": bool(ctl["aux"]),
    }


def _terms(t, X, p):
    """Everything the right-hand side needs at (t, X). X is the state as a JAX user keeps it:
    a dict of lists, one (B, N) array per level (``x``, ``w``, ``f``, ``theta``, ``L``,
    ``U``), so every operation is elementwise over the batch and the followers."""
    jnp = _x64()
    n = p["n"]
    x, w, f, th, L, U = X["x"], X["w"], X["f"], X["theta"], X["L"], X["U"]
    amp, om, ph, off = p["leader"]
    y0 = amp * jnp.sin(om * t + ph) + off
    y = x[0]
    zeta = p["deg"] * y - y @ p["A"].T + p["pins"] * (y - y0)  # eq. (3)
    arg = math.pi * t / (2.0 * p["T_a"])
    early = t < p["T_a"]
    T = jnp.where(early, jnp.sin(arg) ** 2, 1.0)  # eq. (4)
    Td = jnp.where(early, 2.0 * jnp.sin(arg) * jnp.cos(arg) * math.pi / (2.0 * p["T_a"]), 0.0)
    tb = p["T_b"]
    before = t < tb
    ts = jnp.where(before, t, 0.0)  # keeps exp's argument finite after T_b
    e = jnp.exp(1.0 - tb / (tb - ts))
    de = e * (-tb / (tb - ts) ** 2)
    g = p["F_0"] - ts / tb
    F = jnp.where(before, g * e + p["F_inf"], p["F_inf"])  # eq. (5)
    Fd = jnp.where(before, -e / tb + g * de, 0.0)
    Pl, Pu = F + L[0], F + U[0]  # eq. (8)
    eta = T * zeta
    a, b = Pl + eta, Pu - eta
    s = Pl * Pu * zeta / (a * b)  # eq. (7)
    ab2 = (a * b) ** 2
    psi = Pl * Pu * (a * b - eta * (b - a)) / ab2
    psi_l = Pu * T * zeta ** 2 / (a ** 2 * b)
    psi_u = -Pl * T * zeta ** 2 / (a * b ** 2)
    psi_t = -Pl * Pu * zeta ** 2 * (b - a) / ab2
    Q = [s] + [x[j] - w[j - 1] + L[j] - U[j] for j in range(1, n)]  # eq. (21)
    z = [x[0]] + Q[1:]  # state base of the step-1 observer
    dhat = [p["k_d"][j] * z[j] - f[j] for j in range(n)]  # eq. (18)
    c, r = p["c"], p["r"]
    pdl = psi * p["delta"]
    alpha = [(-Q[0] * th[0] / (2 * r[0] ** 2 * pdl) - dhat[0] - c[0] * Q[0]
              - psi_l / pdl * (Fd - p["b_l"][0] * L[0]) - psi_u / pdl * (Fd - p["b_u"][0] * U[0])
              - psi_t / pdl * Td - 1.5 * Q[0])]  # eq. (40)
    for j in range(1, n):  # eqs. (56), (71)
        alpha.append(-Q[j] * th[j] / (2 * r[j] ** 2) - dhat[j] - c[j] * Q[j]
                     - (0.5 if j == n - 1 else 1.5) * Q[j])
    return {"Q": Q, "z": z, "dhat": dhat, "alpha": alpha, "margin": jnp.minimum(a, b)}


def _rhs(t, X, p):
    """dX/dt of the closed loop (the same dict of lists) and the barrier margin
    min(P_l + eta, P_u - eta) per follower."""
    jnp = _x64()
    n = p["n"]
    q = _terms(t, X, p)
    x, L, U = X["x"], X["L"], X["U"]
    Q, alpha, dhat = q["Q"], q["alpha"], q["dhat"]
    v = alpha[n - 1]
    u = jnp.clip(v, p["u_min"], p["u_max"])  # eq. (2)
    e = v - u
    top_l = (1.5 + 0.5 * jnp.sign(e)) * jnp.abs(e)  # eq. (9), algebraic top
    top_u = (1.5 - 0.5 * jnp.sign(e)) * jnp.abs(e)
    if p["aux"]:
        dL = [-p["b_l"][j] * L[j] + (L[j + 1] if j < n - 1 else top_l) for j in range(n)]
        dU = [-p["b_u"][j] * U[j] + (U[j + 1] if j < n - 1 else top_u) for j in range(n)]
    else:  # the auxiliary system off (an ablation): L = U = 0 throughout
        dL = dU = [jnp.zeros_like(u)] * n
    wdot = [(alpha[j] - X["w"][j]) / p["tau_beta"] for j in range(n - 1)]  # eq. (22)
    dth = [p["gamma"][j] * Q[j] ** 2 / (2 * p["r"][j] ** 2) - p["sigma"][j] * X["theta"][j]
           for j in range(n)]  # eqs. (41), (57), (72)
    h_top = -p["mgl_J"] * jnp.sin(x[0]) - p["tf_J"] * x[n - 1]  # the pendulum, eq. (1)
    amp, om, ph = p["dist"][:, 0], p["dist"][:, 1], p["dist"][:, 2]
    d = [amp[j] * jnp.sin(om[j] * t + ph[j]) for j in range(n)]  # every follower alike
    dx = [x[j + 1] + d[j] for j in range(n - 1)] + [p["g_u"] * u + h_top + d[n - 1]]
    drive = x[1:] + [u]
    df = [p["k_d"][0] * (drive[0] + dhat[0])]  # state base: no filter or bound terms
    df += [p["k_d"][j] * (drive[j] + dhat[j] - wdot[j - 1] + dL[j] - dU[j])
           for j in range(1, n)]  # eqs. (19)-(20)
    return {"x": dx, "w": wdot, "f": df, "theta": dth, "L": dL, "U": dU}, q["margin"]


def initial_state(p: dict, batch: int) -> dict:
    """x(0) and theta(0) from the parameters, L = U = 0, each observer variable set so that
    D_hat_j(0) = 0 and each DSC filter started at its input, level by level (as the engine)."""
    jnp = _x64()
    n, N = p["n"], p["N"]
    zero = jnp.zeros((batch, N))
    X = {"x": [zero + p["x0"][:, j] for j in range(n)], "w": [zero] * (n - 1),
         "f": [zero] * n, "theta": [zero + p["theta0"][:, j] for j in range(n)],
         "L": [zero] * n, "U": [zero] * n}
    for j in range(n):
        q = _terms(0.0, X, p)
        X["f"] = X["f"][:j] + [p["k_d"][j] * q["z"][j]] + X["f"][j + 1:]
        if j < n - 1:
            q = _terms(0.0, X, p)
            X["w"] = X["w"][:j] + [q["alpha"][j]] + X["w"][j + 1:]
    return X


def make_runner(p: dict, t_end: float, dt: float, sample_dt: float):
    """A jitted ``run(X0) -> (y samples (S, B, N), X at the end, status (B,), stop time (B,))``
    for the batch parameters ``p``: RK4 with step ``dt`` to ``t_end``, y sampled every
    ``sample_dt`` (from t = 0); status 0 ok, 1 singular (a margin reached zero)."""
    jnp = _x64()
    # deferred: JAX is optional (the extra peers) and takes seconds to load
    import jax
    from jax import lax
    from jax.tree_util import tree_map

    stride = max(1, round(sample_dt / dt))
    n_samples = round(t_end / dt) // stride
    pj = {k: (jnp.asarray(v) if isinstance(v, np.ndarray) and k in ("A", "u_max") else v)
          for k, v in p.items()}

    def step(k, carry):
        X, alive, t_stop = carry
        t = k * dt
        k1, m1 = _rhs(t, X, pj)
        k2, m2 = _rhs(t + 0.5 * dt, tree_map(lambda a, b: a + 0.5 * dt * b, X, k1), pj)
        k3, m3 = _rhs(t + 0.5 * dt, tree_map(lambda a, b: a + 0.5 * dt * b, X, k2), pj)
        k4, m4 = _rhs(t + dt, tree_map(lambda a, b: a + dt * b, X, k3), pj)
        new = tree_map(lambda a, b1, b2, b3, b4: a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3
                                                                    + b4), X, k1, k2, k3, k4)
        # a non-finite state makes the next margin non-finite, and NaN > 0 is false
        ok = jnp.min(jnp.minimum(jnp.minimum(m1, m2), jnp.minimum(m3, m4)), axis=-1) > 0
        stops = alive & ~ok
        t_stop = jnp.where(stops, t, t_stop)
        alive = alive & ok
        return tree_map(lambda a, b: jnp.where(alive[:, None], a, b), new, X), alive, t_stop

    def sample(carry, s):
        carry = lax.fori_loop(s * stride, (s + 1) * stride, step, carry)
        return carry, carry[0]["x"][0]

    @jax.jit
    def run(X0):
        B = X0["x"][0].shape[0]
        carry = (X0, jnp.ones(B, dtype=bool), jnp.full(B, jnp.nan))
        (X, alive, t_stop), ys = lax.scan(sample, carry, jnp.arange(n_samples))
        ys = jnp.concatenate([X0["x"][0][None], ys], axis=0)
        return ys, X, jnp.where(alive, 0, 1), t_stop

    return run
