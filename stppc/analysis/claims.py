"""The claim ledger: the seven claims Section 4 of the paper makes about its results, each a
function of the metrics (:mod:`stppc.analysis.metrics`) with an explicit threshold and a computed
verdict.

Verdicts
--------
``not reproduced``
    the test fails on the paper scenario with the default readings;
``reproduced under assumption``
    the test passes, but it depends on something the paper does not fix: either the claim is
    about an object stppc had to invent (the baseline stand-in of ref. [30], assumption A15),
    or the test fails when one reading of a garbled equation is replaced by its documented
    alternative (the comparison runs every alternative of :data:`stppc.analysis.comparison.VARIANTS`
    with role ``reading``); the ``assumptions`` column then names exactly those ids, and the
    assumptions whose values were chosen to match the claim's observable (``Claim.chosen_for``:
    A6, the limits, for the saturation times of claim 3);
``reproduced``
    the test passes and passes under every alternative reading; ``assumptions`` then lists
    the register ids the measurement rests on (every claim rests on the assumed plant,
    disturbances and limits of the paper scenario).

Thresholds (:class:`Thresholds`, overridable through the ``claims`` config node)
--------------------------------------------------------------------------------
1. *The error enters the bounds before T_a and stays inside*: for every follower,
   ``t_enter_bounds <= T_a`` and no sample with zeta outside ``(-P_l, P_u)`` at t >= T_a;
   the measured text also says how wide the bounds became after T_a (worst follower, and as a
   multiple of F_0), since bounds that widen without limit make "inside" hold trivially.
2. *The error converges before T_b and stays in a small stable range*: "small" is the
   prescribed steady-state bound, ``max |zeta| <= F_inf`` for t >= T_b, every follower (the
   weaker reading "inside the widened bound" is claim 1 and is reported in the note).
3. *The input saturates at about 7 s and 12 s, the error fluctuates visibly, the bounds widen
   and the error stays inside*: for follower 1 (Figure 3), each reported time lies within
   ``time_tolerance_s`` (1 s, about the reading precision of a 20 s time axis) of a saturation
   episode after T_a; in that episode the error rises by at least F_inf (``sat_zeta_peak_k -
   sat_zeta_start_k``) and the mean half-width of the bounds grows by at least F_inf
   (``sat_widening_k``); no follower leaves its bounds.
4. *The baseline cannot adjust its bounds under saturation; violent error fluctuation and a
   singularity*: the baseline run ends ``singular`` before t_end, at a time inside one of its
   saturation episodes after T_a (to two samples); STPPC on the same scenario ends ``ok``; the
   baseline without input limits ends ``ok`` (so the singularity is caused by saturation).
5. *The observer estimates the composite disturbance accurately*: ``obs_nrmse_j <=
   max_observer_nrmse`` (0.1) for every follower and order j, after T_a.
6. *The auxiliary states stay bounded*: finite, and ``growth_ratio_aux <= max_growth`` (2) for
   every follower.
7. *All closed-loop signals are bounded*: the run ends ``ok``, no non-finite sample and
   ``growth_ratio_signals <= max_growth`` for every follower.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .metrics import View

__all__ = [
    "BASELINE_STANDIN",
    "CLAIMS",
    "COLUMNS",
    "STPPC_TESTS",
    "VERDICTS",
    "Claim",
    "Outcome",
    "Thresholds",
    "claim1",
    "claim2",
    "claim3",
    "claim4",
    "claim5",
    "claim6",
    "claim7",
    "evaluate",
]

COLUMNS = ["claim_id", "claim", "verdict", "measured", "threshold", "assumptions", "evidence",
           "note", "measured_value", "threshold_value"]
VERDICTS = ("reproduced", "not reproduced", "reproduced under assumption")
#: Register ids whose alternative values cannot be simulated but which a claim is about.
BASELINE_STANDIN = "A15"


@dataclass
class Thresholds:
    """Thresholds of the claim tests (see the module docstring)."""

    time_tolerance_s: float = 1.0
    saturation_times: list = field(default_factory=lambda: [7.0, 12.0])
    max_observer_nrmse: float = 0.1
    max_growth: float = 2.0
    event_samples: int = 2


@dataclass
class Outcome:
    """Result of one claim test on one run."""

    passed: bool
    measured_value: float
    measured: str
    threshold_value: float
    threshold: str
    detail: str = ""


def _fmt(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if math.isinf(x):
        return "never" if x > 0 else "-inf"
    return f"{x:.5g}"


def _per_agent(values) -> str:
    return ", ".join(f"{a}: {_fmt(v)}" for a, v in enumerate(values, 1))


def _worst(values) -> float:
    v = np.asarray(values, dtype=float)
    if v.size == 0 or np.all(np.isnan(v)):
        return math.nan
    return float(np.nanmax(v))


# ----------------------------------------------------------------------------- tests
def claim1(m: View, ctl: dict, th: Thresholds) -> Outcome:
    """Claim 1: every follower's error enters the performance bound before T_a and stays inside."""
    t_a = float(ctl["T_a"])
    enter = m.agents("t_enter_bounds")
    viol = m.agents("bound_violations")
    # "stays inside" cannot hold for a run that met the barrier (it stopped there)
    done = m("completed") == 1
    ok = bool(done and np.all(enter <= t_a) and np.all(viol == 0))
    # how much "inside" says: the widest the bounds became after T_a, against F_0
    wide = m.worst("max_bound_halfwidth_after_T_a")
    width = (f"; bounds widened to {wide:.3g} after T_a ({wide / float(ctl['F_0']):.3g} x F_0)"
             if math.isfinite(wide) else "")
    return Outcome(ok, _worst(enter), f"t_enter_bounds [s] per follower: {_per_agent(enter)}; "
                   f"violations after T_a: {_per_agent(viol)}{width}; run {m.status()}", t_a,
                   f"t_enter_bounds <= T_a = {t_a:g} s and 0 violations for t >= T_a, run "
                   "completed")


