"""Equation tests of stppc/model/observer.py (composite disturbance observer, eqs. 18-20 and the
error dynamics eq. 30), derived independently of the implementation: closed forms from the
paper, the error dynamics in sympy with the implementation substituted, the exact exponential
convergence at rate k_d for a constant disturbance, and the compiled engine's observer values
and flow at random states against tests/equation_support.py."""

import math

import numpy as np
import pytest
import sympy as sp

from stppc.model import observer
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

RNG_SEED = 1818


def test_observer_estimate_eq18_closed_form():
    """Eq. (18): D_hat_j = k_d z_j - f_j."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(200):
        kd, z, f = rng.uniform(0.1, 80), rng.uniform(-5, 5), rng.uniform(-50, 50)
        np.testing.assert_allclose(observer.observer_estimate(kd, z, f), kd * z - f,
                                   rtol=1e-13, atol=1e-12)


def test_observer_rate_eq19_20_closed_form_and_signs():
    """Eqs. (19)-(20) with W_hat Phi = 0 (R7): f_j' = k_d (x_{j+1} + D_hat_j - w_{j,f}' +
    L_j' - U_j') (u for x_{j+1} when j = n); partials +k_d, +k_d, -k_d, +k_d, -k_d."""
    kd, drive, dh, wd, ld, ud = sp.symbols("k_d drive D_hat w_dot L_dot U_dot", real=True)
    rate = observer.observer_rate.py_func(kd, drive, dh, wd, ld, ud)
    assert [sp.diff(rate, s) for s in (drive, dh, wd, ld, ud)] == [kd, kd, -kd, kd, -kd]
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(200):
        a = rng.uniform(-20, 20, 5)
        k = rng.uniform(0.1, 80)
        np.testing.assert_allclose(observer.observer_rate(k, *a),
                                   k * (a[0] + a[1] - a[2] + a[3] - a[4]), rtol=1e-12, atol=1e-10)


def test_observer_error_dynamics_eq30_for_Q_base():
    """Eq. (30) with W_hat = 0: for z_j = Q_j = x_j - w_{j,f} + L_j - U_j (j >= 2, eq. 21),
    Q_j' = x_{j+1} + D_j - w_{j,f}' + L_j' - U_j', and the code's f_j' gives
    D_hat_j' = k_d Q_j' - f_j' = k_d (D_j - D_hat_j), i.e. D_tilde' = D' - k_d D_tilde."""
    kd, x_next, D, dh, wd, ld, ud = sp.symbols("k_d x_next D D_hat w_dot L_dot U_dot", real=True)
    q_dot = x_next + D - wd + ld - ud
    dhat_dot = kd * q_dot - observer.observer_rate.py_func(kd, x_next, dh, wd, ld, ud)
    assert sp.expand(dhat_dot - kd * (D - dh)) == 0


def test_observer_error_dynamics_eq30_for_state_base_j1():
    """R8 default (observer_base=state) for j = 1: z_1 = x_1, x_1' = x_2 + D_1 and
    f_1' = k_d (x_2 + D_hat_1) (no w, L, U terms) gives the same D_hat_1' = k_d (D_1 - D_hat_1)."""
    kd, x2, D, dh = sp.symbols("k_d x_2 D D_hat", real=True)
    dhat_dot = kd * (x2 + D) - observer.observer_rate.py_func(kd, x2, dh, 0, 0, 0)
    assert sp.expand(dhat_dot - kd * (D - dh)) == 0


@pytest.mark.timeout(20)
@pytest.mark.parametrize("kd", [30.0, 50.0, 7.5])
def test_observer_converges_at_rate_kd_for_constant_disturbance(kd):
    """A constant disturbance D on x' = u + D, observed with eqs. (18)-(20) (z = x,
    D_hat(0) = 0): D_tilde(t) = D exp(-k_d t) exactly. Fixed-step RK4 of the observer alone
    (600 steps over 3/k_d, guarded by a 20 s time limit) must match the exponential to 1e-7
    relative, and the decay rate fitted from the last samples must be k_d to 1e-6."""
    D, u = 0.73, -1.9
    dt = 3.0 / kd / 600
    x, f = 0.4, kd * 0.4  # D_hat(0) = k_d x - f = 0

    def rhs(x, f):
        dh = observer.observer_estimate(kd, x, f)
        return u + D, observer.observer_rate(kd, u, dh, 0.0, 0.0, 0.0)

    errs = []
    for k in range(601):
        errs.append(D - observer.observer_estimate(kd, x, f))
        if k == 600:
            break
        k1 = rhs(x, f)
        k2 = rhs(x + dt / 2 * k1[0], f + dt / 2 * k1[1])
        k3 = rhs(x + dt / 2 * k2[0], f + dt / 2 * k2[1])
        k4 = rhs(x + dt * k3[0], f + dt * k3[1])
        x += dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        f += dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    t = np.arange(601) * dt
    errs = np.array(errs)
    np.testing.assert_allclose(errs, D * np.exp(-kd * t), rtol=1e-7, atol=1e-12)
    rate = -(math.log(errs[-1]) - math.log(errs[-101])) / (t[-1] - t[-101])
    np.testing.assert_allclose(rate, kd, rtol=1e-6)


