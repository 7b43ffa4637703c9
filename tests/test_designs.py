"""Shared suite of the saturation-handling designs: every design registered in
:data:`stppc.engine.layout.DESIGNS` (``controller=<name>``) runs each test below.

A new design is added to :data:`CASES` (its bad gain); the registry check fails until it is.
Then: unsaturated tracking, bad input, batch = single runs (bit-identical, one kernel call
mixing every design), agreement with ``solve_ivp`` without input limits (the tolerance of
tests/test_engine.py::test_rk4_matches_solve_ivp_unsaturated), and a saturated paper-scenario
run through the simulate stage that ends with a recorded status. The design-specific tests
at the end check the lcppc, awbs and funnel equations in the kernel against their sources'
equations written out in the tests.
"""

import copy
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import CONF, compose_plain
from stage_configs import compose_stage

import pipelines.robustness  # noqa: F401  (registers robustness_schema)
from stppc import designs
from stppc.analysis import comparison
from stppc.analysis import robustness as rob
from stppc.config.scenario import build_problem, stack
from stppc.config.schema import ControllerConfig
from stppc.designs import REGISTRY, awbs, funnel, lcppc
from stppc.designs.base import Design
from stppc.engine import layout
from stppc.engine.kernel import initial_state, observe_flat, rhs_flat
from stppc.engine.layout import A_F0, DESIGNS, channel_names, n_states
from stppc.engine.simulate import run_rk4, run_solve_ivp
from stppc.errors import ConfigError
from stppc.stages.simulate import simulate_stage

pytestmark = [pytest.mark.unit]

#: Per design: (override of one bad gain, the key the ConfigError must name).
CASES = {
    "stppc": ("controller.c=[-1.0,58.0]", "controller.c[0]"),
    "ptftc": ("controller.g_pt=1.5", "controller.g_pt"),
    "lcppc": ("controller.k=[1.3375,-29.25]", "controller.k[1]"),
    "awbs": ("controller.c_lambda=0.4", "controller.c_lambda"),
    "funnel": ("controller.funnel_s0=-400.0", "controller.funnel_s0"),
}
#: Plausible single bugs of the designs' equations for ``make mutants`` (tools/mutants.py reads
#: this literal): (id, file, text, replacement, what it breaks); each must be caught by the
#: gate and, without it, by the design's tests here.
DESIGN_MUTANTS = (
    ("D01", "stppc/designs/lcppc.py", "return (rho_0 - rho_inf) * e + rho_inf, -decay",
     "return (rho_0 - rho_inf) * e + 0.99 * rho_inf, -decay",
     "lcppc: rho_inf of the exponential performance function 1 % low"),
    ("D02", "stppc/designs/lcppc.py", "return math.log((1.0 + xi) / (1.0 - xi))",
     "return 0.5 * math.log((1.0 + xi) / (1.0 - xi))",
     "lcppc: transformed error artanh(xi) instead of 2 artanh(xi)"),
    ("D03", "stppc/designs/lcppc.py", "return x_next - alpha", "return x_next + alpha",
     "lcppc: next level's error x_{j+1} + alpha_j"),
    ("D04", "stppc/designs/awbs.py", "return -c_lam * lam + du", "return -c_lam * lam - du",
     "awbs (linear reading): sign of Delta u in the rate of lambda"),
    ("D05", "stppc/engine/kernel.py", "if (aux_on or (awbs_on and j == n - 1)) else 0.0",
     "if (aux_on or (awbs_on and j == 0)) else 0.0",
     "awbs: lambda compensates the first error coordinate instead of the last"),
    ("D06", "stppc/designs/funnel.py", "    return 1.0 - r * r", "    return 1.0 - abs(r)",
     "funnel: distance 1 - phi |e| instead of 1 - phi^2 e^2 (gain 1/(1 - phi |e|))"),
    ("D07", "stppc/designs/funnel.py", "return -(s_0 * k_0 * k_0 * e + s_1 * k_1 * e_dot)",
     "return -(s_0 * k_0 * e + s_1 * k_1 * e_dot)",
     "funnel: proportional gain k_0 instead of k_0^2"),
    ("D08", "stppc/designs/funnel.py", "return delta_1 + kappa_1 * F + abs(F_dot)",
     "return delta_1 + kappa_1 * F + F_dot",
     "funnel: derivative funnel with F' instead of |F'| (narrower while F shrinks)"),
    ("D09", "stppc/engine/kernel.py", "acc2 += weights[k] * (x2_i - yv[2, indices[k]])",
     "acc2 += weights[k] * (x2_i - Y[ys, indices[k], 1])",
     "funnel: neighbours' x_2 read from the state being updated in the same pass"),
    ("D10", "stppc/engine/kernel.py", "e_dot = acc2 + b_i * (x2_i - y0d)",
     "e_dot = acc2 + b_i * (x2_i + y0d)",
     "funnel: sign of the leader's velocity in the velocity error"),
)
NO_LIMITS = ["saturation=none"]
#: tests/test_engine.py::test_rk4_matches_solve_ivp_unsaturated
IVP_ATOL = 1e-6
IVP_CHANNELS = ("y", "zeta", "x_2", "d_hat_1", "d_hat_2", "theta_1", "theta_2")
#: ptftc's predefined-time terms sig^(1-g)(Q) (g = 0.5: |Q|^0.5) are not Lipschitz at Q = 0,
#: so RK4 loses its fourth order there: at dt = 1e-4 its x_2 differs from LSODA by 4.5e-5
#: (5e-4: 4.4e-4, 2.5e-5: 2.8e-6; LSODA at rtol 1e-11 vs 1e-12: 4e-9), hence a wider atol.
IVP_ATOL_BY_DESIGN = {"ptftc": 2e-4}