def claim2(m: View, ctl: dict, th: Thresholds) -> Outcome:
    """Claim 2: the error converges before T_b and stays in a small range (below F_inf)."""
    f_inf = float(ctl["F_inf"])
    peak = m.agents("max_abs_zeta_after_T_b")
    settle = m.agents("settling_time")
    done = m("completed") == 1  # "stays in a small stable range" needs the whole horizon
    ok = bool(done and np.all(peak <= f_inf))
    return Outcome(ok, _worst(peak), f"max |zeta| after T_b per follower: {_per_agent(peak)}; "
                   f"settling time into |zeta| <= F_inf [s]: {_per_agent(settle)}; run "
                   f"{m.status()}", f_inf,
                   f"max |zeta| <= F_inf = {f_inf:g} for t >= T_b = {float(ctl['T_b']):g} s, "
                   "run completed")


def claim3(m: View, ctl: dict, th: Thresholds, agent: int = 1) -> Outcome:
    """Claim 3: in the saturation episodes of ``agent`` the bounds widen and its error stays inside."""
    f_inf = float(ctl["F_inf"])
    eps = m.episodes(agent)
    parts, dists, ok = [], [], True
    for t_star in th.saturation_times:
        if not eps:
            dists.append(math.inf)
            ok = False
            parts.append(f"{t_star:g} s: no saturation episode after T_a")
            continue
        d = [max(s - t_star, t_star - e, 0.0) for s, e in eps]
        k = int(np.argmin(d)) + 1
        dist = d[k - 1]
        rise = m(f"sat_zeta_peak_{k}", agent) - m(f"sat_zeta_start_{k}", agent)
        widen = m(f"sat_widening_{k}", agent)
        near, fluct, wide = dist <= th.time_tolerance_s, rise >= f_inf, widen >= f_inf
        ok &= near and fluct and wide
        dists.append(dist)
        parts.append(f"{t_star:g} s: nearest episode {_fmt(eps[k - 1][0])}-{_fmt(eps[k - 1][1])} s "
                     f"(distance {_fmt(dist)} s{'' if near else ' FAIL'}), |zeta| rise "
                     f"{_fmt(rise)}{'' if fluct else ' FAIL'}, bound widening "
                     f"{_fmt(widen)}{'' if wide else ' FAIL'}")
    viol = m.agents("bound_violations")
    inside = bool(np.all(viol == 0)) and m("status_code") == 0
    ok &= inside
    parts.append(f"violations per follower: {_per_agent(viol)}"
                 + ("" if inside else " FAIL"))
    return Outcome(bool(ok), _worst(dists), f"follower {agent}: " + "; ".join(parts),
                   th.time_tolerance_s,
                   f"an episode within {th.time_tolerance_s:g} s of each of "
                   f"{', '.join(f'{x:g}' for x in th.saturation_times)} s; in it |zeta| rises "
                   f">= F_inf and the bound half-width grows >= F_inf = {f_inf:g}; "
                   f"0 violations")


