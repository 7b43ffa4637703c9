"""Equation tests of stppc/model/controller.py (eqs. 2, 21, 22, 40, 41, 56, 57, 71, 72), derived
independently of the implementation: closed forms written from the paper, the Lyapunov
cancellations of the stability proof (eqs. 39 -> 42 -> 45, 55 -> 58, 70 -> 73) done in sympy
with the implementation substituted, and the compiled engine's values at random states against
the numpy reference of tests/equation_support.py. No test integrates anything."""

import numpy as np
import pytest
import sympy as sp

from stppc.config.scenario import build_problem
from stppc.engine import kernel as engine
from stppc.model import controller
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

RNG_SEED = 20250816


def _rational(expr):
    """The expanded expression with float literals (1.5, 2.0) made exact rationals."""
    return sp.nsimplify(sp.expand(expr), rational=True)


# --------------------------------------------------------------------------- eq. (2)
def test_saturation_eq2_asymmetric_limits():
    """Eq. (2): u = u_max for v > u_max, u_min for v < u_min, v in between (u_min < 0 < u_max,
    asymmetric)."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(300):
        u_min, u_max = -rng.uniform(0.1, 30), rng.uniform(0.1, 30)
        v = rng.uniform(-60, 60)
        want = u_max if v > u_max else (max(v, u_min))
        assert controller.saturation(v, u_min, u_max) == want
    assert controller.saturation(17.5, -20.0, 17.5) == 17.5
    assert controller.saturation(-20.0, -20.0, 17.5) == -20.0
    assert controller.saturation(17.5000001, -20.0, 17.5) == 17.5
    assert controller.saturation(-20.0000001, -20.0, 17.5) == -20.0
    assert controller.saturation(3.25, -20.0, 17.5) == 3.25
    # a dense grid across both limits, including values within 0.1% inside them
    for u_min, u_max in ((-20.0, 17.5), (-3.0, 9.0)):
        grid = np.concatenate([np.linspace(1.2 * u_min, 1.2 * u_max, 2001),
                               [u_max * (1 - 1e-3), u_min * (1 - 1e-3), u_max * (1 + 1e-9),
                                u_min * (1 + 1e-9)]])
        got = np.array([controller.saturation(v, u_min, u_max) for v in grid])
        np.testing.assert_array_equal(got, np.clip(grid, u_min, u_max))


# --------------------------------------------------------------------------- eq. (21)
def test_error_coordinate_eq21_signs_and_unit_partials():
    """Eq. (21): Q_j = x_j - w_{j,f} + L_j - U_j; the partials are exactly +1, -1, +1, -1."""
    x, w, lj, uj = sp.symbols("x w L U", real=True)
    q = controller.error_coordinate.py_func(x, w, lj, uj)
    assert [sp.diff(q, s) for s in (x, w, lj, uj)] == [1, -1, 1, -1]
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(100):
        a = rng.uniform(-5, 5, 4)
        np.testing.assert_allclose(controller.error_coordinate(*a), a[0] - a[1] + a[2] - a[3],
                                   rtol=1e-14, atol=1e-14)


# --------------------------------------------------------------------------- eq. (22)
@pytest.mark.parametrize("beta", [1.0, 0.5])
def test_dsc_filter_eq22_unit_dc_gain_and_time_constant(beta):
    """Eq. (22) as read in R6, ``tau beta w' = alpha - w``: the exact solution for a constant
    input, ``w(t) = alpha + (w0 - alpha) exp(-t / (tau beta))``, has the rate the code gives at
    every t; the filter rests at w = alpha (unit DC gain, so e_j = w_{j,f} - alpha_{j-1} of
    eq. 23 decays as e' = -e/(tau beta), eq. 24 with alpha constant)."""
    tau = 0.002
    tc = tau * beta
    rng = np.random.default_rng(RNG_SEED + 2)
    for _ in range(20):
        alpha, w0 = rng.uniform(-50, 50, 2)
        for t in np.linspace(0.0, 5 * tc, 11):
            w = alpha + (w0 - alpha) * np.exp(-t / tc)
            wdot = -(w0 - alpha) / tc * np.exp(-t / tc)
            np.testing.assert_allclose(controller.dsc_filter_rate(alpha, w, tau, beta), wdot,
                                       rtol=1e-12, atol=1e-9)
        assert controller.dsc_filter_rate(alpha, alpha, tau, beta) == 0.0
        e = w0 - alpha  # filtering error, eq. (23)
        np.testing.assert_allclose(controller.dsc_filter_rate(alpha, w0, tau, beta), -e / tc,
                                   rtol=1e-12)


# --------------------------------------------------------------------------- eq. (40)
def _alpha1_paper(q1, th, r, psi, dl, dh, c, pl, pu, pt, fd, bl, bu, l1, u1, td, placement):
    """Eq. (40) written out from the paper (R9 for the placement of the theta term)."""
    pd = psi * dl
    if placement == 0:
        theta_term = q1 * th / (2 * r**2 * pd)
    else:
        theta_term = pd * q1 * th / (2 * r**2)
    return (-theta_term - dh - c * q1 - pl / pd * (fd - bl * l1) - pu / pd * (fd - bu * u1)
            - pt / pd * td - 3 / 2 * q1)


@pytest.mark.parametrize("placement", [0, 1], ids=["divided", "multiplied"])
def test_alpha_1_eq40_closed_form(placement):
    """Eq. (40), both placements of the theta term (theta_placement=divided|multiplied), at
    random arguments against the paper's expression written out in numpy."""
    rng = np.random.default_rng(RNG_SEED + 3 + placement)
    for _ in range(300):
        q1, dh, fd, td = rng.uniform(-3, 3, 4)
        th, l1, u1 = rng.uniform(0, 4, 3)
        r, psi, dl, c, bl, bu = rng.uniform(0.3, 3, 6)
        pl, pu, pt = rng.uniform(-2, 2, 3)
        args = (q1, th, r, psi, dl, dh, c, pl, pu, pt, fd, bl, bu, l1, u1, td)
        np.testing.assert_allclose(controller.virtual_control_first(*args, placement),
                                   _alpha1_paper(*args, placement), rtol=1e-12, atol=1e-12)


_S1 = sp.symbols("Q1 Q2 e2 D Dh theta thh r psi Delta c psil psiu psit Fd bl bu L1 U1 Td "
                 "gamma sigma kd", real=True)


def _step1_lyapunov(placement, form=0):
    """V_1' of eq. (39) (the terms that depend on the design) with the code's alpha_1 and
    adaptive law substituted, and the symbols."""
    (Q1, Q2, e2, D, Dh, th, thh, r, psi, dl, c, pl, pu, pt, fd, bl, bu, l1, u1, td, gam, sgm,
     kd) = _S1
    a1 = controller.virtual_control_first.py_func(Q1, thh, r, psi, dl, Dh, c, pl, pu, pt, fd,
                                                  bl, bu, l1, u1, td, placement)
    thdot = controller.adaptive_rate.py_func(Q1, thh, gam, sgm, r, form)
    pd = psi * dl
    v39 = (Q1 * pd * (Q1 * th / (2 * r**2 * pd) + a1 + Q2 + e2 + D)
           + pl * Q1 * (fd - bl * l1) + pu * Q1 * (fd - bu * u1) + pt * td * Q1
           - (th - thh) * thdot / gam - kd * (D - Dh) ** 2)
    return v39


def test_alpha_1_eq40_and_law_eq41_cancel_theta_and_bound_terms_of_eq39_giving_eq42():
    """Substituting alpha_1 (eq. 40, theta divided by psi Delta) and the adaptive law (41)
    into V_1' of eq. (39) cancels the theta bound Q_1^2 theta/(2 r^2) of eq. (37) and the
    psi_l, psi_u, psi_T feedforward terms exactly, leaving eq. (42):
    ``-c psi Delta Q_1^2 + psi Delta Q_1 (D_tilde + Q_2 + e_2) + (sigma/gamma) theta_tilde
    theta_hat - (3/2) psi Delta Q_1^2 - k_d D_tilde^2``."""
    (Q1, Q2, e2, D, Dh, th, thh, _r, psi, dl, c, *_rest) = _S1
    gam, sgm, kd = _S1[-3:]
    pd = psi * dl
    v42 = (-c * pd * Q1**2 + pd * Q1 * ((D - Dh) + Q2 + e2)
           + sgm / gam * (th - thh) * thh - sp.Rational(3, 2) * pd * Q1**2 - kd * (D - Dh) ** 2)
    assert _rational(_step1_lyapunov(0) - v42) == 0


def test_alpha_1_eq40_closes_young_bounds_eq43_to_eq45_exactly():
    """With the code's alpha_1 and law (41), the gap between V_1' and the bound of eq. (45)
    (before the choice of k_d, tau) is exactly the sum of squares the Young inequalities (43)
    drop: ``1/2 psi Delta [(Q_1 - e_2)^2 + (Q_1 - D_tilde)^2 + (Q_1 - Q_2)^2] + sigma/(2 gamma)
    theta_hat^2``. This is where the factor 3/2 of eq. (40) is used up exactly: a 3/2 changed
    by 1% leaves a Q_1^2 term."""
    (Q1, Q2, e2, D, Dh, th, thh, _r, psi, dl, c, *_rest) = _S1
    gam, sgm, kd = _S1[-3:]
    pd = psi * dl
    Dt = D - Dh
    bound45 = (-c * pd * Q1**2 + pd / 2 * (e2**2 + Dt**2 + Q2**2)
               + sgm / (2 * gam) * (th**2 - (th - thh) ** 2) - kd * Dt**2)
    squares = (pd / 2 * ((Q1 - e2) ** 2 + (Q1 - Dt) ** 2 + (Q1 - Q2) ** 2)
               + sgm / (2 * gam) * thh**2)
    assert _rational(bound45 - _step1_lyapunov(0) - squares) == 0


def test_alpha_1_multiplied_placement_leaves_theta_residual_in_eq42():
    """R9: with theta_placement=multiplied the theta terms of eqs. (39) and (41) do not cancel;
    the residual against eq. (42) is exactly ``Q_1^2 theta_hat (1 - (psi Delta)^2)/(2 r^2)``
    (zero only when psi Delta = 1)."""
    (Q1, Q2, e2, D, Dh, th, thh, r, psi, dl, c, *_rest) = _S1
    gam, sgm, kd = _S1[-3:]
    pd = psi * dl
    v42 = (-c * pd * Q1**2 + pd * Q1 * ((D - Dh) + Q2 + e2)
           + sgm / gam * (th - thh) * thh - sp.Rational(3, 2) * pd * Q1**2 - kd * (D - Dh) ** 2)
    resid = Q1**2 * thh * (1 - pd**2) / (2 * r**2)
    assert _rational(_step1_lyapunov(1) - v42 - resid) == 0


# --------------------------------------------------------------------------- eqs. (41), (57), (72)
def test_adaptive_laws_eq41_57_72_closed_forms_and_equilibria():
    """Adaptive laws: sigma_outside ``gamma Q^2/(2 r^2) - sigma theta`` (R10 default, rests at
    theta = gamma Q^2/(2 r^2 sigma)) and sigma_inside ``gamma (Q^2/(2 r^2) - sigma theta)``
    (rests at Q^2/(2 r^2 sigma)); both are linear in theta with slope -sigma, -gamma sigma."""
    rng = np.random.default_rng(RNG_SEED + 5)
    for _ in range(200):
        q, th = rng.uniform(-3, 3), rng.uniform(0, 5)
        gam, sgm, r = rng.uniform(0.5, 30), rng.uniform(0.5, 30), rng.uniform(0.3, 3)
        np.testing.assert_allclose(controller.adaptive_rate(q, th, gam, sgm, r, 0),
                                   gam * q * q / (2 * r * r) - sgm * th, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(controller.adaptive_rate(q, th, gam, sgm, r, 1),
                                   gam * (q * q / (2 * r * r) - sgm * th), rtol=1e-12, atol=1e-12)
        eq0 = gam * q * q / (2 * r * r * sgm)
        eq1 = q * q / (2 * r * r * sgm)
        np.testing.assert_allclose(controller.adaptive_rate(q, eq0, gam, sgm, r, 0), 0.0,
                                   atol=1e-10 * (1 + gam * q * q))
        np.testing.assert_allclose(controller.adaptive_rate(q, eq1, gam, sgm, r, 1), 0.0,
                                   atol=1e-10 * (1 + gam * q * q))


def test_sigma_inside_form_turns_sigma_over_gamma_of_eq42_into_sigma():
    """R10: with adaptive_form=sigma_inside the theta bound still cancels, but the leakage term
    of eq. (42) becomes ``sigma theta_tilde theta_hat`` instead of ``(sigma/gamma) theta_tilde
    theta_hat`` (the grouping the paper's eq. 42 does not show)."""
    (Q1, Q2, e2, D, Dh, th, thh, _r, psi, dl, c, *_rest) = _S1
    sgm, kd = _S1[-2:]
    pd = psi * dl
    v42_inside = (-c * pd * Q1**2 + pd * Q1 * ((D - Dh) + Q2 + e2)
                  + sgm * (th - thh) * thh - sp.Rational(3, 2) * pd * Q1**2
                  - kd * (D - Dh) ** 2)
    assert _rational(_step1_lyapunov(0, form=1) - v42_inside) == 0


# --------------------------------------------------------------------------- eqs. (56), (71)
_SJ = sp.symbols("Qj Qn1 e D Dh theta thh r c gamma sigma kd", real=True)


def test_alpha_j_eq56_and_law_eq57_cancel_eq55_giving_eq58():
    """Step j (2 <= j <= n-1): substituting alpha_j (eq. 56) and law (57) into V_j' of
    eq. (55), ``Q_j (Q_j theta/(2 r^2) + Q_{j+1} + alpha_j + e_{j+1} + D_j) - theta_tilde
    theta_hat'/gamma - k_d D_tilde^2``, gives eq. (58): ``-c Q_j^2 + Q_j (D_tilde + Q_{j+1} +
    e_{j+1}) - (3/2) Q_j^2 + (sigma/gamma) theta_tilde theta_hat - k_d D_tilde^2``."""
    Q, Qn, e, D, Dh, th, thh, r, c, gam, sgm, kd = _SJ
    a = controller.virtual_control.py_func(Q, thh, r, Dh, c)
    thdot = controller.adaptive_rate.py_func(Q, thh, gam, sgm, r, 0)
    v55 = (Q * (Q * th / (2 * r**2) + Qn + a + e + D) - (th - thh) * thdot / gam
           - kd * (D - Dh) ** 2)
    v58 = (-c * Q**2 + Q * ((D - Dh) + Qn + e) - sp.Rational(3, 2) * Q**2
           + sgm / gam * (th - thh) * thh - kd * (D - Dh) ** 2)
    assert _rational(v55 - v58) == 0
    # and the Young inequalities (59) close it with the three halves used up exactly
    bound = (-c * Q**2 + ((D - Dh) ** 2 + Qn**2 + e**2) / 2
             + sgm / (2 * gam) * (th**2 - (th - thh) ** 2) - kd * (D - Dh) ** 2)
    squares = ((Q - Qn) ** 2 + (Q - (D - Dh)) ** 2 + (Q - e) ** 2) / 2 + sgm / (2 * gam) * thh**2
    assert _rational(bound - v55 - squares) == 0


def test_control_law_eq71_and_law_eq72_cancel_eq70_giving_eq73():
    """Step n: substituting v (eq. 71, acting as u: the algebraic aux top makes the loop see v,
    R5/R11) and law (72) into eq. (70), ``Q_n (u + Q_n theta/(2 r^2) + D_n) - theta_tilde
    theta_hat'/gamma - k_d D_tilde^2``, gives eq. (73): ``-c Q_n^2 + Q_n D_tilde + (sigma/gamma)
    theta_tilde theta_hat - (1/2) Q_n^2 - k_d D_tilde^2``, closed by eq. (74) exactly."""
    Q, _Qn, _e, D, Dh, th, thh, r, c, gam, sgm, kd = _SJ
    v = controller.control_law.py_func(Q, thh, r, Dh, c)
    thdot = controller.adaptive_rate.py_func(Q, thh, gam, sgm, r, 0)
    v70 = Q * (v + Q * th / (2 * r**2) + D) - (th - thh) * thdot / gam - kd * (D - Dh) ** 2
    v73 = (-c * Q**2 + Q * (D - Dh) + sgm / gam * (th - thh) * thh - sp.Rational(1, 2) * Q**2
           - kd * (D - Dh) ** 2)
    assert _rational(v70 - v73) == 0
    bound75 = (-c * Q**2 - (kd - sp.Rational(1, 2)) * (D - Dh) ** 2
               + sgm / (2 * gam) * (th**2 - (th - thh) ** 2))
    squares = (Q - (D - Dh)) ** 2 / 2 + sgm / (2 * gam) * thh**2
    assert _rational(bound75 - v70 - squares) == 0


def test_virtual_control_eq56_and_control_law_eq71_closed_forms():
    """Eqs. (56) and (71) at random arguments: the only difference is -(3/2) Q against
    -(1/2) Q."""
    rng = np.random.default_rng(RNG_SEED + 6)
    for _ in range(300):
        q, dh = rng.uniform(-3, 3, 2)
        th, r, c = rng.uniform(0, 4), rng.uniform(0.3, 3), rng.uniform(0.5, 60)
        base = -q * th / (2 * r**2) - dh - c * q
        np.testing.assert_allclose(controller.virtual_control(q, th, r, dh, c), base - 1.5 * q,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(controller.control_law(q, th, r, dh, c), base - 0.5 * q,
                                   rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- engine
@pytest.mark.parametrize("name", VARIANTS)
def test_kernel_coordinates_and_controls_eq21_40_56_71_2_at_random_states(name):
    """The compiled right-hand side's Q_j (eq. 21), alpha_1 (eq. 40), alpha_j (eq. 56, for the
    n = 3 chain), v (eq. 71), u = sat(v) (eq. 2) and the filter and adaptive rates (eqs. 22, 41,
    57, 72) against the paper's equations written out in tests/equation_support.py, at random
    states, for every reading (placement, adaptive form, observer base, aux top, beta, F form,
    n = 3, the ref. [30] stand-in)."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    N = cfg["topology"]["n_agents"]
    rng = np.random.default_rng(RNG_SEED + VARIANTS.index(name))
    for t in TIMES:
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        chan, dX = engine_eval(cfg, t, X)
        np.testing.assert_allclose(block(chan, "Q", n), ref["Q"], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(block(chan, "alpha", n), ref["alpha"], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(chan["v"], ref["v"], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(chan["u"], ref["u"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(chan["saturated"], (
                                   (ref["v"] > cfg["saturation"]["u_max"])
                                   | (ref["v"] < cfg["saturation"]["u_min"])).astype(float), atol=0)
        np.testing.assert_allclose(dX[:, n:2 * n - 1], ref["wdot"], rtol=1e-10, atol=1e-6)
        np.testing.assert_allclose(dX[:, 3 * n - 1:4 * n - 1], ref["dth"], rtol=1e-10,
                                   atol=1e-9)
        assert dX.shape == (N, 6 * n + 1)


@pytest.mark.parametrize("name", ["generic", "chain3", "beta_half", "exponential"])
def test_kernel_Q1_flow_eq27_with_alpha_1_eq40_cancels_feedforward(name):
    """Along the engine's own flow (central difference of its Q_1 channel), Q_1' is eq. (27),
    ``psi Delta (Q_2 + alpha_1 + e_2 + H_1 + D_1) - psi (sum_j a_ij y_j' + b_i y_0') + psi_l
    (F' - b_l L_1) + psi_u (F' - b_u U_1) + psi_T T'``, with
    ``psi Delta H_1 = psi Delta h_1 + (psi_l - psi Delta) L_2 + (psi Delta + psi_u) U_2`` and
    Q_2, e_2 = w_{2,f} - alpha_1, D_hat_1 the engine's own. Substituting alpha_1 of eq. (40)
    must remove the F', T', b_l L_1, b_u U_1 feedforward terms:
    ``Q_1' = psi Delta (Q_2 + e_2 + H_1 + D_1 - D_hat_1 - (c_1 + 3/2) Q_1)
    - Q_1 theta_hat_1 / (2 r_1^2) - psi (sum_j a_ij y_j' + b_i y_0')``; this holds only if the
    engine's alpha_1 is eq. (40)."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    ctl = cfg["controller"]
    c1 = np.asarray(ctl["c"])[0]
    r1 = np.asarray(ctl["r"])[0]
    rng = np.random.default_rng(RNG_SEED + 40)
    for t in (0.13, 0.41, 1.7):
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        got = flow_derivative(cfg, t, X, "Q_1")
        chan, _ = engine_eval(cfg, t, X)
        pd = ref["psi"] * ref["delta"]
        Q, L, U = block(chan, "Q", n), X[:, 4 * n - 1:5 * n - 1], X[:, 5 * n - 1:6 * n - 1]
        e2 = X[:, n] - chan["alpha_1"]
        neighbours = ref["A"] @ ref["dx"][:, 0] + ref["b"] * ref["y0d"]
        want = (pd * (Q[:, 1] + e2 + ref["h"][:, 0] + ref["d"][:, 0] - chan["d_hat_1"]
                      - (c1 + 1.5) * Q[:, 0])
                + (ref["psi_l"] - pd) * L[:, 1] + (pd + ref["psi_u"]) * U[:, 1]
                - Q[:, 0] * X[:, 3 * n - 1] / (2 * r1**2) - ref["psi"] * neighbours)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)


def test_kernel_Qj_flow_eq49_with_alpha_j_eq56_chain3():
    """n = 3 chain (conf/plant/chain3.yaml): along the engine's flow, Q_2' is eq. (49),
    ``Q_3 + alpha_2 + e_3 - L_3 + U_3 + h_2 + d_2 - w_2' + L_2' - U_2'`` with
    e_3 = w_{3,f} - alpha_2 formed from the engine's alpha_2; with alpha_2 of eq. (56),
    ``-Q_2 theta_2/(2 r_2^2) - D_hat_2 - (c_2 + 3/2) Q_2``, substituted in the first alpha_2
    this holds only if the engine's alpha_2 is eq. (56)."""
    cfg = variant("chain3")
    n = 3
    ctl = cfg["controller"]
    c2, r2 = ctl["c"][1], ctl["r"][1]
    rng = np.random.default_rng(RNG_SEED + 49)
    for t in TIMES:
        X = random_state(cfg, rng, t)
        ref = reference(cfg, t, X)
        got = flow_derivative(cfg, t, X, "Q_2")
        L, U = X[:, 4 * n - 1:5 * n - 1], X[:, 5 * n - 1:6 * n - 1]
        Q = ref["Q"]
        a2 = -Q[:, 1] * X[:, 3 * n] / (2 * r2**2) - ref["dhat"][:, 1] - (c2 + 1.5) * Q[:, 1]
        chan, _ = engine_eval(cfg, t, X)
        e3 = X[:, n + 1] - chan["alpha_2"]
        want = (Q[:, 2] + a2 + e3 - L[:, 2] + U[:, 2] + ref["h"][:, 1] + ref["d"][:, 1]
                - ref["wdot"][:, 0] + ref["dL"][:, 1] - ref["dU"][:, 1])
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("name", ["paper", "chain3", "barrier_base"])
def test_kernel_initial_state_filters_at_input_and_zero_estimate_A9(name):
    """A9: the initial state starts each DSC filter at its input, w_{j,f}(0) = alpha_{j-1}(0)
    (e_j(0) = 0, eq. 23), with D_hat_j(0) = 0 (eq. 18) and L = U = 0 (eq. 9)."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    p = build_problem(cfg)
    X0 = engine.initial_state(*p.args(0), 0.0)
    ref = reference(cfg, 0.0, X0)
    np.testing.assert_allclose(X0[:, n:2 * n - 1], ref["alpha"][:, :n - 1], rtol=1e-12)
    np.testing.assert_allclose(ref["dhat"], 0.0, atol=1e-12)
    np.testing.assert_allclose(X0[:, 4 * n - 1:], 0.0, atol=0)
    np.testing.assert_allclose(X0[:, :n], np.asarray(cfg["scenario"]["initial_states"]), atol=0)


@pytest.mark.parametrize("name", VARIANTS)
def test_kernel_runs_the_current_controller_functions_eq2_21_22_40_56_71(name):
    """Stale-kernel guard: the engine's Q_j, alpha_j, v, u, w_{j,f}' and theta_j' equal the
    controller module's own functions (eqs. 2, 21, 22, 40, 41, 56, 57, 71, 72) evaluated at
    the same random states. Numba's on-disk cache of the engine is keyed on engine.py only, so
    after an edit of controller.py a warm NUMBA_CACHE_DIR keeps running the old inlined
    equations; this test then fails instead of the suite silently testing old code."""
    cfg = variant(name)
    n = cfg["plant"]["order"]
    rng = np.random.default_rng(RNG_SEED + 100 + VARIANTS.index(name))
    for t in TIMES:
        X = random_state(cfg, rng, t)
        chan, dX = engine_eval(cfg, t, X)
        mv = module_values(cfg, t, X)
        np.testing.assert_allclose(block(chan, "Q", n), mv["Q"], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(block(chan, "alpha", n), mv["alpha"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(chan["v"], mv["v"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(chan["u"], mv["u"], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(dX[:, n:2 * n - 1], mv["wdot"], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(dX[:, 3 * n - 1:4 * n - 1], mv["dth"], rtol=1e-12,
                                   atol=1e-12)