def design_cfg(name, extra=()):
    return compose_plain([f"controller={name}", *extra])


def test_every_registered_design_has_a_case():
    assert set(CASES) == set(DESIGNS)


@pytest.fixture(scope="module")
def unsaturated_runs():
    """Every design without input limits, in one kernel call."""
    cfgs = [design_cfg(d, NO_LIMITS) for d in DESIGNS]
    return dict(zip(DESIGNS, zip(cfgs, run_rk4(stack([build_problem(c) for c in cfgs])))))


@pytest.mark.parametrize("design", DESIGNS)
def test_unsaturated_tracking(design, unsaturated_runs):
    cfg, r = unsaturated_runs[design]
    assert r.status == "ok"
    f_inf = cfg["controller"]["F_inf"]
    after = r.t >= cfg["controller"]["T_b"]
    assert np.abs(r.channel("zeta")[after]).max() <= f_inf
    err = (r.channel("y") - r.channel("y_leader"))[after]
    assert np.sqrt((err**2).mean()) <= f_inf
    assert not r.channel("saturated").any()


@pytest.mark.parametrize("design", DESIGNS)
def test_bad_gain_is_a_config_error_naming_it(design):
    override, key = CASES[design]
    with pytest.raises(ConfigError) as exc:
        build_problem(design_cfg(design, [override]))
    assert exc.value.key == key


@pytest.mark.parametrize(("design", "override", "key"), [
    ("lcppc", "controller.observer=true", "controller.observer"),
    ("lcppc", "controller.shift=true", "controller.shift"),
    ("lcppc", "controller.rho_0=[100.0,10.0]", "controller.rho_0"),
    ("lcppc", "controller.rho_inf=[200.0]", "controller.rho_0"),
    ("lcppc", "controller.rho_decay=0", "controller.rho_decay"),
    ("awbs", "controller.aux=true", "controller.aux"),
    ("awbs", "controller.mu=0", "controller.mu"),
    ("awbs", "controller.lambda_form=quadratic", "controller.lambda_form"),
    ("funnel", "controller.observer=true", "controller.observer"),
    ("funnel", "controller.aux=true", "controller.aux"),
    ("funnel", "controller.funnel_delta1=0", "controller.funnel_delta1"),
    ("funnel", "controller.funnel_kappa1=-1", "controller.funnel_kappa1"),
    ("funnel", "controller.funnel_s1=0", "controller.funnel_s1"),
])
def test_design_structure_is_checked(design, override, key):
    with pytest.raises(ConfigError) as exc:
        build_problem(design_cfg(design, [override]))
    assert exc.value.key == key