def claim4(base: View, stppc: View, base_unsat: View | None, th: Thresholds,
           t_end: float, sample_dt: float) -> Outcome:
    """Claim 4: the baseline meets its barrier singularity where STPPC does not."""
    t_s = base("singularity_time")
    agent = base("singularity_agent")
    singular = not math.isnan(t_s) and t_s < t_end
    in_episode = False
    if singular:
        slack = th.event_samples * sample_dt
        in_episode = any(s <= t_s <= e + slack for s, e in base.episodes(int(agent)))
    stppc_ok = stppc("status_code") == 0
    unsat_ok = base_unsat is not None and base_unsat("status_code") == 0
    ok = singular and in_episode and stppc_ok and unsat_ok
    if singular:
        eps = ", ".join(f"{_fmt(s)}-{_fmt(e)} s" for s, e in base.episodes(int(agent)))
        what = (f"singular at t = {_fmt(t_s)} s, follower {int(agent)}; its saturation "
                f"episodes after T_a: {eps or 'none'}")
    else:
        what = "no singularity"
    unsat = base_unsat.status() if base_unsat is not None else "not run"
    measured = f"baseline: {what}; STPPC: {stppc.status()}; baseline without limits: {unsat}"
    return Outcome(bool(ok), t_s, measured, t_end,
                   f"baseline singular before t_end = {t_end:g} s, inside a saturation episode "
                   f"(+{th.event_samples} samples); STPPC ok; baseline without limits ok")


def claim5(m: View, ctl: dict, th: Thresholds) -> Outcome:
    """Claim 5: the disturbance observer's normalised RMS error stays small."""
    vals = {j: m.agents(f"obs_nrmse_{j}") for j in m.orders("obs_nrmse")}
    worst = _worst(np.concatenate(list(vals.values())))
    ok = bool(all(np.all(v <= th.max_observer_nrmse) for v in vals.values()))
    return Outcome(ok, worst, "; ".join(f"NRMSE of d_hat_{j} per follower: {_per_agent(v)}"
                                        for j, v in vals.items()),
                   th.max_observer_nrmse,
                   f"RMS(d_hat_j - d_true_j) / RMS(d_true_j) <= {th.max_observer_nrmse:g} for "
                   f"t >= T_a, every follower and j")


def claim6(m: View, ctl: dict, th: Thresholds) -> Outcome:
    """Claim 6: the auxiliary states L_j, U_j stay bounded (growth ratio)."""
    g = m.agents("growth_ratio_aux")
    ok = bool(np.all(np.isfinite(g)) and np.all(g <= th.max_growth))
    return Outcome(ok, _worst(g), f"growth ratio of L_j, U_j per follower: {_per_agent(g)}",
                   th.max_growth, f"finite and growth ratio (sup second half / sup first half) "
                   f"<= {th.max_growth:g}")


def claim7(m: View, ctl: dict, th: Thresholds) -> Outcome:
    """Claim 7: every closed-loop signal stays bounded and finite."""
    g = m.agents("growth_ratio_signals")
    bad = m.agents("nonfinite_samples")
    status_ok = m("status_code") == 0
    ok = bool(status_ok and np.all(bad == 0) and np.all(g <= th.max_growth))
    return Outcome(ok, _worst(g), f"status {m.status()}; growth ratio of all "
                   f"signals per follower: {_per_agent(g)}; non-finite samples: {_per_agent(bad)}",
                   th.max_growth, f"status ok, no non-finite sample, growth ratio <= "
                   f"{th.max_growth:g}")


