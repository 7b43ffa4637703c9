"""Validate a resolved configuration and turn it into the kernel's arrays (a :class:`Problem`).

Every check raises :class:`stppc.errors.ConfigError` naming the key and the value, before any
simulation or file output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import graph as graphmod
from .auxiliary import AUX_TOP_READINGS
from .controller import ADAPTIVE_FORMS, THETA_PLACEMENTS
from .errors import ConfigError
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
    NA,
    NF,
    NG,
    NS,
    S_AF,
    S_KAPPA,
    S_LAMP,
    S_LOFF,
    S_LOM,
    S_LPH,
    S_PTG,
    S_TA,
    S_TB,
    S_TP,
)
from .observer import OBSERVER_BASES
from .performance import F_FORMS
from .plant import DIST_FIELDS, DIST_KINDS, pendulum_coefficients

SOLVERS = ("rk4", "solve_ivp")
IVP_METHODS = ("LSODA", "Radau", "BDF", "RK45", "DOP853")
PLANTS = ("pendulum", "chain")
TOPOLOGIES = ("edges", "ring")
#: |lambda dt| bound of classical RK4 on the negative real axis.
RK4_REAL_STABILITY = 2.785


@dataclass
class Problem:
    """Kernel arrays for a batch of B parameter sets with N agents of order n."""

    gains: np.ndarray  # (B, N, n, NG)
    agent: np.ndarray  # (B, N, NA)
    scen: np.ndarray  # (B, NS)
    flags: np.ndarray  # (B, NF) int64
    dist: np.ndarray  # (B, N, n, M, 6)
    indptr: np.ndarray  # (B, N+1)
    indices: np.ndarray  # (B, nnz)
    weights: np.ndarray  # (B, nnz)
    pins: np.ndarray  # (B, N)
    t_end: float
    dt: float
    sample_dt: float

    @property
    def batch(self) -> int:
        return self.gains.shape[0]

    @property
    def n_agents(self) -> int:
        return self.gains.shape[1]

    @property
    def order(self) -> int:
        return self.gains.shape[2]

    def member(self, b: int) -> Problem:
        """The single-run problem of batch member b."""
        sl = slice(b, b + 1)
        return Problem(self.gains[sl], self.agent[sl], self.scen[sl], self.flags[sl],
                       self.dist[sl], self.indptr[sl], self.indices[sl], self.weights[sl],
                       self.pins[sl], self.t_end, self.dt, self.sample_dt)

    def args(self, b: int):
        return (self.gains[b], self.agent[b], self.scen[b], self.flags[b], self.dist[b],
                self.indptr[b], self.indices[b], self.weights[b], self.pins[b])


# ----------------------------------------------------------------------------- checks
def _num(key, value, *, positive=False, nonneg=False, finite=True):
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


def _choice(key, value, options):
    if value not in options:
        raise ConfigError(key, value, f"unknown option; choose one of {sorted(options)}")
    return options[value] if isinstance(options, dict) else value


def _bool(key, value):
    if not isinstance(value, bool):
        raise ConfigError(key, value, "must be true or false")
    return value


def _per_agent_order(key, value, n_agents, order, **kw):
    """A length-n list (same for every agent) or an N x n nested list -> (N, n) array."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(key, value, f"must be a list of {order} values (one per order j) "
                          f"or {n_agents} such lists (one per agent)")
    if len(value) and all(isinstance(r, (list, tuple)) for r in value):
        if len(value) != n_agents or any(len(r) != order for r in value):
            raise ConfigError(key, value, f"expected {n_agents} lists of {order} values")
        rows = [[_num(f"{key}[{i}][{j}]", x, **kw) for j, x in enumerate(r)]
                for i, r in enumerate(value)]
        return np.array(rows, dtype=float)
    if len(value) != order:
        raise ConfigError(key, value, f"expected {order} values (system order n = {order})")
    row = [_num(f"{key}[{j}]", x, **kw) for j, x in enumerate(value)]
    return np.tile(np.array(row, dtype=float), (n_agents, 1))


def _per_agent(key, value, n_agents, **kw):
    if isinstance(value, (list, tuple)):
        if len(value) != n_agents:
            raise ConfigError(key, value, f"expected one value per agent ({n_agents})")
        return np.array([_num(f"{key}[{i}]", x, **kw) for i, x in enumerate(value)])
    return np.full(n_agents, _num(key, value, **kw))