def test_batch_mixing_designs_equals_single_runs():
    cfgs = []
    for d in DESIGNS:
        for extra in ([], NO_LIMITS):
            c = design_cfg(d, extra)
            c["solver"]["t_end"] = 8.0
            cfgs.append(c)
    batch = run_rk4(stack([build_problem(c) for c in cfgs]))  # one kernel call, every design
    for c, rb in zip(cfgs, batch):
        rs = run_rk4(build_problem(c), parallel=False)[0]
        assert (rb.status, rb.event_time, rb.event_agent) == (rs.status, rs.event_time,
                                                              rs.event_agent)
        np.testing.assert_array_equal(rb.obs, rs.obs)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("design", DESIGNS)
def test_rk4_matches_solve_ivp_unsaturated(design):
    cfg = design_cfg(design, NO_LIMITS)
    cfg["solver"].update(dt=1e-4, sample_dt=1e-3, t_end=4.0)
    p = build_problem(cfg)
    a = run_rk4(p)[0]
    b = run_solve_ivp(p, method="LSODA", rtol=1e-11, atol=1e-12)
    assert a.status == b.status == "ok"
    atol = IVP_ATOL_BY_DESIGN.get(design, IVP_ATOL)
    for ch in IVP_CHANNELS:
        np.testing.assert_allclose(a.channel(ch), b.channel(ch), atol=atol, rtol=0, err_msg=ch)
    scale = np.abs(a.channel("v")).max()
    np.testing.assert_allclose(a.channel("v") / scale, b.channel("v") / scale, atol=atol)


@pytest.mark.parametrize("design", DESIGNS)
def test_saturated_paper_run_records_its_status(design, tmp_path):
    cfg = design_cfg(design)
    cfg["out_dir"] = str(tmp_path / design)
    simulate_stage(cfg, cfg["out_dir"])
    rec = json.loads((tmp_path / design / "run.json").read_text())
    assert rec["status"] in ("ok", "singular", "diverged")
    if rec["status"] != "ok":
        assert 0.0 <= rec["event_time"] <= cfg["solver"]["t_end"]
        assert rec["event_agent"] in (1, 2, 3)


@pytest.mark.parametrize(("overrides", "per_agent"), [
    (["controller=lcppc"], False), (["controller=lcppc"] + NO_LIMITS, False),
    (["controller=awbs", "controller.lambda_form=linear"], False),
    (["controller=lcppc"], True), (["controller=funnel"], False),
    (["controller=funnel"] + NO_LIMITS, False), (["controller=funnel"], True)],
    ids=["lcppc", "lcppc-unsaturated", "awbs-linear", "lcppc-per-agent-bound", "funnel",
         "funnel-unsaturated", "funnel-per-agent-bound"])
def test_fused_kernel_equals_textbook_rk4(overrides, per_agent):
    """The fused RK4 kernel of a design is the textbook RK4 over the public right-hand side,
    bit for bit (tests/test_engine_kernel.py, for the designs added since)."""
    from test_engine_kernel import reference_run

    cfg = compose_plain(overrides)
    cfg["solver"].update(t_end=3.0, sample_dt=2e-3)
    p = build_problem(cfg)
    if per_agent:  # rho_1 (funnel: F) of agent 2 differs: evaluated per agent, not shared
        p.agent[0, 1, A_F0] = 4.5
    res = run_rk4(p, parallel=False)[0]
    ns, t_stop, out = reference_run(p)
    assert res.obs.shape[0] == ns
    np.testing.assert_array_equal(res.obs, out[:ns])
    assert res.event_time == t_stop if res.status == "singular" else np.isnan(t_stop)


# ----------------------------------------------------------------------------- lcppc
def _state(p, rng):
    """A random state near the initial one (x perturbed, controller states as initialised)."""
    x = initial_state(*p.args(0), 0.0)
    x[:, : p.order] += rng.normal(0.0, 0.05, (p.n_agents, p.order))
    return x


