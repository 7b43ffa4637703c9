"""Equation tests of stppc/model/auxiliary.py (the auxiliary system of eq. 9, R5), derived
independently of the implementation: closed forms and identities of the top of the chain, the
exact solution of the linear chain, its rest state without saturation and its equilibrium under
a constant saturation error, and the compiled engine's chain and the cancellation of the
saturation error in Q_n' (eq. 64) at random states. No test integrates anything."""

import numpy as np
import pytest
import sympy as sp

from stppc.model import auxiliary
from tests.equation_support import (
    TIMES,
    VARIANTS,
    block,
    engine_eval,
    flow_derivative,
    module_values,
    random_state,
    reference,
    variant,
)

pytestmark = [pytest.mark.unit]

RNG_SEED = 99


def test_auxiliary_top_eq9_closed_form():
    """Eq. (9) top: L_{n+1} = (3/2 + 1/2 sign(v - u)) |v - u|,
    U_{n+1} = (3/2 - 1/2 sign(v - u)) |v - u|: (2e, e) for e = v - u > 0, (|e|, 2|e|) for
    e < 0, (0, 0) for e = 0."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(200):
        u = rng.uniform(-20, 17.5)
        v = u + rng.uniform(-100, 100)
        e = v - u
        want = ((1.5 + 0.5 * np.sign(e)) * abs(e), (1.5 - 0.5 * np.sign(e)) * abs(e))
        np.testing.assert_allclose(auxiliary.auxiliary_top(v, u), want, rtol=1e-14, atol=0)
    np.testing.assert_allclose(auxiliary.auxiliary_top(25.0, 17.5), (15.0, 7.5), rtol=1e-15)
    np.testing.assert_allclose(auxiliary.auxiliary_top(-26.0, -20.0), (6.0, 12.0), rtol=1e-15)
    assert auxiliary.auxiliary_top(3.0, 3.0) == (0.0, 0.0)


def test_auxiliary_top_eq9_difference_is_saturation_error_R5():
    """R5: L_{n+1} - U_{n+1} = v - u (the identity that cancels u - v in eq. 64) and
    L_{n+1} + U_{n+1} = 3 |v - u|, both non-negative, L >= U exactly when v >= u."""
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(300):
        v, u = rng.uniform(-80, 80, 2)
        lt, ut = auxiliary.auxiliary_top(v, u)
        np.testing.assert_allclose(lt - ut, v - u, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(lt + ut, 3 * abs(v - u), rtol=1e-13, atol=1e-13)
        assert lt >= 0 and ut >= 0
        assert (lt >= ut) == (v >= u)


def test_auxiliary_rate_eq9_closed_form():
    """Eq. (9) link: L_j' = -b_{j,l} L_j + L_{j+1} (same for U): partials -b and +1."""
    s, nxt, b = sp.symbols("L_j L_next b", real=True)
    rate = auxiliary.auxiliary_rate.py_func(s, nxt, b)
    assert sp.diff(rate, s) == -b and sp.diff(rate, nxt) == 1
    rng = np.random.default_rng(RNG_SEED + 2)
    for _ in range(200):
        a, nx, bb = rng.uniform(0, 10), rng.uniform(0, 30), rng.uniform(0.05, 3)
        np.testing.assert_allclose(auxiliary.auxiliary_rate(a, nx, bb), -bb * a + nx,
                                   rtol=1e-13, atol=1e-13)


