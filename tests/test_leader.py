"""Equation tests of stppc/model/leader.py (Section 4 leader y_0 = 1.5 sin(0.5 t), Assumption 1),
derived independently of the implementation: derivatives of every order against sympy and
finite differences, the harmonic identity, the bounds of Assumption 1, the array helper, and
the leader as the compiled engine uses it (eq. 3)."""

import math

import numpy as np
import pytest
import sympy as sp

from stppc.model import leader, leader_family
from tests.equation_support import TIMES, engine_eval, module_values, random_state, variant

pytestmark = [pytest.mark.unit]

RNG_SEED = 5

_t, _A, _w, _ph, _off = sp.symbols("t A omega phi c", real=True)
_Y0 = _A * sp.sin(_w * _t + _ph) + _off
_DERIVS = [sp.lambdify((_t, _A, _w, _ph, _off), sp.diff(_Y0, _t, k)) for k in range(9)]


@pytest.mark.parametrize("k", range(9))
def test_leader_derivative_every_order_against_sympy(k):
    """d^k y_0/dt^k of y_0 = A sin(omega t + phase) + offset (k = 0..8) against sympy, at
    random times and parameters (the offset only enters k = 0)."""
    rng = np.random.default_rng(RNG_SEED + k)
    for _ in range(100):
        t, a = rng.uniform(-20, 40), rng.uniform(-3, 3)
        om, ph, off = rng.uniform(0.05, 3), rng.uniform(-math.pi, math.pi), rng.uniform(-2, 2)
        want = _DERIVS[k](t, a, om, ph, off)
        np.testing.assert_allclose(leader.leader_derivative(t, a, om, ph, off, k), want,
                                   rtol=1e-10, atol=1e-12 * (1 + abs(a) * om**k))


@pytest.mark.parametrize("k", range(1, 6))
def test_leader_derivative_finite_differences(k):
    """The k-th derivative is the central difference of the (k-1)-th, for the paper leader."""
    h = 1e-5
    for t in np.linspace(0.0, 20.0, 23):
        fd = (leader.leader_derivative(t + h, 1.5, 0.5, 0.0, 0.0, k - 1)
              - leader.leader_derivative(t - h, 1.5, 0.5, 0.0, 0.0, k - 1)) / (2 * h)
        np.testing.assert_allclose(leader.leader_derivative(t, 1.5, 0.5, 0.0, 0.0, k), fd,
                                   rtol=1e-7, atol=1e-9)


