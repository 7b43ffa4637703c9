"""Validate a resolved configuration and turn it into the kernel's arrays (a :class:`Problem`).

Every check raises :class:`stppc.errors.ConfigError` naming the key and the value, before any
simulation or file output.
"""

from __future__ import annotations

import math

import numpy as np

from ..designs import REGISTRY
from ..designs.keys import (
    boolean,
    choice,
    integer,
    number,
    per_agent,
    per_agent_order,
)
from ..engine.layout import (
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
    NA,
    NF,
    NG,
    NLEADER,
    NS,
    S_AF,
    S_KAPPA,
    S_LEADER,
    S_LKIND,
    S_PTG,
    S_TA,
    S_TB,
    S_TP,
    SCEN,
)
from ..engine.problem import Problem
from ..engine.simulate import IVP_METHODS, SOLVERS
from ..errors import ConfigError
from ..model import graph as graphmod
from ..model import leader_family
from ..model.auxiliary import AUX_TOP_READINGS
from ..model.controller import ADAPTIVE_FORMS, THETA_PLACEMENTS
from ..model.observer import OBSERVER_BASES
from ..model.performance import F_FORMS
from ..model.plant import DIST_FIELDS, DIST_KINDS, pendulum_coefficients

__all__ = [
    "INITIAL_RULES",
    "PAPER_INITIAL_STATES",
    "PLANTS",
    "RK4_REAL_STABILITY",
    "SPREAD_HALF_WIDTH",
    "TOPOLOGIES",
    "build_graph",
    "build_problem",
    "initial_states",
    "paper_bound_minimum",
    "spread_initial_states",
    "stack",
]

PLANTS = ("pendulum", "chain")
TOPOLOGIES = ("edges", "ring", "chain_chords")
#: |lambda dt| bound of classical RK4 on the negative real axis.
RK4_REAL_STABILITY = 2.785


def build_graph(topo: dict) -> graphmod.Graph:
    """Validate ``topology`` and build the graph.

    ``kind=edges``: ``edges`` = [receiver, sender, weight] (1-based integer ids, no
    self-loops, each pair once, weight > 0) and ``pins``. ``kind=ring`` (leader -> 1 -> 2 ->
    ... -> N -> 1) and ``kind=chain_chords`` (leader -> 1 -> ... -> N) are generated for
    ``n_agents`` followers, plus ``n_chords`` random chords drawn with ``seed``
    (:func:`stppc.model.graph.generated`). Every graph must have a directed spanning tree rooted at
    the leader (Section 2.1, Lemma 1)."""
    kind = choice("topology.kind", topo.get("kind", "edges"), TOPOLOGIES)
    n_agents = topo.get("n_agents")
    if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 1:
        raise ConfigError("topology.n_agents", n_agents, "must be an integer >= 1")
    if kind in graphmod.GENERATED:
        n_chords = integer("topology.n_chords", topo.get("n_chords", 0))
        most = graphmod.max_chords(kind, n_agents)
        if n_chords > most:
            raise ConfigError("topology.n_chords", n_chords,
                              f"at most {most} chords fit on topology.kind={kind} with {n_agents} followers "
                              f"(N(N-1) = {n_agents * (n_agents - 1)} ordered pairs i != j, "
                              f"{n_agents * (n_agents - 1) - most} of them already edges)")
        seed = integer("topology.seed", topo.get("seed", 0))
        return graphmod.generated(kind, n_agents, n_chords, seed)
    edges = topo.get("edges", [])
    if not isinstance(edges, (list, tuple)):
        raise ConfigError("topology.edges", edges, "must be a list of [receiver, sender, weight]")
    for k, e in enumerate(edges):
        if not isinstance(e, (list, tuple)) or len(e) != 3:
            raise ConfigError(f"topology.edges[{k}]", e,
                              "each edge must be [receiver, sender, weight]")
        for x in e:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ConfigError(f"topology.edges[{k}]", e, "edge entries must be numbers")
    pins = topo.get("pins")
    if not isinstance(pins, (list, tuple)) or len(pins) != n_agents:
        raise ConfigError("topology.pins", pins, f"expected a list of {n_agents} pins b_i")
    for i, b in enumerate(pins):
        number(f"topology.pins[{i}]", b, nonneg=True)
    try:
        return graphmod.from_edges(n_agents, edges, pins)
    except graphmod.EdgeError as exc:
        raise ConfigError(f"topology.edges[{exc.index}]", exc.edge, exc.reason) from None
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
        kind = choice(f"{key}.kind", c.get("kind", "sine"), {k_: v for k_, v in DIST_KINDS.items() if k_ != "none"})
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
        row = [float(kind), number(f"{key}.amplitude", c.get("amplitude", 0.0)),
               number(f"{key}.omega", c.get("omega", 0.0)), number(f"{key}.phase", c.get("phase", 0.0)),
               number(f"{key}.t_on", c.get("t_on", 0.0)),
               number(f"{key}.t_off", c.get("t_off", math.inf), finite=False)]
        for i in agents:
            per.setdefault((i, j - 1), []).append(row)
    m = max([len(v) for v in per.values()], default=1)
    arr = np.zeros((n_agents, order, m, DIST_FIELDS))
    for (i, j), rows in per.items():
        arr[i, j, : len(rows)] = rows
    return arr