def test_lcppc_kernel_is_the_published_law():
    """v of every agent from the kernel equals alpha_n built level by level from the
    published law (written out in the test): e_1 = zeta, xi = e/rho, eps = ln((1+xi)/(1-xi)),
    alpha = -k eps,
    e_{j+1} = x_{j+1} - alpha_j (chain of order 3, so that an intermediate level exists)."""
    cfg = design_cfg("lcppc", ["plant=chain3", "controller.k=[1.0,2.0,3.0]",
                               "controller.rho_0=[20.0,30.0]", "controller.rho_inf=[0.5,0.7]",
                               "controller.c=[1,1,1]", "controller.gamma=[1,1,1]",
                               "controller.sigma=[1,1,1]", "controller.r=[1,1,1]",
                               "controller.k_d=[1,1,1]", "controller.b_l=[1,1,1]",
                               "controller.b_u=[1,1,1]", "controller.theta0=[0,0,0]",
                               "scenario.initial_states=spread"])
    p = build_problem(cfg)
    ctl = cfg["controller"]
    t = 0.7
    x = _state(p, np.random.default_rng(3))
    obs = observe_flat(t, x.ravel(), p.n_agents, *p.args(0))
    names = channel_names(p.order)
    # the published law written out here, independently of stppc.designs.lcppc: the exponential
    # performance function, the log transformation 2 artanh(xi), alpha_j = -k_j eps_j
    def rho_of(r0, rinf):
        return (r0 - rinf) * math.exp(-ctl["rho_decay"] * t) + rinf

    rho_1 = rho_of(ctl["F_0"], ctl["F_inf"])
    for i in range(p.n_agents):
        e = obs[i, names.index("zeta")]
        rho = rho_1
        a = math.nan
        for j in range(p.order):
            if j > 0:
                e = x[i, j] - a
                rho = rho_of(ctl["rho_0"][j - 1], ctl["rho_inf"][j - 1])
            eps = 2.0 * math.atanh(e / rho)
            a = -ctl["k"][j] * eps
            assert obs[i, names.index(f"Q_{j + 1}")] == pytest.approx(e, rel=1e-12, abs=1e-15)
        assert obs[i, names.index("v")] == pytest.approx(a, rel=1e-12)
    # no controller state moves
    dy, _ = rhs_flat(t, x.ravel(), p.n_agents, *p.args(0))
    assert np.all(dy.reshape(p.n_agents, -1)[:, p.order:] == 0.0)


def test_lcppc_stays_inside_every_level_bound_unsaturated(unsaturated_runs):
    cfg, r = unsaturated_runs["lcppc"]
    ctl = cfg["controller"]
    rho_2 = np.array([lcppc.performance_function.py_func(t, ctl["rho_0"][0], ctl["rho_inf"][0],
                                                         ctl["rho_decay"])[0] for t in r.t])
    assert np.all(np.abs(r.channel("Q_1")) < r.channel("upper"))
    assert np.all(np.abs(r.channel("Q_2")) < rho_2[:, None])


# ----------------------------------------------------------------------------- funnel
#: The chain3 gains of stppc.analysis.gate_scenarios.CHAIN3 (three orders), for the order check.
CHAIN3_GAINS = ["plant=chain3", "controller.c=[3,4,5]", "controller.gamma=[1,1,1]",
                "controller.sigma=[1,1,1]", "controller.r=[1,1,1]", "controller.k_d=[1,1,1]",
                "controller.b_l=[1,1,1]", "controller.b_u=[1,1,1]", "controller.theta0=[0,0,0]",
                "scenario.initial_states=spread"]