def build_graph(topo: dict) -> graphmod.Graph:
    kind = _choice("topology.kind", topo.get("kind", "edges"), TOPOLOGIES)
    n_agents = topo.get("n_agents")
    if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 1:
        raise ConfigError("topology.n_agents", n_agents, "must be an integer >= 1")
    if kind == "ring":
        return graphmod.ring_with_chords(n_agents, int(topo.get("n_chords", 0)),
                                         int(topo.get("seed", 0)))
    edges = topo.get("edges", [])
    if not isinstance(edges, (list, tuple)):
        raise ConfigError("topology.edges", edges, "must be a list of [receiver, sender, weight]")
    for e in edges:
        if not isinstance(e, (list, tuple)) or len(e) != 3:
            raise ConfigError("topology.edges", e, "each edge must be [receiver, sender, weight]")
        for x in e:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ConfigError("topology.edges", e, "edge entries must be numbers")
    pins = topo.get("pins")
    if not isinstance(pins, (list, tuple)) or len(pins) != n_agents:
        raise ConfigError("topology.pins", pins, f"expected a list of {n_agents} pins b_i")
    for i, b in enumerate(pins):
        _num(f"topology.pins[{i}]", b, nonneg=True)
    try:
        return graphmod.from_edges(n_agents, edges, pins)
    except graphmod.GraphError as exc:
        raise ConfigError("topology", {"edges": edges, "pins": pins}, str(exc)) from None


def _disturbance_array(dist_cfg, n_agents, order):
    comps = dist_cfg.get("components", []) or []
    if not isinstance(comps, (list, tuple)):
        raise ConfigError("disturbance.components", comps, "must be a list")
    per = {}
    for k, c in enumerate(comps):
        key = f"disturbance.components[{k}]"
        if not isinstance(c, dict):
            raise ConfigError(key, c, "must be a mapping")
        kind = _choice(f"{key}.kind", c.get("kind", "sine"), {k_: v for k_, v in DIST_KINDS.items() if k_ != "none"})
        j = c.get("j", 1)
        if isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= order:
            raise ConfigError(f"{key}.j", j, f"must be an integer in 1..{order}")
        ag = c.get("agent", "all")
        if ag == "all":
            agents = range(n_agents)
        elif isinstance(ag, int) and not isinstance(ag, bool) and 1 <= ag <= n_agents:
            agents = [ag - 1]
        else:
            raise ConfigError(f"{key}.agent", ag, f"must be 'all' or an integer in 1..{n_agents}")
        row = [float(kind), _num(f"{key}.amplitude", c.get("amplitude", 0.0)),
               _num(f"{key}.omega", c.get("omega", 0.0)), _num(f"{key}.phase", c.get("phase", 0.0)),
               _num(f"{key}.t_on", c.get("t_on", 0.0)),
               _num(f"{key}.t_off", c.get("t_off", math.inf), finite=False)]
        for i in agents:
            per.setdefault((i, j - 1), []).append(row)
    m = max([len(v) for v in per.values()], default=1)
    arr = np.zeros((n_agents, order, m, DIST_FIELDS))
    for (i, j), rows in per.items():
        arr[i, j, : len(rows)] = rows
    return arr


def _plant_coefficients(plant, order):
    kind = _choice("plant.kind", plant.get("kind", "pendulum"), PLANTS)
    if kind == "pendulum":
        if order != 2:
            raise ConfigError("plant.order", order, "the pendulum plant has order n = 2")
        m = _num("plant.mass", plant.get("mass"), positive=True)
        g = _num("plant.gravity", plant.get("gravity"), nonneg=True)
        l_ = _num("plant.length", plant.get("length"), positive=True)
        J = _num("plant.inertia", plant.get("inertia"), positive=True)
        f = _num("plant.friction", plant.get("friction"), nonneg=True)
        return pendulum_coefficients(m, g, l_, J, f)
    vals = []
    for name in ("k_sin", "k_lin", "k_cub"):
        v = plant.get(name)
        if not isinstance(v, (list, tuple)) or len(v) != order:
            raise ConfigError(f"plant.{name}", v, f"expected {order} values (plant.order)")
        vals.append(np.array([_num(f"plant.{name}[{j}]", x) for j, x in enumerate(v)]))
    gu = _num("plant.input_gain", plant.get("input_gain", 1.0), positive=True)
    return vals[0], vals[1], vals[2], gu