def _plant_coefficients(plant, order):
    kind = choice("plant.kind", plant.get("kind", "pendulum"), PLANTS)
    if kind == "pendulum":
        if order != 2:
            raise ConfigError("plant.order", order, "the pendulum plant has order n = 2")
        m = number("plant.mass", plant.get("mass"), positive=True)
        g = number("plant.gravity", plant.get("gravity"), nonneg=True)
        l_ = number("plant.length", plant.get("length"), positive=True)
        J = number("plant.inertia", plant.get("inertia"), positive=True)
        f = number("plant.friction", plant.get("friction"), nonneg=True)
        return pendulum_coefficients(m, g, l_, J, f)
    vals = []
    for name in ("k_sin", "k_lin", "k_cub"):
        v = plant.get(name)
        if not isinstance(v, (list, tuple)) or len(v) != order:
            raise ConfigError(f"plant.{name}", v, f"expected {order} values (plant.order)")
        vals.append(np.array([number(f"plant.{name}[{j}]", x) for j, x in enumerate(v)]))
    gu = number("plant.input_gain", plant.get("input_gain", 1.0), positive=True)
    return vals[0], vals[1], vals[2], gu


# ----------------------------------------------------------------------------- scenario
#: Section 4 initial states x_i(0) of the three followers (n = 2).
PAPER_INITIAL_STATES = ((0.9, 0.1), (0.8, 0.1), (0.95, 0.05))
#: Rules that generate ``scenario.initial_states`` for any N and n (``spread`` or
#: ``spread:<seed>``).
INITIAL_RULES = ("spread",)
#: Half-widths of the ``spread`` jitter: half the range of the paper's values of x_1
#: (0.8 .. 0.95) and x_2 (0.05 .. 0.1); x_2's also for the orders j >= 3.
SPREAD_HALF_WIDTH = (0.075, 0.025)
_GENERATE_HINT = ("or generate them: scenario.initial_states=spread (seeded: "
                  "scenario.initial_states=spread:1)")


def spread_initial_states(n_agents: int, order: int, seed: int = 0) -> np.ndarray:
    """The ``spread`` rule of ``scenario.initial_states``: initial states for any N, n.

    Follower i (1-based) starts at the paper's state of follower ``(i - 1) mod 3 + 1``
    (:data:`PAPER_INITIAL_STATES`, Section 4), with 0 for the orders j >= 3, plus a jitter
    ``delta_ij`` uniform in ``[-h_j, h_j]`` (``h`` = :data:`SPREAD_HALF_WIDTH`: half the spread
    of the paper's own values, so generated states look like the paper's). Followers 1-3 get
    no jitter, so N = 3 reproduces the paper's states exactly. The jitter is drawn as one
    ``numpy.random.default_rng(seed).uniform(-1, 1, (N, n))`` array, row by row: adding
    followers does not move the earlier ones.

    Parameters
    ----------
    n_agents, order : int
        N followers of order n.
    seed : int
        Seed of the jitter.

    Returns
    -------
    ndarray, shape (N, n)
    """
    base = np.zeros((n_agents, order))
    paper = np.asarray(PAPER_INITIAL_STATES)
    base[:, :2] = paper[np.arange(n_agents) % len(paper), :2][:, :order]
    half = np.array([SPREAD_HALF_WIDTH[min(j, 1)] for j in range(order)])
    jitter = np.random.default_rng(seed).uniform(-1.0, 1.0, (n_agents, order)) * half
    jitter[: len(paper)] = 0.0
    return base + jitter