def test_funnel_kernel_is_the_published_law():
    """v of every agent from the kernel equals the funnel controller of Hackl et al. (2013),
    written out here: e = zeta_i, e' = sum_j a_ij (x_2,i - x_2,j) + b_i (x_2,i - y_0'),
    k_0 = 1/(1 - e^2/F^2), k_1 = 1/(1 - e'^2/psi_1^2), psi_1 = delta_1 + kappa_1 F + |F'|,
    v = -(s_0 k_0^2 e + s_1 k_1 e'), u = sat(v); margin = min(1 - phi^2 e^2) over both
    funnels; no controller state moves. At a random state whose neighbours' x_2 differ."""
    cfg = design_cfg("funnel", ["controller.funnel_s0=123.0", "controller.funnel_s1=7.0",
                                "controller.funnel_delta1=0.7", "controller.funnel_kappa1=3.0"])
    p = build_problem(cfg)
    ctl, lead = cfg["controller"], cfg["leader"]
    t = 0.9
    x = _state(p, np.random.default_rng(11))
    x[:, 1] += [0.3, -0.2, 0.1]
    obs = observe_flat(t, x.ravel(), p.n_agents, *p.args(0))
    names = channel_names(p.order)
    # eq. (5), paper form, and the leader y_0 = A sin(omega t + phase) + offset
    T_b, F0, Finf = ctl["T_b"], ctl["F_0"], ctl["F_inf"]
    ex = math.exp(1.0 - T_b / (T_b - t))
    F = (F0 - t / T_b) * ex + Finf
    Fd = -ex / T_b - (F0 - t / T_b) * ex * T_b / (T_b - t) ** 2
    A, om, ph = lead["amplitude"], lead["omega"], lead["phase"]
    y0 = A * math.sin(om * t + ph) + lead["offset"]
    y0d = A * om * math.cos(om * t + ph)
    edges = {(r - 1, c - 1): w for r, c, w in cfg["topology"]["edges"]}
    pins = cfg["topology"]["pins"]
    psi1 = ctl["funnel_delta1"] + ctl["funnel_kappa1"] * F + abs(Fd)
    margins = []
    for i in range(p.n_agents):
        e = sum(w * (x[i, 0] - x[j, 0]) for (r, j), w in edges.items() if r == i) + pins[i] * (
            x[i, 0] - y0)
        ed = sum(w * (x[i, 1] - x[j, 1]) for (r, j), w in edges.items() if r == i) + pins[i] * (
            x[i, 1] - y0d)
        k0 = 1.0 / (1.0 - (e / F) ** 2)
        k1 = 1.0 / (1.0 - (ed / psi1) ** 2)
        v = -(ctl["funnel_s0"] * k0**2 * e + ctl["funnel_s1"] * k1 * ed)
        assert obs[i, names.index("zeta")] == pytest.approx(e, rel=1e-12, abs=1e-15)
        assert obs[i, names.index("Q_2")] == pytest.approx(ed, rel=1e-12, abs=1e-15)
        assert obs[i, names.index("v")] == pytest.approx(v, rel=1e-12)
        u = min(max(v, cfg["saturation"]["u_min"]), cfg["saturation"]["u_max"])
        assert obs[i, names.index("u")] == pytest.approx(u, rel=1e-12)
        assert obs[i, names.index("upper")] == pytest.approx(F, rel=1e-12)
        margins.append(min(1.0 - (e / F) ** 2, 1.0 - (ed / psi1) ** 2))
        assert obs[i, names.index("margin")] == pytest.approx(margins[-1], rel=1e-12)
    dy, m = rhs_flat(t, x.ravel(), p.n_agents, *p.args(0))
    assert m == pytest.approx(min(margins), rel=1e-12)
    assert np.all(dy.reshape(p.n_agents, -1)[:, p.order:] == 0.0)


def test_funnel_leaving_the_derivative_funnel_stops_as_singular():
    """A velocity error outside 1/phi_1 at t = 0 (x_2,1(0) = 5, so e_1'(0) = 5 - y_0'(0) =
    4.25 and e_2'(0) = 0.1 - 5 = -4.9, against psi_1(0) = delta_1 + |F'(0)| = 2.01 with
    kappa_1 = 0) stops the run at once as singular, at follower 2 (the farthest outside)."""
    cfg = design_cfg("funnel", ["controller.funnel_delta1=0.01", "controller.funnel_kappa1=0",
                                "scenario.initial_states=[[0.9,5.0],[0.8,0.1],[0.95,0.05]]"])
    cfg["solver"]["t_end"] = 1.0
    r = run_rk4(build_problem(cfg))[0]
    assert r.status == "singular" and r.event_time == 0.0 and r.event_agent == 2


def test_funnel_refuses_plant_order_3():
    with pytest.raises(ConfigError) as exc:
        build_problem(design_cfg("funnel", CHAIN3_GAINS))
    assert exc.value.key == "plant.order" and "order 2" in str(exc.value)