# ----------------------------------------------------------------------------- ledger
@dataclass
class Claim:
    """One row of the claim ledger: the claim, its verdict and the evidence."""
    claim_id: int
    claim: str
    evidence: str
    rests_on: tuple
    #: Assumptions whose values were chosen so that this claim's observable matches the paper
    #: (listed with every verdict: the match is partly built in).
    chosen_for: tuple = ()


CLAIMS = [
    Claim(1, "The distributed error enters the performance boundary before T_a = 0.56 s and "
          "stays inside.", "fig3, fig4, fig5", ("A5", "R2", "R3", "R4")),
    Claim(2, "The distributed error converges before T_b = 3 s and stays in a small stable "
          "range.", "fig2, fig3, fig4, fig5", ("A1", "A3", "A4", "A6", "R3", "R5")),
    Claim(3, "The control input saturates at about t = 7 s and t = 12 s with a visible error "
          "fluctuation; the bounds widen flexibly so the error stays inside them.",
          "fig3, fig4, fig5", ("A1", "A2", "A3", "A6", "R5"), chosen_for=("A6",)),
    Claim(4, "The baseline of ref. [30] cannot adjust its bounds under saturation: violent "
          "error fluctuation and a singularity.", "fig6", ("A15", "A6", "R13")),
    Claim(5, "The disturbance observer estimates the composite disturbance accurately.",
          "fig7", ("A4", "A12", "R7", "R8")),
    Claim(6, "The auxiliary system states stay bounded.", "fig8", ("A6", "A10", "R5")),
    Claim(7, "All closed-loop signals are bounded (Theorem 1).", "fig2, fig3, fig4, fig5, fig8",
          ("A10", "R5")),
]


#: Tests of the claims about STPPC itself (claim 4 compares with the baseline).
STPPC_TESTS = {1: claim1, 2: claim2, 3: claim3, 5: claim5, 6: claim6, 7: claim7}


def _notes(claim_id: int, m: View, ctl: dict, diag: dict, base: View) -> list[str]:
    """Context a reviewer needs beside the verdict (triviality, diagnostics)."""
    f0 = float(ctl["F_0"])
    notes = []
    if claim_id == 1:
        u0 = m.agents("zeta0_utilisation")
        if np.all(u0 < 1.0):
            notes.append(f"Holds trivially at the start: every |zeta_i(0)| is inside the bound "
                         f"at t = 0 (utilisation {_per_agent(u0)}; F(0) ~ F_0 = {f0:g}), and "
                         f"the shift T(0) = 0 puts eta(0) = 0 anyway.")
        util = m.agents("bound_utilisation_max")
        notes.append(f"After T_a the error uses at most {_per_agent(util)} of the bound on its "
                     f"side: the start-up saturation widens the bounds (peak U_1 "
                     f"{_per_agent(m.agents('peak_abs_U_1'))}), so staying inside is easy.")
    if claim_id == 2:
        util = m.agents("bound_utilisation_max")
        notes.append(f"Under the weaker reading 'inside the (widened) bound' it holds trivially "
                     f"(max utilisation after T_a {_per_agent(util)}).")
        notes.append(f"|zeta| at T_b per follower: {_per_agent(m.agents('abs_zeta_at_T_b'))}.")
        if "unsaturated" in diag:
            u = diag["unsaturated"]
            notes.append(f"Without input limits (diagnostic): max |zeta| after T_b "
                         f"{_per_agent(u.agents('max_abs_zeta_after_T_b'))}, settling "
                         f"{_per_agent(u.agents('settling_time'))} s.")
    if claim_id == 3 and "aux_off" in diag:
        a = diag["aux_off"]
        st = a("singularity_time")
        notes.append("With the auxiliary system off (diagnostic): "
                     + (f"singular at t = {_fmt(st)} s, follower {_fmt(a('singularity_agent'))}"
                        if not math.isnan(st) else f"status {a.status()}")
                     + ": the widening is what keeps the error inside.")
    if claim_id == 4:
        notes.append("The baseline is a stand-in (A15): ref. [30] is not identified in the "
                     "paper. Its bounds are fixed by construction (no auxiliary system), so "
                     "'cannot adjust its bounds' holds by design.")
        notes.append(f"Before the singularity its error is held inside the fixed +-F_inf band "
                     f"(max utilisation {_per_agent(base.agents('bound_utilisation_max'))}); "
                     f"the violence shows in v: peak |v| after T_a "
                     f"{_per_agent(base.agents('peak_abs_v_after_T_a'))} against STPPC's "
                     f"{_per_agent(m.agents('peak_abs_v_after_T_a'))}.")
    if claim_id == 5:
        notes.append("With W_hat = 0 (R7, A12) the observer estimates the lumped h_j + d_j, "
                     "which is what d_true_j records.")
    if claim_id in (6, 7):
        notes.append("A finite run cannot prove boundedness; the test is 'no growth' over the "
                     "horizon (A10).")
    return notes


