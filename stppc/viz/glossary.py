"""What each metric of :mod:`stppc.analysis.metrics` means, in words a reader of the report
or of ``runs list`` can use: its unit and a one-line meaning (``[y]``, ``[u]`` are the output
and input units of the plant). Numba-free, so figures and the report can caption with it."""

from __future__ import annotations

import re
from functools import lru_cache

__all__ = ["METRICS", "TABLE", "describe", "unit_of"]

#: The metric table (reStructuredText): name, unit, meaning. A name ending in ``_j`` stands for
#: every order j (``obs_nrmse_2``), in ``_k`` for every saturation episode k.
TABLE = """\
=============================== ======== ==========================================================
metric                          unit     meaning
=============================== ======== ==========================================================
status_code                     code     0 ok, 1 singular, 2 diverged (agent 0)
event_time                      s        time the run stopped early, for any reason (NaN if ok)
singularity_time                s        time the error met a bound (NaN if it never did; agent 0)
singularity_agent               index    follower that met it (NaN if none; agent 0)
t_last                          s        last sample time (agent 0)
completed                       1        1 if the run reached t_end (agent 0)
zeta0_utilisation               1        |zeta(0)| over the bound on its side at t = 0
t_enter_bounds                  s        first time from which zeta stays inside (-P_l, P_u)
bound_violations                count    episodes with zeta outside the bounds at t >= T_a
first_violation_time            s        start of the first such episode (NaN if none)
bound_utilisation_max           1        max over t >= T_a of zeta/P_u (zeta >= 0) or -zeta/P_l
max_bound_halfwidth_after_T_a   [y]      max over t >= T_a of the bounds' half-width (P_l + P_u)/2
settling_time                   s        first time from which |zeta| <= F_inf to the end
abs_zeta_at_T_b                 [y]      |zeta| at the first sample t >= T_b
max_abs_zeta_after_T_b          [y]      max |zeta| for t >= T_b
frac_within_F_inf_after_T_b     1        fraction of samples t >= T_b with |zeta| <= F_inf
rms_tracking_error_after_T_b    [y]      RMS of y - y_0 for t >= T_b
max_tracking_error_after_T_b    [y]      max |y - y_0| for t >= T_b
sat_episodes                    count    all saturation episodes
sat_episodes_after_T_a          count    episodes that start at t >= T_a
sat_startup_end                 s        end of the last episode that starts before T_a
sat_fraction                    1        fraction of samples saturated
sat_time                        s        time saturated (samples x sample interval)
sat_start_k                     s        first saturated sample of saturation episode k
sat_end_k                       s        last saturated sample of saturation episode k
sat_zeta_start_k                [y]      |zeta| at the start of episode k
sat_zeta_peak_k                 [y]      max |zeta| over [start_k, end_k + 1 s]
sat_widening_k                  [y]      max over that window of (P_l + P_u)/2 minus its start value
sat_utilisation_k               1        max bound utilisation over that window
peak_abs_v                      [u]      max |v|, the control law's demand before saturation
peak_abs_u                      [u]      max |u|, the input after saturation
peak_abs_v_after_T_a            [u]      max |v| for t >= T_a (start-up excluded)
control_energy                  [u]^2 s  integral of u^2 (trapezoid)
obs_rmse_j                      [d_j]    RMS of the observer's error d_hat_j - d_j for t >= T_a
obs_max_error_j                 [d_j]    max |d_hat_j - d_j| for t >= T_a
obs_nrmse_j                     1        the observer's RMS error on d_j relative to the RMS of d_j itself, t >= T_a
peak_abs_L_j                    [x_j]    max |L_j|, the auxiliary state widening the lower bound (eq. 9)
peak_abs_U_j                    [x_j]    max |U_j|, the auxiliary state widening the upper bound (eq. 9)
final_L_j                       [x_j]    last value of the auxiliary state L_j (eq. 9)
final_U_j                       [x_j]    last value of the auxiliary state U_j (eq. 9)
peak_abs_theta_j                1        max |theta_j|, the adaptive parameter of level j
final_theta_j                   1        last value of the adaptive parameter theta_j
growth_ratio_aux                1        growth of the auxiliary states L_j, U_j: max |.| over the run's second half / first half
growth_ratio_signals            1        the same growth ratio, the largest over every closed-loop signal
nonfinite_samples               count    samples with a non-finite closed-loop signal
=============================== ======== ==========================================================
"""


@lru_cache(maxsize=1)
def _rows() -> dict[str, tuple[str, str]]:
    out = {}
    lines = [ln for ln in TABLE.splitlines() if ln.strip() and not ln.startswith("=")]
    for ln in lines[1:]:  # after the header
        names, unit, meaning = ln[:32].strip(), ln[32:41].strip(), ln[41:].strip()
        for name in (n.strip() for n in names.split(",")):
            if name and name != "...":
                out[name] = (unit, meaning)
    return out


#: name (or pattern with ``_j``/``_k``) -> (unit, meaning)
METRICS = _rows()


def _entry(name: str):
    if name in METRICS:
        return METRICS[name], None
    m = re.fullmatch(r"(.+)_(\d+)", name)
    if m:
        for suffix in ("j", "k"):
            if f"{m[1]}_{suffix}" in METRICS:
                return METRICS[f"{m[1]}_{suffix}"], (suffix, m[2])
    return None, None


def describe(name: str) -> str:
    """The meaning of the metric ``name`` in words, with its index filled in
    (``describe("obs_nrmse_2")`` speaks of order 2); the name itself if it is not a metric."""
    entry, index = _entry(name)
    if entry is None:
        return name
    meaning = entry[1]
    if index is not None:
        sym, k = index
        meaning = re.sub(rf"(?<=_){sym}\b", k, meaning)
        meaning = re.sub(rf"\b{sym}\b", k, meaning)
    return meaning


def unit_of(name: str) -> str | None:
    """The unit of the metric ``name`` as the table gives it; None if it is not a metric."""
    entry, _ = _entry(name)
    return None if entry is None else entry[0]