def test_funnel_feasibility_condition():
    """The input level of the reconstructed condition: (demand + sup|d_2| + sup|psi_1'| /
    Delta_i) / g_u, with the demand |y_0'' - h_2(y_0, y_0')| of the pendulum along the leader
    (the +-22.7 N m peak of conf/saturation/paper.yaml): the paper's limits (-20, 17.5) are
    infeasible, saturation=none is feasible."""
    assert funnel.required_input_level(10.0, 1.0, 6.0, 2.0, 0.5) == pytest.approx(28.0)
    cfg = design_cfg("funnel")
    res = funnel.feasibility(cfg)
    pl = cfg["plant"]
    t = np.linspace(0.0, cfg["solver"]["t_end"], 20001)
    A, om = cfg["leader"]["amplitude"], cfg["leader"]["omega"]
    y0, y1, y2 = A * np.sin(om * t), A * om * np.cos(om * t), -A * om**2 * np.sin(om * t)
    torque = pl["inertia"] * y2 + pl["mass"] * pl["gravity"] * pl["length"] * np.sin(y0) + (
        pl["friction"] * y1)
    assert res["demand_max"] == pytest.approx(np.abs(torque).max() / pl["inertia"], rel=1e-9)
    assert 22.0 < res["demand_max"] < 23.0
    np.testing.assert_array_equal(res["delta"], [1.0, 1.0, 2.0])
    np.testing.assert_array_equal(res["d2_max"], [0.5, 0.5, 0.5])
    assert np.all(res["required"] > res["demand_max"]) and not res["feasible"].any()
    assert np.array_equal(res["available"], [17.5] * 3)
    assert funnel.feasibility(design_cfg("funnel", NO_LIMITS))["feasible"].all()


# ----------------------------------------------------------------------------- awbs
def test_awbs_lambda_rate_is_the_published_equation():
    """The rate of lambda (slot U_n) is Chen-Ge-Ren's, -c lambda - (|z_n du| + du^2/2)
    lambda/lambda^2 + du (published) or -c lambda + du (linear), with z_n = x_n - w_{n,f} and
    du = u - v, and Q_n = x_n - w_{n,f} - lambda (Q_1 .. Q_{n-1} without it), for both forms,
    at a state with |lambda| >= mu."""
    for form in awbs.LAMBDA_FORMS:
        cfg = design_cfg("awbs", [f"controller.lambda_form={form}"])
        p = build_problem(cfg)
        n, N = p.order, p.n_agents
        x = _state(p, np.random.default_rng(5))
        iU = 5 * n - 1
        x[:, iU + n - 1] = [0.3, -0.2, 0.05]
        obs = observe_flat(0.2, x.ravel(), N, *p.args(0))
        dy = rhs_flat(0.2, x.ravel(), N, *p.args(0))[0].reshape(N, n_states(n))
        # lambda enters the last coordinate only: Q_1 .. Q_{n-1} do not see it
        x0 = x.copy()
        x0[:, iU + n - 1] = 0.0
        obs0 = observe_flat(0.2, x0.ravel(), N, *p.args(0))
        names_ = channel_names(n)
        for j in range(1, n):
            np.testing.assert_array_equal(obs[:, names_.index(f"Q_{j}")],
                                          obs0[:, names_.index(f"Q_{j}")])
        names = channel_names(n)
        for i in range(N):
            lam = x[i, iU + n - 1]
            z_n = x[i, n - 1] - x[i, 2 * n - 2]
            du = obs[i, names.index("u")] - obs[i, names.index("v")]
            c_l = cfg["controller"]["c_lambda"]
            # Chen-Ge-Ren's auxiliary system, written out here (|lambda| >= mu at this state)
            want = (-c_l * lam + du if form == "linear" else
                    -c_l * lam - (abs(z_n * du) + 0.5 * du * du) / lam + du)
            assert abs(lam) >= cfg["controller"]["mu"]
            assert dy[i, iU + n - 1] == pytest.approx(want, rel=1e-12)
            assert obs[i, names.index(f"Q_{n}")] == pytest.approx(z_n - lam, rel=1e-12)


