import numpy as np
import pytest
import sympy as sp

from stppc.model.performance import (
    barrier_partials,
    barrier_transform,
    performance_bound,
    shift_function,
)

pytestmark = [pytest.mark.unit]


def test_partials_against_sympy():
    z, T, pl, pu = sp.symbols("zeta T P_l P_u", real=True)
    s = pl * pu * z / ((pl + T * z) * (pu - T * z))
    exprs = [sp.lambdify((z, T, pl, pu), sp.diff(s, v)) for v in (z, pl, pu, T)]
    s_fn = sp.lambdify((z, T, pl, pu), s)
    rng = np.random.default_rng(1)
    for _ in range(200):
        P_l, P_u = rng.uniform(0.05, 10, size=2)
        Tv = rng.uniform(0, 1)
        # keep eta = T zeta strictly inside (-P_l, P_u)
        eta = rng.uniform(-0.95 * P_l, 0.95 * P_u)
        zeta = eta / Tv if Tv > 1e-3 else rng.uniform(-5, 5)
        got = barrier_partials(zeta, Tv, P_l, P_u)
        want = [f(zeta, Tv, P_l, P_u) for f in exprs]
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(barrier_transform(zeta, Tv, P_l, P_u), s_fn(zeta, Tv, P_l, P_u),
                                   rtol=1e-12)


def test_partials_finite_differences():
    rng = np.random.default_rng(2)
    for _ in range(50):
        P_l, P_u, Tv = rng.uniform(0.5, 3), rng.uniform(0.5, 3), rng.uniform(0.1, 1)
        zeta = rng.uniform(-0.4, 0.4) / Tv
        x = np.array([zeta, P_l, P_u, Tv])
        h = 1e-6
        fd = []
        for k in range(4):
            e = np.zeros(4)
            e[k] = h
            fp = barrier_transform((x + e)[0], (x + e)[3], (x + e)[1], (x + e)[2])
            fm = barrier_transform((x - e)[0], (x - e)[3], (x - e)[1], (x - e)[2])
            fd.append((fp - fm) / (2 * h))
        psi, psi_l, psi_u, psi_t = barrier_partials(zeta, Tv, P_l, P_u)
        np.testing.assert_allclose([psi, psi_l, psi_u, psi_t], fd, rtol=1e-5, atol=1e-7)


def test_shift_function_properties():
    t_a = 0.56
    assert shift_function(0.0, t_a) == (0.0, 0.0)
    assert shift_function(t_a, t_a) == (1.0, 0.0)
    assert shift_function(5.0, t_a) == (1.0, 0.0)
    ts = np.linspace(0, t_a, 500, endpoint=False)
    vals = np.array([shift_function(t, t_a)[0] for t in ts])
    assert np.all(np.diff(vals) > 0)
    np.testing.assert_allclose(shift_function(t_a * (1 - 1e-12), t_a)[0], 1.0, atol=1e-9)
    # derivative against finite differences
    for t in np.linspace(0.01, t_a - 0.01, 20):
        fd = (shift_function(t + 1e-7, t_a)[0] - shift_function(t - 1e-7, t_a)[0]) / 2e-7
        np.testing.assert_allclose(shift_function(t, t_a)[1], fd, rtol=1e-6)


@pytest.mark.parametrize("form", [0, 1, 2])
def test_performance_bound_properties(form):
    f0, finf, tb, a_f = 5.0, 0.05, 3.0, 5.0
    F0 = performance_bound(0.0, f0, finf, tb, form, a_f)[0]
    expected0 = {0: f0 + finf, 1: f0, 2: f0}[form]
    np.testing.assert_allclose(F0, expected0, rtol=1e-12)
    if form != 2:
        assert performance_bound(tb, f0, finf, tb, form, a_f) == (finf, 0.0)
        np.testing.assert_allclose(performance_bound(tb * (1 - 1e-9), f0, finf, tb, form, a_f)[0],
                                   finf, atol=1e-9)
    ts = np.linspace(0, tb, 400, endpoint=False)
    vals = np.array([performance_bound(t, f0, finf, tb, form, a_f)[0] for t in ts])
    assert np.all(np.diff(vals) <= 0)  # non-increasing (exp underflows to F_inf near T_b)
    early = ts < 0.8 * tb
    assert np.all(np.diff(vals[early]) < 0)  # strictly decreasing while it matters
    assert np.all(vals > finf - 1e-12)
    for t in np.linspace(0.05, tb - 0.05, 15):
        fd = (performance_bound(t + 1e-7, f0, finf, tb, form, a_f)[0]
              - performance_bound(t - 1e-7, f0, finf, tb, form, a_f)[0]) / 2e-7
        np.testing.assert_allclose(performance_bound(t, f0, finf, tb, form, a_f)[1], fd,
                                   rtol=1e-5, atol=1e-8)