# --------------------------------------------------------------------------- engine
@pytest.mark.parametrize("name", VARIANTS)
def test_kernel_observer_eq18_20_at_random_states(name):
    """The compiled right-hand side's D_hat_j (eq. 18; z_1 = x_1 or Q_1 by observer_base,
    z_j = Q_j), f_j' (eqs. 19-20 with the filter rate w_{j,f}' and the auxiliary rates
    L_j', U_j' of the same level, u for j = n) and the composite disturbance it records
    (h_j + d_j, plus (g_u - 1) u for j = n, R12) against the paper's equations written out in
    tests/equation_support.py; observer=off (and the stand-in) gives D_hat = 0, f' = 0."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    rng = np.random.default_rng(RNG_SEED + VARIANTS.index(name))
    for t in TIMES:
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        chan, dX = engine_eval(cfg, t, X)
        np.testing.assert_allclose(block(chan, "d_hat", n), ref["dhat"], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(block(chan, "d_true", n), ref["d_true"], rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(dX[:, 2 * n - 1:3 * n - 1], ref["df"], rtol=1e-10, atol=1e-6)
        if not cfg["controller"]["observer"]:
            assert np.all(block(chan, "d_hat", n) == 0.0)
            assert np.all(dX[:, 2 * n - 1:3 * n - 1] == 0.0)


@pytest.mark.parametrize("name", ["paper", "generic", "chain3", "inertia2", "integrated",
                                  "beta_half"])
def test_kernel_observer_error_dynamics_eq30_along_flow(name):
    """Along the engine's own flow (central difference of its D_hat channels), every level
    obeys eq. (30) with W_hat = 0: D_hat_j' = k_d (D_j - D_hat_j) with D_j the composite
    disturbance h_j + d_j (+ (g_u - 1) u at j = n, R12), for the state base of j = 1 (R8)."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    kd = np.asarray(cfg["controller"]["k_d"], dtype=float)
    rng = np.random.default_rng(RNG_SEED + 30)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        for j in range(n):
            got = flow_derivative(cfg, t, X, f"d_hat_{j + 1}")
            want = kd[j] * (ref["d_true"][:, j] - ref["dhat"][:, j])
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5 * kd[j])


def test_kernel_barrier_base_j1_is_not_the_disturbance_observer_R8():
    """R8 alternative observer_base=barrier: z_1 = Q_1 = s with the literal
    f_1' = k_d (x_2 + D_hat_1 + L_1' - U_1'), so along the flow D_hat_1' = k_d (Q_1' - x_2 -
    D_hat_1 - L_1' + U_1'), which is not k_d (D_1 - D_hat_1) (Q_1 = s is not x_1 - w + L - U)."""
    cfg = variant("barrier_base")
    kd1 = cfg["controller"]["k_d"][0]
    rng = np.random.default_rng(RNG_SEED + 31)
    for t in (0.13, 0.41, 1.7):
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        got = flow_derivative(cfg, t, X, "d_hat_1")
        q1dot = flow_derivative(cfg, t, X, "Q_1")
        want = kd1 * (q1dot - X[:, 1] - ref["dhat"][:, 0] - ref["dL"][:, 0] + ref["dU"][:, 0])
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-4)
        state_form = kd1 * (ref["d_true"][:, 0] - ref["dhat"][:, 0])
        assert np.max(np.abs(got - state_form)) > 1e-3 * (1 + np.max(np.abs(state_form)))


@pytest.mark.parametrize("name", ["generic", "barrier_base", "chain3", "inertia2",
                                  "observer_off"])
def test_kernel_runs_the_current_observer_functions_eq18_20(name):
    """Stale-kernel guard: the engine's D_hat_j and f_j' equal the observer module's own
    functions (eqs. 18-20) at the same random states (numba's cache of the engine is keyed on
    engine.py only, so a warm cache would keep an old observer.py inlined)."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    rng = np.random.default_rng(RNG_SEED + 200)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        chan, dX = engine_eval(cfg, t, X)
        mv = module_values(cfg, t, X)
        np.testing.assert_allclose(block(chan, "d_hat", n), mv["dhat"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dX[:, 2 * n - 1:3 * n - 1], mv["df"], rtol=1e-12, atol=1e-9)