def test_published_lambda_never_leaves_zero_so_awbs_is_stppc_with_fixed_bounds():
    """From lambda(0) = 0 the published form has lambda' = 0 (inside |lambda| < mu), and
    outside the ball lambda lambda' <= -(c - 1/2) lambda^2 - |z du| < 0: awbs is STPPC with
    aux=off, bit for bit. The linear form does move lambda."""
    stppc_off = compose_plain(["controller.aux=false"])
    cfgs = [design_cfg("awbs"), stppc_off, design_cfg("awbs", ["controller.lambda_form=linear"])]
    for c in cfgs:
        c["solver"]["t_end"] = 3.0
    pub, off, lin = run_rk4(stack([build_problem(c) for c in cfgs]))
    assert (pub.status, pub.event_time) == (off.status, off.event_time)
    np.testing.assert_array_equal(pub.obs, off.obs)
    assert np.all(pub.channel("U_2") == 0.0)
    assert np.abs(lin.channel("U_2")).max() > 1.0
    rng = np.random.default_rng(0)
    c, mu = 0.6, 0.01
    for lam, z, du in zip(rng.uniform(-5, 5, 200), rng.normal(0, 3, 200), rng.normal(0, 50, 200)):
        if abs(lam) >= mu:
            assert lam * awbs.compensator_rate.py_func(lam, z, du, c, mu, 0) <= (
                -(c - 0.5) * lam * lam - abs(z * du) + 1e-9 * (1 + du * du))
        assert awbs.compensator_rate.py_func(0.5 * mu * math.copysign(1, lam), z, du, c, mu,
                                             0) == 0.0


def test_design_defaults_in_schema_match_the_controller_files():
    """Each design's schema defaults are the values of its conf/controller/<name>.yaml (a
    config built without the group file gets the same design)."""
    d = ControllerConfig()
    for design in REGISTRY:
        if design.schema is None or not (Path(CONF) / "controller" / f"{design.name}.yaml").exists():
            continue
        ctl = design_cfg(design.name)["controller"]
        for f in dataclasses.fields(design.schema):
            if f.name != "name":
                assert copy.deepcopy(getattr(d, f.name)) == ctl[f.name], (design.name, f.name)


def test_registry_derives_the_layout_schema_and_benchmark():
    """Kernel codes are registry positions; every design's columns have one index each after
    the shared ones; the schema holds every design's keys; the benchmark lists every design
    that is benchmarked, as a main run or a derived one."""
    assert layout.CONTROLLERS == {d.name: k for k, d in enumerate(REGISTRY)}
    for what, table, core in (("gains", layout.GAIN, layout.CORE_GAINS),
                              ("scen", layout.SCEN, layout.CORE_SCEN),
                              ("flags", layout.FLAG, layout.CORE_FLAGS)):
        own = [c for d in REGISTRY for c in getattr(d, what)]
        assert list(table) == [*core, *own] and list(table.values()) == list(range(len(table)))
    assert (layout.NG, layout.NS, layout.NF) == (len(layout.GAIN), len(layout.SCEN),
                                                 len(layout.FLAG))
    names = {f.name for f in dataclasses.fields(ControllerConfig)}
    for design in REGISTRY:
        if design.schema is not None:
            assert {f.name for f in dataclasses.fields(design.schema)} <= names
    assert DESIGNS == tuple(d.name for d in REGISTRY if d.benchmarked)
    for design in REGISTRY:
        if design.benchmarked:
            assert (design.name in comparison.DESIGN_SWITCHES) != (
                design.name in comparison.DESIGN_MAIN_RUNS), design.name


def test_registry_refuses_a_shared_column_and_a_gap_in_the_codes(monkeypatch):
    """Two designs declaring one column would share its index, and a code that is not the
    design's position would run another design's block: the registry check refuses both."""
    clash = Design("clash", len(REGISTRY), "test", gains=(lcppc.DESIGN.gains[0],))
    monkeypatch.setattr(designs, "REGISTRY", (*REGISTRY, clash))
    with pytest.raises(ValueError, match="not unique"):
        designs._check_registry()
    gap = Design("gap", len(REGISTRY) + 1, "test")
    monkeypatch.setattr(designs, "REGISTRY", (*REGISTRY, gap))
    with pytest.raises(ValueError, match="codes"):
        designs._check_registry()


