"""Equation tests of stppc/designs/baseline.py (the stand-in for ref. [30], reconstruction.md "The
baseline stand-in", A15), derived independently of the implementation: the prescribed-time
bound and its derivative against sympy and finite differences, the sig function, the known
closed-form settling time of the predefined-time term, the actuator fault, and the compiled
engine's stand-in (fixed bounds, no observer, predefined-time terms, fault) at random states."""

import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import quad

from stppc.designs import baseline
from tests.equation_support import (
    TIMES,
    block,
    engine_eval,
    module_values,
    random_state,
    reference,
    variant,
)

pytestmark = [pytest.mark.unit]

RNG_SEED = 30


_t, _f0, _finf, _tp, _k = sp.symbols("t F_0 F_inf T_p kappa", positive=True)
_FP = (_f0 - _finf) * (1 - _t / _tp) ** _k + _finf
_FP_FN = sp.lambdify((_t, _f0, _finf, _tp, _k), _FP)
_DFP_FN = sp.lambdify((_t, _f0, _finf, _tp, _k), sp.diff(_FP, _t))


def test_prescribed_time_bound_and_derivative_against_sympy():
    """Practical prescribed-time bound of the stand-in,
    F_p = (F_0 - F_inf)(1 - t/T_p)^kappa + F_inf on [0, T_p), and its derivative against
    sympy at random parameters (kappa in [1, 4])."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(300):
        finf = rng.uniform(0.01, 1)
        f0 = finf + rng.uniform(0.1, 10)
        tp, k = rng.uniform(0.5, 6), rng.uniform(1.0, 4.0)
        t = rng.uniform(0, tp * 0.999)
        F, Fd = baseline.prescribed_time_bound(t, f0, finf, tp, k)
        np.testing.assert_allclose(F, _FP_FN(t, f0, finf, tp, k), rtol=1e-12)
        np.testing.assert_allclose(Fd, _DFP_FN(t, f0, finf, tp, k), rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("kappa", [1.5, 2.0, 3.0])
def test_prescribed_time_bound_derivative_finite_differences(kappa):
    """The F' the code returns is dF/dt of the F it returns (central differences)."""
    f0, finf, tp = 5.0, 0.05, 3.0
    for t in np.linspace(0.01, tp - 0.01, 25):
        h = 1e-6
        fd = (baseline.prescribed_time_bound(t + h, f0, finf, tp, kappa)[0]
              - baseline.prescribed_time_bound(t - h, f0, finf, tp, kappa)[0]) / (2 * h)
        np.testing.assert_allclose(baseline.prescribed_time_bound(t, f0, finf, tp, kappa)[1],
                                   fd, rtol=1e-7, atol=1e-9)


def test_prescribed_time_bound_endpoints_and_monotone():
    """F_p(0) = F_0, F_p = F_inf with F_p' = 0 from T_p on, continuous at T_p (and F_p' -> 0
    there for kappa > 1), strictly decreasing on [0, T_p)."""
    f0, finf, tp, k = 5.0, 0.05, 3.0, 2.0
    np.testing.assert_allclose(baseline.prescribed_time_bound(0.0, f0, finf, tp, k),
                               (f0, -(f0 - finf) * k / tp), rtol=1e-14)
    assert baseline.prescribed_time_bound(tp, f0, finf, tp, k) == (finf, 0.0)
    assert baseline.prescribed_time_bound(7.0, f0, finf, tp, k) == (finf, 0.0)
    F, Fd = baseline.prescribed_time_bound(tp * (1 - 1e-9), f0, finf, tp, k)
    np.testing.assert_allclose(F, finf, atol=1e-12)
    np.testing.assert_allclose(Fd, 0.0, atol=1e-8)
    vals = [baseline.prescribed_time_bound(t, f0, finf, tp, k)[0]
            for t in np.linspace(0, tp, 200, endpoint=False)]
    assert np.all(np.diff(vals) < 0)


def test_sig_function_closed_form():
    """sig^a(x) = |x|^a sign(x): odd, sig^a(0) = 0, sig^1(x) = x, against numpy."""
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(200):
        x, a = rng.uniform(-10, 10), rng.uniform(0.05, 2.5)
        np.testing.assert_allclose(baseline.sig(x, a), np.sign(x) * abs(x) ** a, rtol=1e-13)
        np.testing.assert_allclose(baseline.sig(-x, a), -baseline.sig(x, a), rtol=1e-15)
        np.testing.assert_allclose(baseline.sig(x, 1.0), x, rtol=1e-15)
    assert baseline.sig(0.0, 0.5) == 0.0


def test_predefined_time_term_closed_form():
    """Predefined-time term -(pi/(g T_p)) (sig^(1-g)(Q) + sig^(1+g)(Q)): against numpy at
    random Q, g, T_p; negative for Q > 0 (stabilising), odd in Q."""
    rng = np.random.default_rng(RNG_SEED + 2)
    for _ in range(200):
        q, g, tp = rng.uniform(-5, 5), rng.uniform(0.05, 0.95), rng.uniform(0.5, 6)
        want = -(math.pi / (g * tp)) * (np.sign(q) * abs(q) ** (1 - g)
                                        + np.sign(q) * abs(q) ** (1 + g))
        np.testing.assert_allclose(baseline.predefined_time_term(q, g, tp), want, rtol=1e-12)
        assert np.sign(baseline.predefined_time_term(q, g, tp)) == -np.sign(q)
    np.testing.assert_allclose(baseline.predefined_time_term(1.0, 0.5, 3.0),
                               -2 * math.pi / 1.5, rtol=1e-15)