def initial_states(spec, n_agents: int, order: int) -> np.ndarray:
    """``scenario.initial_states`` as an (N, n) array: either N lists of n numbers (one per
    follower, as the paper gives them) or a rule, ``spread`` or ``spread:<seed>``
    (:func:`spread_initial_states`; the seed defaults to 0)."""
    key = "scenario.initial_states"
    if isinstance(spec, str):
        rule, sep, seed_text = spec.partition(":")
        if rule not in INITIAL_RULES:
            raise ConfigError(key, spec, f"unknown rule; give {n_agents} lists of {order} "
                              f"states, {_GENERATE_HINT}")
        seed = 0
        if sep:
            try:
                seed = int(seed_text)
            except ValueError:
                seed = -1
            if seed < 0:
                raise ConfigError(key, spec, "the seed after 'spread:' must be an integer >= 0")
        return spread_initial_states(n_agents, order, seed)
    if not isinstance(spec, (list, tuple)) or len(spec) != n_agents or any(
            not isinstance(r, (list, tuple)) or len(r) != order for r in spec):
        got = f"{len(spec)} entries" if isinstance(spec, (list, tuple)) else "no list"
        raise ConfigError(key, spec, f"expected {n_agents} lists (one per follower) of {order} "
                          f"states, got {got}; give one list per follower, {_GENERATE_HINT}")
    x0 = np.zeros((n_agents, order))
    for i, r in enumerate(spec):
        for j, x in enumerate(r):
            x0[i, j] = number(f"{key}[{i}][{j}]", x)
    return x0


# ----------------------------------------------------------------------------- performance
def _deferred_and_settling_times(ctl) -> tuple[float, float]:
    """T_a and T_b, with 0 < T_a < T_b: the shift function T(t) of eq. (4) releases the error
    into the bounds by the deferred time T_a > 0, and F(t) of eq. (5) then shrinks them to
    F_inf by the settling time T_b (Section 4: enters before T_a = 0.56 s, converges before
    T_b = 3 s); with T_a >= T_b the bounds would be at F_inf before they constrain anything."""
    t_a = number("controller.T_a", ctl.get("T_a"))
    if not t_a > 0:
        raise ConfigError("controller.T_a", ctl.get("T_a"),
                          "must be > 0 (the deferred time T_a > 0 of the shift function, eq. 4)")
    t_b = number("controller.T_b", ctl.get("T_b"))
    if not t_b > 0:
        raise ConfigError("controller.T_b", ctl.get("T_b"),
                          "must be > 0 (the settling time T_b of F(t), eq. 5)")
    if not t_a < t_b:
        raise ConfigError("controller.T_a", ctl.get("T_a"),
                          f"must be < controller.T_b={t_b} (0 < T_a < T_b): the error enters the "
                          "bounds by the deferred time T_a (shift function, eq. 4) and the bounds "
                          "reach F_inf at the settling time T_b (eq. 5); Section 4 uses "
                          "T_a = 0.56 s < T_b = 3 s")
    return t_a, t_b


def paper_bound_minimum(f_0: float, f_inf: float) -> tuple[float, float]:
    """Minimum of the ``F_form=paper`` bound ``F = (F_0 - s) exp(1 - 1/(1 - s)) + F_inf``,
    s = t/T_b in [0, 1) (eq. 5, reading R3), found analytically.

    For F_0 >= 1 the factor ``F_0 - s`` stays >= 0 and F decreases to F_inf (the infimum, at
    s = 1). For F_0 < 1, ``dF/ds = -exp(.) (1 + (F_0 - s)/(1 - s)^2)`` vanishes only where
    ``s^2 - 3 s + 1 + F_0 = 0`` in [0, 1), at ``s* = (3 - sqrt(5 - 4 F_0)) / 2``, the minimum
    (F(0) > F_inf and F -> F_inf from below as s -> 1).

    Returns
    -------
    F_min, s_min : float
        The minimum and where it is (as a fraction of T_b).
    """
    if f_0 >= 1.0:
        return f_inf, 1.0
    s = (3.0 - math.sqrt(5.0 - 4.0 * f_0)) / 2.0
    return (f_0 - s) * math.exp(1.0 - 1.0 / (1.0 - s)) + f_inf, s