def test_leader_section4_values_and_assumption1_bounds():
    """Section 4: y_0 = 1.5 sin(0.5 t), y_0' = 0.75 cos(0.5 t), y_0'' = -0.375 sin(0.5 t);
    harmonic identity y_0^(k+2) = -omega^2 y_0^(k); |y_0^(k)| <= A omega^k (Assumption 1)."""
    for t in np.linspace(0, 20, 41):
        np.testing.assert_allclose(leader.leader_derivative(t, 1.5, 0.5, 0.0, 0.0, 0),
                                   1.5 * math.sin(0.5 * t), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(leader.leader_derivative(t, 1.5, 0.5, 0.0, 0.0, 1),
                                   0.75 * math.cos(0.5 * t), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(leader.leader_derivative(t, 1.5, 0.5, 0.0, 0.0, 2),
                                   -0.375 * math.sin(0.5 * t), rtol=1e-12, atol=1e-15)
        for k in range(6):
            a, om, ph, off = 1.2, 1.7, 0.3, 0.4
            yk = leader.leader_derivative(t, a, om, ph, off, k) - (off if k == 0 else 0.0)
            yk2 = leader.leader_derivative(t, a, om, ph, off, k + 2)
            np.testing.assert_allclose(yk2, -om**2 * yk, rtol=1e-11, atol=1e-12 * om**(k + 2))
            assert abs(yk) <= a * om**k * (1 + 1e-12)


def test_leader_derivatives_array_helper():
    """leader_derivatives returns rows y_0, y_0', ..., y_0^(order) on an array of times, the
    Section 4 leader by default; a scalar time gives one column."""
    t = np.linspace(0, 20, 17)
    out = leader.leader_derivatives(t, order=3)
    assert out.shape == (4, t.size)
    np.testing.assert_allclose(out[0], 1.5 * np.sin(0.5 * t), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out[1], 0.75 * np.cos(0.5 * t), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out[2], -0.375 * np.sin(0.5 * t), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out[3], -0.1875 * np.cos(0.5 * t), rtol=1e-12, atol=1e-15)
    one = leader.leader_derivatives(2.0, amplitude=2.0, omega=1.0, phase=0.5, offset=1.0,
                                    order=1)
    assert one.shape == (2, 1)
    np.testing.assert_allclose(one[:, 0], [2 * math.sin(2.5) + 1.0, 2 * math.cos(2.5)],
                               rtol=1e-13)


@pytest.mark.parametrize("name", ["paper", "generic"])
def test_kernel_leader_and_distributed_error_eq3(name):
    """The engine's leader channel is y_0 = 1.5 sin(0.5 t) (also with a phase and offset) and
    its distributed error is eq. (3), zeta_i = sum_j a_ij (y_i - y_j) + b_i (y_i - y_0)."""
    cfg = variant(name)
    if name == "generic":
        cfg["leader"].update(amplitude=1.2, omega=0.9, phase=0.4, offset=-0.3)
    lead = cfg["leader"]
    A = np.zeros((3, 3))
    for rcv, snd, w in cfg["topology"]["edges"]:
        A[rcv - 1, snd - 1] += w
    b = np.asarray(cfg["topology"]["pins"], dtype=float)
    rng = np.random.default_rng(RNG_SEED + 11)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        chan, _ = engine_eval(cfg, t, X)
        y0 = lead["amplitude"] * math.sin(lead["omega"] * t + lead["phase"]) + lead["offset"]
        np.testing.assert_allclose(chan["y_leader"], y0, rtol=1e-13, atol=1e-15)
        y = X[:, 0]
        zeta = np.array([sum(A[i, j] * (y[i] - y[j]) for j in range(3)) + b[i] * (y[i] - y0)
                         for i in range(3)])
        np.testing.assert_allclose(chan["zeta"], zeta, rtol=1e-12, atol=1e-14)


def test_kernel_runs_the_current_leader_function():
    """Stale-kernel guard: the engine's leader channel equals leader.leader_derivative(t, ...,
    0) at the same times (numba's cache of the engine is keyed on engine.py only)."""
    cfg = variant("generic")
    cfg["leader"].update(amplitude=1.2, omega=0.9, phase=0.4, offset=-0.3)
    rng = np.random.default_rng(RNG_SEED + 500)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        chan, _ = engine_eval(cfg, t, X)
        want = module_values(cfg, t, X)["y0"]
        np.testing.assert_allclose(chan["y_leader"], want, rtol=1e-15)


# --------------------------------------------------------------------------- the family
_ts, _h, _t0, _tau = sp.symbols("t h t0 tau", real=True)
_STEP = _h * (1 + sp.tanh((_ts - _t0) / _tau)) / 2
_STEP_DERIVS = [sp.lambdify((_ts, _h, _t0, _tau), sp.diff(_STEP, _ts, k))
                for k in range(leader_family.MAX_ORDER + 1)]


@pytest.mark.parametrize("k", range(leader_family.MAX_ORDER + 1))
def test_smooth_step_derivative_every_order_against_sympy(k):
    """d^k/dt^k of h (1 + tanh((t - t0)/tau)) / 2 (k = 0..MAX_ORDER) against sympy."""
    rng = np.random.default_rng(RNG_SEED + 100 + k)
    for _ in range(100):
        t, h, t0 = rng.uniform(-5, 25), rng.uniform(-3, 3), rng.uniform(0, 20)
        tau = rng.uniform(0.2, 4)
        want = _STEP_DERIVS[k](t, h, t0, tau)
        np.testing.assert_allclose(leader.smooth_step_derivative(t, h, t0, tau, k), want,
                                   rtol=1e-9, atol=1e-12 * (1 + abs(h)) / tau**k)


def test_leader_signal_of_each_kind():
    """The packed family: ``sine`` is leader_derivative of its first term bit for bit, ``sines``
    the sum of its terms, ``smooth_step`` the step plus the offset (at k = 0 only)."""
    rng = np.random.default_rng(RNG_SEED + 200)
    kind, p = leader_family.pack({"kind": "sine", "amplitude": 1.5, "omega": 0.5, "phase": 0.2,
                           "offset": 0.1})
    terms = [{"amplitude": 1.5, "omega": 0.5, "phase": 0.0},
             {"amplitude": 0.3, "omega": 1.5, "phase": 0.5},
             {"amplitude": -0.2, "omega": 2.5}]
    ks, ps = leader_family.pack({"kind": "sines", "terms": terms, "offset": 0.4})
    kst, pst = leader_family.pack({"kind": "smooth_step", "height": 2.0, "t_step": 5.0, "tau": 0.7,
                            "offset": -1.0})
    assert (kind, ks, kst) == (0, 1, 2)
    for t in rng.uniform(0, 20, 50):
        for k in range(4):
            assert leader.leader_signal(t, kind, p, k) == leader.leader_derivative(
                t, 1.5, 0.5, 0.2, 0.1, k)
            want = sum(leader.leader_derivative(t, d["amplitude"], d["omega"],
                                                d.get("phase", 0.0), 0.0, k) for d in terms)
            np.testing.assert_allclose(leader.leader_signal(t, ks, ps, k),
                                       want + (0.4 if k == 0 else 0.0), rtol=1e-13, atol=1e-14)
            np.testing.assert_allclose(leader.leader_signal(t, kst, pst, k),
                                       _STEP_DERIVS[k](t, 2.0, 5.0, 0.7) - (k == 0),
                                       rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(("lead", "key"), [
    ({"kind": "spline"}, "leader.kind"),
    ({"kind": "sines", "terms": []}, "leader.terms"),
    ({"kind": "sines", "terms": [{"amplitude": 1, "omega": 1}] * 5}, "leader.terms"),
    ({"kind": "sines", "terms": [{"amplitude": "x", "omega": 1}]}, "leader.terms[0].amplitude"),
    ({"kind": "smooth_step", "height": 1, "t_step": 5, "tau": 0}, "leader.tau"),
    ({"kind": "smooth_step", "height": float("nan"), "t_step": 5, "tau": 1}, "leader.height"),
    ({"kind": "sine", "amplitude": 1.5, "omega": True}, "leader.omega"),
])
def test_pack_refuses_a_leader_outside_the_family_naming_the_key(lead, key):
    with pytest.raises(ValueError) as exc:
        leader_family.pack(lead)
    assert exc.value.args[0] == key


@pytest.mark.parametrize("choice", ["sines", "smooth_step"])
def test_engine_runs_each_leader_of_the_family(choice):
    """``leader=sines`` and ``leader=smooth_step`` (conf/leader/) run through the engine: the
    leader channel is the family's y_0 and the run records a status."""
    from stppc.config import loader
    from stppc.config.scenario import build_problem
    from stppc.engine.simulate import run_rk4

    cfg = loader.load([f"leader={choice}", "solver.t_end=1", "solver.sample_dt=0.05"])
    res = run_rk4(build_problem(cfg), parallel=False, progress=False)[0]
    kind, p = leader_family.pack(dict(cfg["leader"]))
    want = [leader.leader_signal(t, kind, p, 0) for t in res.t]
    np.testing.assert_allclose(res.channel("y_leader")[:, 0], want, rtol=1e-14, atol=1e-15)
    assert res.status in ("ok", "singular", "diverged")
