"""The meaning of every claim threshold at its boundary: a value just inside passes and a value
just outside fails, on small synthetic metric tables (units in each test's docstring).

These pin the comparison operators of :mod:`stppc.analysis.claims` (``<=`` against ``<``, which side of
a tolerance is inclusive) that the gate's verdicts on the paper scenario do not reach.
"""

import math

import pandas as pd
import pytest

from stppc.analysis import claims
from stppc.analysis.metrics import View

pytestmark = [pytest.mark.unit]

CTL = {"T_a": 0.56, "T_b": 3.0, "F_inf": 0.05, "F_0": 5.0}
TH = claims.Thresholds()
EPS = 1e-9  # far below any metric's resolution, far above round-off of these numbers


def view(run="stppc", n=2, **metrics) -> View:
    """A View of one synthetic run: ``name=value`` is run-level (agent 0), ``name=[v1, v2]``
    per follower."""
    rows = [(run, 0, "status_code", 0.0), (run, 0, "completed", 1.0)]
    for name, v in metrics.items():
        if isinstance(v, list | tuple):
            assert len(v) == n
            rows += [(run, a, name, float(x)) for a, x in enumerate(v, 1)]
        else:
            rows = [r for r in rows if r[2] != name] + [(run, 0, name, float(v))]
    return View(pd.DataFrame(rows, columns=["run", "agent", "metric", "value"]), run)


# --------------------------------------------------------------------------- claim 1
def c1(enter, viol=(0, 0), completed=1):
    return claims.claim1(view(t_enter_bounds=list(enter), bound_violations=list(viol),
                              completed=completed), CTL, TH)


def test_claim1_entry_time_is_inclusive_at_T_a():
    """t_enter_bounds [s] against T_a [s]: entering exactly at T_a counts as before it."""
    t_a = CTL["T_a"]
    assert c1([t_a, 0.1]).passed
    assert c1([t_a - EPS, 0.1]).passed
    assert not c1([t_a + EPS, 0.1]).passed
    out = c1([t_a + EPS, 0.1])
    assert out.measured_value == pytest.approx(t_a + EPS) and out.threshold_value == t_a


def test_claim1_one_violation_fails_and_a_stopped_run_fails():
    """bound_violations [samples after T_a]: zero tolerated, one is too many."""
    assert c1([0.1, 0.1], viol=(0, 0)).passed
    assert not c1([0.1, 0.1], viol=(0, 1)).passed
    assert not c1([0.1, 0.1], completed=0).passed


# --------------------------------------------------------------------------- claim 2
def test_claim2_small_range_is_F_inf_inclusive():
    """max |zeta| after T_b [state units of x_1] against F_inf [same units]."""
    f = CTL["F_inf"]

    def out(peak, completed=1):
        return claims.claim2(view(max_abs_zeta_after_T_b=[0.0, peak], settling_time=[1, 1],
                                  completed=completed), CTL, TH)

    assert out(f).passed and out(f * (1 - EPS)).passed
    assert not out(f * (1 + EPS)).passed
    assert not out(f, completed=0).passed
    assert out(f).threshold_value == f


# --------------------------------------------------------------------------- claim 3
def c3(s2, e2, rise=0.1, widen=0.1, viol=(0, 0), status=0.0):
    """Follower 1 with an episode covering 7 s and a second one [s2, e2] s near 12 s."""
    f = {"sat_start_1": [6.8, 6.8], "sat_end_1": [7.2, 7.2], "sat_zeta_start_1": [0.0, 0.0],
         "sat_zeta_peak_1": [0.1, 0.1], "sat_widening_1": [0.1, 0.1],
         "sat_start_2": [s2, s2], "sat_end_2": [e2, e2], "sat_zeta_start_2": [0.0, 0.0],
         "sat_zeta_peak_2": [rise, rise], "sat_widening_2": [widen, widen],
         "bound_violations": list(viol)}
    return claims.claim3(view(status_code=status, **f), CTL, TH)


def test_claim3_episode_distance_is_inclusive_at_the_time_tolerance():
    """Distance [s] from 12 s to the nearest episode after T_a against time_tolerance_s [s]
    (1 s): an episode starting 1 s late counts, one starting later does not; an episode
    ending 1 s early counts."""
    tol = TH.time_tolerance_s
    assert c3(12.0 + tol, 14.0).passed
    assert not c3(12.0 + tol + 1e-6, 14.0).passed
    assert c3(10.0, 12.0 - tol).passed
    assert not c3(10.0, 12.0 - tol - 1e-6).passed
    assert c3(11.0, 13.0).passed  # covering 12 s: distance 0
    assert c3(12.0 + tol, 14.0).measured_value == pytest.approx(tol)