@pytest.mark.timeout(20)
@pytest.mark.parametrize("g", [0.3, 0.5, 0.8])
def test_predefined_time_term_settling_time_closed_form(g):
    """Known closed form: the scalar system Q' = -(pi/(g T_p))(sig^(1-g)(Q) + sig^(1+g)(Q))
    reaches 0 from Q_0 at t = int_0^Q0 dQ / |Q'| = (T_p/pi) arctan(Q_0^g) < T_p/2 for every
    Q_0 (predefined time). The quadrature of the code's term must match it to 1e-8."""
    tp = 3.0
    for q0 in (0.01, 0.3, 1.0, 4.0, 50.0):
        got, _ = quad(lambda q: -1.0 / baseline.predefined_time_term(q, g, tp), 0.0, q0,
                      epsabs=1e-13, epsrel=1e-11, limit=200)
        np.testing.assert_allclose(got, tp / math.pi * math.atan(q0**g), rtol=1e-8)
        assert got < tp / 2


def test_actuator_fault_closed_form():
    """Fault model u_applied = rho sat(v) + u_bar; healthy (rho = 1, u_bar = 0) is identity."""
    rng = np.random.default_rng(RNG_SEED + 3)
    for _ in range(100):
        u, rho, ub = rng.uniform(-20, 20), rng.uniform(0.1, 1.0), rng.uniform(-3, 3)
        np.testing.assert_allclose(baseline.actuator_fault(u, rho, ub), rho * u + ub, rtol=1e-14,
                                   atol=1e-14)
        assert baseline.actuator_fault(u, 1.0, 0.0) == u


def test_kernel_stand_in_at_random_states():
    """The compiled right-hand side with controller=ptftc: fixed bounds P_l = P_u = F_p
    (prescribed-time bound, no auxiliary system), T = 1, D_hat = 0, every alpha_j and v with
    the predefined-time term added, u = rho sat(v) + u_bar (faulted actuator), against
    tests/equation_support.py."""
    cfg = variant("ptftc")
    n = cfg["plant"]["order"]
    ctl = cfg["controller"]
    rng = np.random.default_rng(RNG_SEED + 4)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        chan, dX = engine_eval(cfg, t, X)
        F, _ = baseline.prescribed_time_bound(t, ctl["F_0"], ctl["F_inf"], ctl["T_p"],
                                              ctl["kappa"])
        want_F = ((ctl["F_0"] - ctl["F_inf"]) * max(0.0, 1 - t / ctl["T_p"]) ** ctl["kappa"]
                  + ctl["F_inf"])
        np.testing.assert_allclose(chan["F"], want_F, rtol=1e-13)
        np.testing.assert_allclose(F, want_F, rtol=1e-13)
        np.testing.assert_allclose(chan["upper"], want_F, rtol=1e-13)
        np.testing.assert_allclose(chan["lower"], -want_F, rtol=1e-13)
        np.testing.assert_allclose(chan["T"], 1.0, atol=0)
        assert np.all(block(chan, "d_hat", n) == 0.0)
        np.testing.assert_allclose(block(chan, "alpha", n), ref["alpha"], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(chan["u"], ref["u"], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(dX[:, n - 1], ref["dx"][:, n - 1], rtol=1e-12, atol=1e-12)
        assert np.all(dX[:, 4 * n - 1:] == 0.0)


def test_kernel_stand_in_bound_derivative_enters_alpha_1():
    """The stand-in's alpha_1 (eq. 40 plus the predefined-time term) uses the prescribed-time
    F_p' in its psi_l, psi_u terms: the engine's alpha_1 minus the STPPC terms computed with
    F_p' from sympy is exactly the predefined-time term of Q_1."""
    cfg = variant("ptftc")
    ctl = cfg["controller"]
    rng = np.random.default_rng(RNG_SEED + 5)
    for t in (0.13, 0.41, 1.7):
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        chan, _ = engine_eval(cfg, t, X)
        Fd = _DFP_FN(t, ctl["F_0"], ctl["F_inf"], ctl["T_p"], ctl["kappa"])
        pd = ref["psi"] * ref["delta"]
        q1, th1 = ref["Q"][:, 0], X[:, 5]
        r1, c1 = ctl["r"][0], ctl["c"][0]
        stppc_part = (-q1 * th1 / (2 * r1**2 * pd) - c1 * q1 - ref["psi_l"] / pd * Fd
                      - ref["psi_u"] / pd * Fd - 1.5 * q1)
        g, tp = ctl["g_pt"], ctl["T_p"]
        pt = -(math.pi / (g * tp)) * (np.sign(q1) * np.abs(q1) ** (1 - g)
                                      + np.sign(q1) * np.abs(q1) ** (1 + g))
        np.testing.assert_allclose(chan["alpha_1"], stppc_part + pt, rtol=1e-10, atol=1e-9)


def test_kernel_runs_the_current_baseline_functions():
    """Stale-kernel guard: the engine's stand-in F_p, alpha_j (with the predefined-time term)
    and faulted u equal the baseline module's own functions at the same random states
    (numba's cache of the engine is keyed on engine.py only)."""
    cfg = variant("ptftc")
    n = cfg["plant"]["order"]
    rng = np.random.default_rng(RNG_SEED + 400)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        chan, _ = engine_eval(cfg, t, X)
        mv = module_values(cfg, t, X)
        np.testing.assert_allclose(chan["F"], mv["F"], rtol=1e-14)
        np.testing.assert_allclose(block(chan, "alpha", n), mv["alpha"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(chan["u"], mv["u"], rtol=1e-14, atol=1e-14)