def build_problem(cfg: dict) -> Problem:
    """Validate one resolved configuration (a plain dict, e.g. from
    ``OmegaConf.to_container(cfg, resolve=True)``) and build a single-run :class:`Problem`."""
    for sec in ("plant", "topology", "leader", "disturbance", "saturation", "controller",
                "solver", "scenario"):
        if not isinstance(cfg.get(sec), dict):
            raise ConfigError(sec, cfg.get(sec), "missing config section")
    plant, ctl, sol, scn = cfg["plant"], cfg["controller"], cfg["solver"], cfg["scenario"]
    order = plant.get("order")
    if isinstance(order, bool) or not isinstance(order, int) or order < 2:
        raise ConfigError("plant.order", order, "must be an integer >= 2")
    g = build_graph(cfg["topology"])
    N = g.n_agents
    name = _choice("controller.name", ctl.get("name"), CONTROLLERS)

    # solver
    sname = _choice("solver.name", sol.get("name"), {s: s for s in SOLVERS})
    dt = _num("solver.dt", sol.get("dt"), positive=True)
    t_end = _num("solver.t_end", sol.get("t_end"), positive=True)
    sample_dt = _num("solver.sample_dt", sol.get("sample_dt"), positive=True)
    if sname == "solve_ivp":
        _choice("solver.method", sol.get("method"), {m: m for m in IVP_METHODS})
        _num("solver.rtol", sol.get("rtol"), positive=True)
        _num("solver.atol", sol.get("atol"), positive=True)
        if sol.get("max_step") is not None:
            _num("solver.max_step", sol.get("max_step"), positive=True, finite=False)
    ratio = sample_dt / dt
    if sname == "rk4" and abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        raise ConfigError("solver.sample_dt", sol.get("sample_dt"),
                          f"must be an integer multiple of solver.dt={dt}")
    if sample_dt > t_end:
        raise ConfigError("solver.sample_dt", sol.get("sample_dt"), "longer than solver.t_end")

    # controller
    per = lambda k, **kw: _per_agent_order(f"controller.{k}", ctl.get(k), N, order, **kw)
    gains = np.zeros((N, order, NG))
    gains[..., G_C] = per("c", positive=True)
    gains[..., G_GAMMA] = per("gamma", positive=True)
    gains[..., G_SIGMA] = per("sigma", positive=True)
    gains[..., G_R] = per("r", positive=True)
    gains[..., G_KD] = per("k_d", positive=True)
    gains[..., G_BL] = per("b_l", positive=True)
    gains[..., G_BU] = per("b_u", positive=True)
    gains[..., G_TH0] = per("theta0", nonneg=True)
    k_sin, k_lin, k_cub, gu = _plant_coefficients(plant, order)
    gains[..., G_KSIN] = k_sin
    gains[..., G_KLIN] = k_lin
    gains[..., G_KCUB] = k_cub
    x0 = scn.get("initial_states")
    if not isinstance(x0, (list, tuple)) or len(x0) != N or any(
            not isinstance(r, (list, tuple)) or len(r) != order for r in x0):
        raise ConfigError("scenario.initial_states", x0,
                          f"expected {N} lists (one per follower) of {order} states")
    for i, r in enumerate(x0):
        for j, x in enumerate(r):
            gains[i, j, G_X0] = _num(f"scenario.initial_states[{i}][{j}]", x)

    tau = _num("controller.tau", ctl.get("tau"), positive=True)
    beta = _num("controller.beta", ctl.get("beta"), positive=True)
    f0 = _num("controller.F_0", ctl.get("F_0"), positive=True)
    finf = _num("controller.F_inf", ctl.get("F_inf"), positive=True)
    if not f0 > finf:
        raise ConfigError("controller.F_0", ctl.get("F_0"),
                          f"must exceed controller.F_inf={finf} (F must decrease to F_inf)")
    t_a = _num("controller.T_a", ctl.get("T_a"), positive=True)
    t_b = _num("controller.T_b", ctl.get("T_b"), positive=True)
    if sname == "rk4" and dt / (tau * beta) > RK4_REAL_STABILITY:
        raise ConfigError("solver.dt", sol.get("dt"),
                          f"above the RK4 stability limit {RK4_REAL_STABILITY} * tau * beta = "
                          f"{RK4_REAL_STABILITY * tau * beta:.3g} s set by the DSC filter "
                          f"(controller.tau={tau}, controller.beta={beta})")
    sat = cfg["saturation"]
    u_min = _per_agent("saturation.u_min", sat.get("u_min"), N)
    u_max = _per_agent("saturation.u_max", sat.get("u_max"), N)
    if np.any(u_min >= 0):
        raise ConfigError("saturation.u_min", sat.get("u_min"), "must be < 0 (eq. 2)")
    if np.any(u_max <= 0):
        raise ConfigError("saturation.u_max", sat.get("u_max"), "must be > 0 (eq. 2)")
    agent = np.zeros((N, NA))
    agent[:, A_TAU] = tau
    agent[:, A_BETA] = beta
    agent[:, A_F0] = f0
    agent[:, A_FINF] = finf
    agent[:, A_UMIN] = u_min
    agent[:, A_UMAX] = u_max
    agent[:, A_GU] = gu
    agent[:, A_RHO] = _num("controller.fault_rho", ctl.get("fault_rho", 1.0), positive=True)
    agent[:, A_UBAR] = _num("controller.fault_bias", ctl.get("fault_bias", 0.0))

    lead = cfg["leader"]
    scen = np.zeros(NS)
    scen[S_TA] = t_a
    scen[S_TB] = t_b
    scen[S_LAMP] = _num("leader.amplitude", lead.get("amplitude"))
    scen[S_LOM] = _num("leader.omega", lead.get("omega"))
    scen[S_LPH] = _num("leader.phase", lead.get("phase", 0.0))
    scen[S_LOFF] = _num("leader.offset", lead.get("offset", 0.0))
    scen[S_TP] = _num("controller.T_p", ctl.get("T_p"), positive=True)
    gpt = _num("controller.g_pt", ctl.get("g_pt"), positive=True)
    if not gpt < 1:
        raise ConfigError("controller.g_pt", ctl.get("g_pt"), "must satisfy 0 < g_pt < 1")
    scen[S_PTG] = gpt
    scen[S_KAPPA] = _num("controller.kappa", ctl.get("kappa"), positive=True)
    scen[S_AF] = _num("controller.a_F", ctl.get("a_F"), positive=True)

    flags = np.zeros(NF, dtype=np.int64)
    flags[F_CTRL] = name
    flags[F_OBS] = _bool("controller.observer", ctl.get("observer"))
    flags[F_AUX] = _bool("controller.aux", ctl.get("aux"))
    flags[F_SHIFT] = _bool("controller.shift", ctl.get("shift"))
    flags[F_AUXTOP] = _choice("controller.aux_top", ctl.get("aux_top"), AUX_TOP_READINGS)
    flags[F_OBSBASE] = _choice("controller.observer_base", ctl.get("observer_base"), OBSERVER_BASES)
    flags[F_THETA] = _choice("controller.theta_placement", ctl.get("theta_placement"), THETA_PLACEMENTS)
    flags[F_ADAPT] = _choice("controller.adaptive_form", ctl.get("adaptive_form"), ADAPTIVE_FORMS)
    flags[F_FFORM] = _choice("controller.F_form", ctl.get("F_form"), F_FORMS)
    if t_end <= t_a:
        raise ConfigError("solver.t_end", sol.get("t_end"),
                          f"must exceed controller.T_a={t_a} (claims are judged after T_a)")

    dist = _disturbance_array(cfg["disturbance"], N, order)
    indptr, indices, weights = g.csr_arrays()
    if indices.size == 0:
        indices = np.zeros(1, dtype=np.int64)
        weights = np.zeros(1)
    return Problem(gains[None], agent[None], scen[None], flags[None], dist[None],
                   indptr[None], indices[None], weights[None], g.pins[None].astype(float),
                   t_end, dt, sample_dt)