# ----------------------------------------------------------------------------- compare stage
def test_design_switches_give_the_controller_files():
    """comparison.design_controller(STPPC node, d) is the node that ``controller=d`` composes
    (conf/controller/<d>.yaml), so the compare stage runs the designs as configured."""
    ctl = compose_plain()["controller"]
    for d in comparison.DESIGN_SWITCHES:
        assert comparison.design_controller(ctl, d) == design_cfg(d)["controller"], d
    assert set(comparison.DESIGN_SWITCHES) | set(comparison.DESIGN_MAIN_RUNS) == set(DESIGNS)


def test_designs_table_has_a_row_per_design_and_metric():
    cfg = compose_stage("compare", ["variants=false", "solver.t_end=3.0"])
    runs = comparison.plan(cfg)
    extra = comparison.design_runs(cfg)
    comparison.simulate(runs + extra)  # one batch: every design
    comp = comparison.Comparison(runs, None, None, extra)
    df = comparison.designs_table(comp)
    labels = list(dict.fromkeys(df["label"]))
    assert labels == ["stppc", "ptftc", "lcppc", "awbs", "awbs[lambda_form=linear]", "funnel"]
    assert list(df.columns) == comparison.DESIGN_COLUMNS
    assert len(df) == len(labels) * len(comparison.DESIGN_METRICS)
    v = df.set_index(["label", "metric"])["value"]
    assert v[("stppc", "completed")] == 1.0 and v[("stppc", "inside_bounds_after_T_a")] == 1.0
    for label in ("lcppc", "awbs"):  # measured: both meet a bound in the start-up saturation
        assert v[(label, "completed")] == 0.0 and v[(label, "inside_bounds_after_T_a")] == 0.0
        assert 0.0 < v[(label, "singularity_time")] < 3.0


# ----------------------------------------------------------------------------- robustness stage
def test_robustness_runs_every_design_at_every_point():
    cfg = compose_stage("robustness", ["solver.t_end=3.0"])
    s = rob.settings_of(cfg)
    params = rob.parameters(s.parameters)
    units = rob.design(params, 4, s.seed)
    points = [rob.make_point(cfg, params, i, rob.SOBOL, rob.unit_values(params, u), 0.01, True)
              for i, u in enumerate(units)]
    assert all(set(p.designs) == {"lcppc", "awbs", "awbs[lambda_form=linear]", "funnel"}
               for p in points)
    # the designs share the point's sampled plant, graph, disturbances and limits
    for p in points:
        for c in p.designs.values():
            for key in ("plant", "topology", "disturbance", "saturation"):
                assert c[key] == p.stppc[key], key
    rows: list = []
    samples = rob.sweep(points, params, rob.thresholds_of(cfg), s.calibration, chunk=4,
                        design_rows=rows)
    assert len(samples) == 2 * len(points)  # the claim rows are unchanged
    d = pd.DataFrame(rows)
    assert len(d) == 6 * len(points)
    assert d["status"].isin(["ok", "singular", "diverged"]).all()
    assert (d["inside_bounds"] <= d["completes"]).all() and (d["converged"] <= d["completes"]).all()
    fr = rob.design_fractions(d)
    assert list(dict.fromkeys(fr["controller"])) == ["stppc", "ptftc", "lcppc", "awbs",
                                                    "awbs[lambda_form=linear]", "funnel"]
    frac = fr[fr["outcome"].isin(rob.DESIGN_OUTCOMES)]
    assert (frac["n"] == len(points)).all()
    assert ((frac["ci_low"] <= frac["fraction"]) & (frac["fraction"] <= frac["ci_high"])).all()
    rms = fr[fr["outcome"] == "rms_tracking_error_after_T_b"].set_index("controller")
    common = fr[fr["outcome"] == "rms_tracking_error_after_T_b_all_completed"]
    assert common["n"].nunique() == 1 and common["n"].iloc[0] <= rms["n"].min()
    done = d.groupby("controller", sort=False)["completes"].sum()
    assert (rms["n"] == done.reindex(rms.index)).all()