def _paper_bound_threshold(f_inf: float) -> float:
    """Smallest F_0 for which the ``paper`` bound stays > 0 (bisection: its minimum grows
    with F_0, and F_0 = 1 always works)."""
    lo, hi = 0.0, 1.0
    if paper_bound_minimum(lo, f_inf)[0] > 0:
        return 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if paper_bound_minimum(mid, f_inf)[0] > 0 else (mid, hi)
    return hi


def _check_bound_positive(ctl, form, f0, finf, t_b) -> None:
    """F(t) > 0 on [0, T_b] for the selected ``controller.F_form`` (checked analytically).

    The bounds ``P_l = F + L_1`` and ``P_u = F + U_1`` of the barrier function (7) must be
    positive, and eq. (5) asks ``F_{i,0}, F_{i,inf} > 0`` of a bound that decreases to F_inf.
    With F_0 > F_inf > 0 (checked before) the ``normalized`` and ``exponential`` forms are
    >= F_inf everywhere; only ``paper``, ``(F_0 - t/T_b) exp(1 - T_b/(T_b - t)) + F_inf``, can
    dip below 0, when F_0 < 1 (:func:`paper_bound_minimum`)."""
    if form != "paper":
        return
    f_min, s_min = paper_bound_minimum(f0, finf)
    if f_min > 0:
        return
    raise ConfigError(
        "controller.F_0", ctl.get("F_0"),
        f"F(t) = (F_0 - t/T_b) exp(1 - T_b/(T_b - t)) + F_inf (controller.F_form=paper) "
        f"falls to {f_min:.3g} at t = {s_min * t_b:.3g} s, but F(t) must stay > 0 on [0, T_b]: "
        f"eq. (5) defines a positive bound (F_i0, F_i,inf > 0) and the barrier function (7) "
        f"needs P_l = F + L_1 > 0 and P_u = F + U_1 > 0. With controller.F_inf={finf} this "
        f"form needs F_0 > {_paper_bound_threshold(finf):.3g} (F_0 >= 1 also keeps F "
        f"decreasing on [0, T_b), as eq. (5) states)")