def stack(problems: list[Problem]) -> Problem:
    """Stack single-run problems with the same N, n, horizon and steps into one batch."""
    p0 = problems[0]
    for k, p in enumerate(problems):
        if (p.n_agents, p.order) != (p0.n_agents, p0.order):
            raise ConfigError(f"batch[{k}]", (p.n_agents, p.order), "N and n must match the batch")
        if (p.t_end, p.dt, p.sample_dt) != (p0.t_end, p0.dt, p0.sample_dt):
            raise ConfigError(f"batch[{k}].solver", (p.t_end, p.dt, p.sample_dt),
                              "t_end, dt and sample_dt must match the batch")
    m = max(p.dist.shape[3] for p in problems)
    dist = np.zeros((len(problems),) + p0.dist.shape[1:3] + (m, DIST_FIELDS))
    for k, p in enumerate(problems):
        dist[k, :, :, : p.dist.shape[3]] = p.dist[0]
    nnz = max(p.indices.shape[1] for p in problems)
    ind = np.zeros((len(problems), nnz), dtype=np.int64)
    wts = np.zeros((len(problems), nnz))
    for k, p in enumerate(problems):
        ind[k, : p.indices.shape[1]] = p.indices[0]
        wts[k, : p.weights.shape[1]] = p.weights[0]
    cat = lambda name: np.concatenate([getattr(p, name) for p in problems])
    return Problem(cat("gains"), cat("agent"), cat("scen"), cat("flags"), dist, cat("indptr"),
                   ind, wts, cat("pins"), p0.t_end, p0.dt, p0.sample_dt)