def _readings_note(passed: bool, readings: list, alternatives: list) -> str:
    """Which alternative readings change the outcome of the test."""
    flip = [(ids, label, alt) for ids, label, alt in alternatives if alt.passed != passed]
    if not flip:
        return (f"Same outcome under every alternative reading tested "
                f"({', '.join(label for _, _, label in readings)}).")
    how = "Fails" if passed else "Passes"
    return f"{how} under the alternative reading(s): " + "; ".join(
        f"{label} ({', '.join(ids)}): measured {_fmt(alt.measured_value)}"
        for ids, label, alt in flip) + "."


def evaluate(metrics: pd.DataFrame, cfg: dict, runs: dict, readings: list,
             thresholds: Thresholds | dict | None = None) -> pd.DataFrame:
    """Evaluate the seven claims.

    Parameters
    ----------
    metrics : DataFrame
        Tidy metrics of every run of the comparison.
    cfg : dict
        The STPPC run's resolved configuration.
    runs : dict
        Run names: ``stppc`` and ``baseline`` (required), ``baseline_unsaturated``,
        ``unsaturated``, ``aux_off`` (diagnostics, optional).
    readings : list of (run, ids, label)
        STPPC runs under an alternative reading and the register ids they stand for.
    thresholds : Thresholds or dict, optional

    Returns
    -------
    DataFrame
        One row per claim, columns :data:`COLUMNS`.
    """
    th = thresholds if isinstance(thresholds, Thresholds) else Thresholds(**(thresholds or {}))
    ctl = cfg["controller"]
    t_end, sample_dt = float(cfg["solver"]["t_end"]), float(cfg["solver"]["sample_dt"])
    m = View(metrics, runs["stppc"])
    base = View(metrics, runs["baseline"])
    diag = {k: View(metrics, runs[k]) for k in ("baseline_unsaturated", "unsaturated", "aux_off")
            if runs.get(k) is not None}
    rows = []
    for c in CLAIMS:
        if c.claim_id == 4:
            out = claim4(base, m, diag.get("baseline_unsaturated"), th, t_end, sample_dt)
            alternatives = []
            conditional = [BASELINE_STANDIN]
        else:
            out = STPPC_TESTS[c.claim_id](m, ctl, th)
            alternatives = [(ids, label, STPPC_TESTS[c.claim_id](View(metrics, run), ctl, th))
                            for run, ids, label in readings]
            conditional = sorted({i for ids, _, alt in alternatives if not alt.passed
                                  for i in ids})
        notes = _notes(c.claim_id, m, ctl, diag, base)
        if out.passed and conditional:
            verdict = "reproduced under assumption"
            assumptions = [*conditional, *(a for a in c.chosen_for if a not in conditional)]
        elif out.passed:
            verdict = "reproduced"
            assumptions = list(c.rests_on)
        else:
            verdict = "not reproduced"
            assumptions = list(c.rests_on)
        if c.claim_id != 4 and readings:
            notes.insert(0, _readings_note(out.passed, readings, alternatives))
        rows.append({"claim_id": c.claim_id, "claim": c.claim, "verdict": verdict,
                     "measured": out.measured, "threshold": out.threshold,
                     "assumptions": ", ".join(assumptions), "evidence": c.evidence,
                     "note": " ".join(notes), "measured_value": float(out.measured_value),
                     "threshold_value": float(out.threshold_value)})
    df = pd.DataFrame(rows, columns=COLUMNS)
    df["claim_id"] = df["claim_id"].astype(np.int32)
    return df