class _Columns:
    """The writer a design's array builder fills its columns through (by name,
    :class:`stppc.designs.base.Design`)."""

    def __init__(self, gains, scen, flags, f0, finf):
        self._gains, self._scen, self._flags = gains, scen, flags
        self.n_agents, self.order = gains.shape[0], gains.shape[1]
        self.F_0, self.F_inf = f0, finf

    def gain(self, name, values) -> None:
        """Set ``gains[:, :, name]`` (a scalar or an (N, n) array)."""
        self._gains[..., GAIN[name]] = values

    def scen(self, name, value) -> None:
        """Set ``scen[name]``."""
        self._scen[SCEN[name]] = value

    def flag(self, name, value) -> None:
        """Set ``flags[name]`` (an int)."""
        self._flags[FLAG[name]] = value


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
    name = choice("controller.name", ctl.get("name"), CONTROLLERS)
    design = REGISTRY[name]

    # solver
    sname = choice("solver.name", sol.get("name"), {s: s for s in SOLVERS})
    dt = number("solver.dt", sol.get("dt"), positive=True)
    t_end = number("solver.t_end", sol.get("t_end"), positive=True)
    sample_dt = number("solver.sample_dt", sol.get("sample_dt"), positive=True)
    if sname == "solve_ivp":
        choice("solver.method", sol.get("method"), {m: m for m in IVP_METHODS})
        number("solver.rtol", sol.get("rtol"), positive=True)
        number("solver.atol", sol.get("atol"), positive=True)
        if sol.get("max_step") is not None:
            number("solver.max_step", sol.get("max_step"), positive=True, finite=False)
    ratio = sample_dt / dt
    if sname == "rk4" and abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        raise ConfigError("solver.sample_dt", sol.get("sample_dt"),
                          f"must be an integer multiple of solver.dt={dt}")
    if sample_dt > t_end:
        raise ConfigError("solver.sample_dt", sol.get("sample_dt"), "longer than solver.t_end")

    # controller
    per = lambda k, **kw: per_agent_order(f"controller.{k}", ctl.get(k), N, order, **kw)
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
    gains[..., G_X0] = initial_states(scn.get("initial_states"), N, order)

    tau = number("controller.tau", ctl.get("tau"), positive=True)
    beta = number("controller.beta", ctl.get("beta"), positive=True)
    f0 = number("controller.F_0", ctl.get("F_0"), positive=True)
    finf = number("controller.F_inf", ctl.get("F_inf"), positive=True)
    if not f0 > finf:
        raise ConfigError("controller.F_0", ctl.get("F_0"),
                          f"must exceed controller.F_inf={finf} (F must decrease to F_inf)")
    t_a, t_b = _deferred_and_settling_times(ctl)
    if sname == "rk4" and dt / (tau * beta) > RK4_REAL_STABILITY:
        raise ConfigError("solver.dt", sol.get("dt"),
                          f"above the RK4 stability limit {RK4_REAL_STABILITY} * tau * beta = "
                          f"{RK4_REAL_STABILITY * tau * beta:.3g} s set by the DSC filter "
                          f"(controller.tau={tau}, controller.beta={beta})")
    sat = cfg["saturation"]
    u_min = per_agent("saturation.u_min", sat.get("u_min"), N)
    u_max = per_agent("saturation.u_max", sat.get("u_max"), N)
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
    agent[:, A_RHO] = number("controller.fault_rho", ctl.get("fault_rho", 1.0), positive=True)
    agent[:, A_UBAR] = number("controller.fault_bias", ctl.get("fault_bias", 0.0))

    lead = cfg["leader"]
    scen = np.zeros(NS)
    scen[S_TA] = t_a
    scen[S_TB] = t_b
    try:
        kind, packed = leader_family.pack(dict(lead))
    except ValueError as exc:  # (key, value, reason)
        raise ConfigError(*exc.args) from None
    scen[S_LKIND] = kind
    scen[S_LEADER:S_LEADER + NLEADER] = packed
    scen[S_TP] = number("controller.T_p", ctl.get("T_p"), positive=True)
    gpt = number("controller.g_pt", ctl.get("g_pt"), positive=True)
    if not gpt < 1:
        raise ConfigError("controller.g_pt", ctl.get("g_pt"), "must satisfy 0 < g_pt < 1")
    scen[S_PTG] = gpt
    scen[S_KAPPA] = number("controller.kappa", ctl.get("kappa"), positive=True)
    scen[S_AF] = number("controller.a_F", ctl.get("a_F"), positive=True)

    flags = np.zeros(NF, dtype=np.int64)
    flags[F_CTRL] = name
    flags[F_OBS] = boolean("controller.observer", ctl.get("observer"))
    flags[F_AUX] = boolean("controller.aux", ctl.get("aux"))
    flags[F_SHIFT] = boolean("controller.shift", ctl.get("shift"))
    flags[F_AUXTOP] = choice("controller.aux_top", ctl.get("aux_top"), AUX_TOP_READINGS)
    flags[F_OBSBASE] = choice("controller.observer_base", ctl.get("observer_base"), OBSERVER_BASES)
    flags[F_THETA] = choice("controller.theta_placement", ctl.get("theta_placement"), THETA_PLACEMENTS)
    flags[F_ADAPT] = choice("controller.adaptive_form", ctl.get("adaptive_form"), ADAPTIVE_FORMS)
    flags[F_FFORM] = choice("controller.F_form", ctl.get("F_form"), F_FORMS)
    if design.paper_bound:  # eq. (5); ptftc's and lcppc's bounds stay >= F_inf
        _check_bound_positive(ctl, ctl.get("F_form"), f0, finf, t_b)
    if design.build is not None:  # the design's own keys and columns
        design.build(ctl, _Columns(gains, scen, flags, f0, finf))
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