def test_claim3_rise_and_widening_are_at_least_F_inf():
    """|zeta| rise and bound half-width growth in the episode [units of x_1] against F_inf:
    equal passes, just below fails."""
    f = CTL["F_inf"]
    assert c3(11.5, 12.5, rise=f, widen=f).passed
    assert not c3(11.5, 12.5, rise=f * (1 - EPS), widen=f).passed
    assert not c3(11.5, 12.5, rise=f, widen=f * (1 - EPS)).passed


def test_claim3_needs_no_violation_and_an_ok_run():
    assert not c3(11.5, 12.5, viol=(0, 1)).passed
    assert not c3(11.5, 12.5, status=1.0).passed


def test_claim3_without_episodes_fails():
    out = claims.claim3(view(bound_violations=[0, 0]), CTL, TH)
    assert not out.passed and math.isinf(out.measured_value)


# --------------------------------------------------------------------------- claim 4
T_END, SAMPLE_DT = 20.0, 0.001


def c4(t_s, start=6.0, end=7.0, stppc_status=0.0, unsat_status=0.0, unsat=True):
    base = view("baseline", singularity_time=t_s, singularity_agent=1, status_code=2.0,
                sat_start_1=[start, start], sat_end_1=[end, end])
    st = view("stppc", status_code=stppc_status)
    un = view("baseline_unsat", status_code=unsat_status) if unsat else None
    return claims.claim4(base, st, un, TH, T_END, SAMPLE_DT)


def test_claim4_singularity_inside_episode_with_event_samples_slack():
    """Singularity time [s] inside a saturation episode [start, end + event_samples *
    sample_dt] s (2 samples of 1 ms): inclusive at both ends."""
    slack = TH.event_samples * SAMPLE_DT
    assert c4(6.0).passed
    assert not c4(6.0 - 1e-6).passed
    assert c4(7.0 + slack).passed
    assert not c4(7.0 + slack + 1e-6).passed


def test_claim4_singularity_must_come_before_t_end():
    """singularity_time [s] strictly below t_end [s]; NaN (no singularity) fails."""
    assert not c4(T_END, start=19.0, end=T_END).passed
    assert c4(T_END - 1e-6, start=19.0, end=T_END).passed
    assert not c4(math.nan).passed


def test_claim4_needs_stppc_ok_and_the_unsaturated_baseline_ok():
    assert not c4(6.5, stppc_status=2.0).passed
    assert not c4(6.5, unsat_status=2.0).passed
    assert not c4(6.5, unsat=False).passed


# --------------------------------------------------------------------------- claim 5
def test_claim5_observer_nrmse_is_inclusive():
    """NRMSE [dimensionless, RMS error / RMS signal] against max_observer_nrmse (0.1), worst
    over followers and orders."""
    th = TH.max_observer_nrmse

    def out(worst):
        return claims.claim5(view(obs_nrmse_1=[0.0, 0.01], obs_nrmse_2=[worst, 0.02]), CTL, TH)

    assert out(th).passed and out(th * (1 - EPS)).passed
    assert not out(th * (1 + EPS)).passed
    assert out(th * (1 + EPS)).measured_value == pytest.approx(th)


# --------------------------------------------------------------------------- claims 6, 7
def test_claim6_growth_ratio_is_inclusive_and_must_be_finite():
    """growth_ratio_aux [dimensionless: sup over the second half / sup over the first half]
    against max_growth (2)."""
    g = TH.max_growth

    def out(x):
        return claims.claim6(view(growth_ratio_aux=[1.0, x]), CTL, TH)

    assert out(g).passed and out(g * (1 - EPS)).passed
    assert not out(g * (1 + EPS)).passed
    assert not out(math.inf).passed and not out(math.nan).passed


def test_claim7_growth_status_and_nonfinite_samples():
    """growth_ratio_signals [dimensionless] against max_growth (2); non-finite samples
    [count] must be 0; the run must end ok."""
    g = TH.max_growth

    def out(x, bad=0, status=0.0):
        return claims.claim7(view(growth_ratio_signals=[1.0, x], nonfinite_samples=[0, bad],
                                  status_code=status), CTL, TH)

    assert out(g).passed
    assert not out(g * (1 + EPS)).passed
    assert not out(1.0, bad=1).passed
    assert not out(1.0, status=1.0).passed


def test_thresholds_move_the_boundary():
    """A changed threshold moves the boundary with it (the config node is honoured)."""
    th = claims.Thresholds(max_growth=3.0, max_observer_nrmse=0.2, time_tolerance_s=2.0)
    assert claims.claim6(view(growth_ratio_aux=[1.0, 3.0]), CTL, th).passed
    assert not claims.claim6(view(growth_ratio_aux=[1.0, 3.0]), CTL, TH).passed
    assert claims.claim5(view(obs_nrmse_1=[0.2, 0.0]), CTL, th).passed
    assert not claims.claim5(view(obs_nrmse_1=[0.2, 0.0]), CTL, TH).passed