def test_auxiliary_chain_eq9_exact_solution_for_constant_saturation_error():
    """Two-link chain (n = 2, algebraic top) from rest under a constant saturation error
    e = v - u > 0: L_3 = 2 e, L_2(t) = (2e/b_2)(1 - exp(-b_2 t)),
    L_1(t) = 2e/(b_1 b_2) (1 - exp(-b_1 t)) - 2e/(b_2 (b_1 - b_2)) (exp(-b_2 t) - exp(-b_1 t)).
    The code's rates must equal the exact derivatives (sympy) at every t."""
    t = sp.symbols("t", nonnegative=True)
    b1, b2, e = 0.5, 0.7, 3.2  # the paper's b = 0.5 and a second, different rate
    top = auxiliary.auxiliary_top(17.5 + e, 17.5)[0]
    np.testing.assert_allclose(top, 2 * e, rtol=1e-15)
    L2 = top / b2 * (1 - sp.exp(-b2 * t))
    L1 = (top / (b1 * b2) * (1 - sp.exp(-b1 * t))
          - top / (b2 * (b1 - b2)) * (sp.exp(-b2 * t) - sp.exp(-b1 * t)))
    assert abs(float(L1.subs(t, 0))) < 1e-14 and abs(float(L2.subs(t, 0))) < 1e-14
    fL1, fL2 = sp.lambdify(t, L1), sp.lambdify(t, L2)
    dL1, dL2 = sp.lambdify(t, sp.diff(L1, t)), sp.lambdify(t, sp.diff(L2, t))
    for tv in np.linspace(0, 20, 41):
        np.testing.assert_allclose(auxiliary.auxiliary_rate(fL2(tv), top, b2), dL2(tv),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(auxiliary.auxiliary_rate(fL1(tv), fL2(tv), b1), dL1(tv),
                                   rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fL1(200.0), top / (b1 * b2), rtol=1e-12)  # bounded widening


def test_auxiliary_chain_eq9_equilibrium_is_top_over_product_of_b():
    """Algebraic reading (R5): under a constant saturation error the chain rests at
    L_j = L_{j+1}/b_{j,l}, so L_1 = L_{n+1} / prod_j b_{j,l} (finite widening of P_l = F + L_1),
    same for U with b_{j,u}."""
    bl, bu = [0.5, 0.6, 0.7], [0.4, 0.3, 0.2]
    for v, u in [(40.0, 17.5), (-31.0, -20.0)]:
        lt, ut = auxiliary.auxiliary_top(v, u)
        L = [lt / np.prod(bl[j:]) for j in range(3)]
        U = [ut / np.prod(bu[j:]) for j in range(3)]
        for j in range(3):
            ln = L[j + 1] if j < 2 else lt
            un = U[j + 1] if j < 2 else ut
            np.testing.assert_allclose(auxiliary.auxiliary_rate(L[j], ln, bl[j]), 0.0,
                                       atol=1e-12 * lt)
            np.testing.assert_allclose(auxiliary.auxiliary_rate(U[j], un, bu[j]), 0.0,
                                       atol=1e-12 * ut)


def test_auxiliary_at_rest_without_saturation_eq9():
    """Without saturation (v = u) the top is 0 and the chain started at L_j(0) = U_j(0) = 0
    (eq. 9) has zero rates at every level: it stays at rest, P_l = P_u = F."""
    for v in (-19.9, 0.0, 3.7, 17.4):
        lt, ut = auxiliary.auxiliary_top(v, v)
        assert (lt, ut) == (0.0, 0.0)
        for b in (0.5, 0.7):
            assert auxiliary.auxiliary_rate(0.0, lt, b) == 0.0
            assert auxiliary.auxiliary_rate(0.0, ut, b) == 0.0


@pytest.mark.parametrize("name", ["generic", "integrated", "chain3"])
def test_kernel_auxiliary_at_rest_without_saturation(name):
    """The engine with effectively no input limits (conf/saturation/none.yaml) and
    L = U = 0: every auxiliary rate (and the integrated top's) is exactly 0, and the bounds it
    reports are -F and F (eq. 8)."""
    cfg = variant(name)
    cfg["saturation"].update(u_min=-1.0e9, u_max=1.0e9)
    n = cfg["plant"]["order"]
    rng = np.random.default_rng(RNG_SEED + 3)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        X[:, 4 * n - 1:] = 0.0
        chan, dX = engine_eval(cfg, t, X)
        assert np.all(chan["v"] == chan["u"])
        assert np.all(dX[:, 4 * n - 1:] == 0.0)
        ref = reference(cfg, t, X)
        np.testing.assert_allclose(chan["upper"], ref["F"], rtol=1e-14)
        np.testing.assert_allclose(chan["lower"], -ref["F"], rtol=1e-14)


@pytest.mark.parametrize("name", VARIANTS)
def test_kernel_auxiliary_chain_eq9_at_random_states(name):
    """The compiled right-hand side's L_j', U_j' (eq. 9 links with b_{j,l}, b_{j,u}), the
    top (algebraic: the signals of eq. 9 feed L_n', U_n'; integrated: they are the rates of
    the extra states, which feed L_n', U_n') and the bounds P_l = F + L_1, P_u = F + U_1
    (eq. 8) against tests/equation_support.py; aux=off (and the stand-in) gives zero rates."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    rng = np.random.default_rng(RNG_SEED + VARIANTS.index(name))
    saturated = 0
    for t in TIMES:
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        chan, dX = engine_eval(cfg, t, X)
        np.testing.assert_allclose(dX[:, 4 * n - 1:5 * n - 1], ref["dL"], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(dX[:, 5 * n - 1:6 * n - 1], ref["dU"], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(dX[:, 6 * n - 1], ref["dLt"], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(dX[:, 6 * n], ref["dUt"], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(chan["upper"], ref["Pu"], rtol=1e-13)
        np.testing.assert_allclose(chan["lower"], -ref["Pl"], rtol=1e-13)
        if cfg["controller"]["aux"]:
            np.testing.assert_allclose(block(chan, "L", n), X[:, 4 * n - 1:5 * n - 1], atol=0)
        else:
            assert np.all(dX[:, 4 * n - 1:] == 0.0)
        saturated += int(np.sum(chan["v"] != chan["u"]))
    assert saturated > 0  # the saturated branch of the top was exercised


@pytest.mark.parametrize("name", ["generic", "chain3", "integrated"])
def test_kernel_Qn_flow_eq64_saturation_error_cancels_with_algebraic_top(name):
    """Eq. (64): Q_n' = u + h_n + d_n - w_{n,f}' + L_n' - U_n' along the engine's flow
    (central difference of its Q_n channel). With the algebraic top (R5) L_n' - U_n' contains
    v - u, so Q_n' = v + h_n + d_n - w_{n,f}' - b_{n,l} L_n + b_{n,u} U_n: the loop sees the
    designed v even while the input saturates. With the integrated top it is u + ... +
    L_{n+1} - U_{n+1} (states) instead, and the saturation error stays."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    ctl = cfg["controller"]
    bln, bun = ctl["b_l"][n - 1], ctl["b_u"][n - 1]
    rng = np.random.default_rng(RNG_SEED + 64)
    seen_saturation = False
    for t in TIMES:
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        got = flow_derivative(cfg, t, X, f"Q_{n}")
        Ln, Un = X[:, 5 * n - 2], X[:, 6 * n - 2]
        common = ref["h"][:, n - 1] + ref["d"][:, n - 1] - ref["wdot"][:, n - 2] - bln * Ln + bun * Un
        if ctl["aux_top"] == "algebraic":
            want = ref["v"] + common
        else:
            want = ref["u"] + common + X[:, 6 * n - 1] - X[:, 6 * n]
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-4)
        seen_saturation |= bool(np.any(np.abs(ref["v"] - ref["u"]) > 1.0))
    assert seen_saturation


@pytest.mark.parametrize("name", ["generic", "integrated", "chain3", "aux_off"])
def test_kernel_runs_the_current_auxiliary_functions_eq9(name):
    """Stale-kernel guard: the engine's L_j', U_j' and top rates equal the auxiliary module's
    own functions (eq. 9) at the same random states (numba's cache of the engine is keyed on
    engine.py only, so a warm cache would keep an old auxiliary.py inlined)."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    rng = np.random.default_rng(RNG_SEED + 300)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        _, dX = engine_eval(cfg, t, X)
        mv = module_values(cfg, t, X)
        np.testing.assert_allclose(dX[:, 4 * n - 1:5 * n - 1], mv["dL"], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(dX[:, 5 * n - 1:6 * n - 1], mv["dU"], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(dX[:, 6 * n - 1], mv["dLt"], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(dX[:, 6 * n], mv["dUt"], rtol=1e-13, atol=1e-12)
