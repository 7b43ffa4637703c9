import math

import numpy as np
import pytest

from stppc.analysis import metrics
from stppc.engine.layout import channel_names
from stppc.engine.simulate import Result

pytestmark = [pytest.mark.unit]

CFG = {"controller": {"name": "stppc", "T_a": 0.5, "T_b": 2.0, "F_inf": 0.05},
       "plant": {"kind": "pendulum", "order": 2},
       "solver": {"sample_dt": 0.01, "t_end": 4.0}}


def synthetic(t, n_agents=1, status="ok", **channels):
    """A Result whose channels are zero except the given ones (arrays of shape (samples,)
    or (samples, N)); bounds default to +-1."""
    names = channel_names(2)
    obs = np.zeros((t.size, n_agents, len(names)))
    obs[:, :, names.index("lower")] = -1.0
    obs[:, :, names.index("upper")] = 1.0
    for name, x in channels.items():
        x = np.asarray(x, dtype=float)
        obs[:, :, names.index(name)] = x[:, None] if x.ndim == 1 else x
    ev = None if status == "ok" else float(t[-1])
    return Result(t, obs, status, ev, None if status == "ok" else 1, 2)


def value(df, metric, agent=1):
    row = df[(df["metric"] == metric) & (df["agent"] == agent)]
    assert len(row) == 1, metric
    return float(row["value"].iloc[0])


T = np.round(np.arange(0, 401) * 0.01, 10)  # 0 .. 4 s


def test_episodes_and_first_time_staying():
    m = np.array([0, 1, 1, 0, 0, 1, 0, 1], bool)
    assert metrics.episodes(m) == [(1, 2), (5, 5), (7, 7)]
    assert metrics.episodes(np.zeros(3, bool)) == []
    t = np.arange(5.0)
    assert metrics.first_time_staying(t, np.array([0, 1, 0, 1, 1], bool)) == 3.0
    assert metrics.first_time_staying(t, np.ones(5, bool)) == 0.0
    assert metrics.first_time_staying(t, np.array([1, 1, 1, 1, 0], bool)) == math.inf


def test_growth_ratio():
    t = np.linspace(0, 10, 101)
    assert metrics.growth_ratio(t, np.exp(-t)) < 0.01
    np.testing.assert_allclose(metrics.growth_ratio(t, t), 10.0 / 5.0, rtol=1e-12)
    assert metrics.growth_ratio(t, np.zeros_like(t)) == 1.0
    assert metrics.growth_ratio(t, np.where(t > 6, 1.0, 0.0)) == math.inf
    assert metrics.growth_ratio(t, np.where(t > 6, np.nan, 0.0)) == math.inf


@pytest.mark.parametrize("n_samples", [1, 2, 101])
def test_growth_ratios_are_growth_ratio_column_by_column(n_samples):
    """Every case of :func:`growth_ratio` in one array: decaying, growing, zero throughout,
    zero in the first half only, non-finite, random; equal to the last bit."""
    t = np.linspace(0, 10, n_samples)
    rng = np.random.default_rng(0)
    cols = [np.exp(-t), t, np.zeros_like(t), np.where(t > 6, 1.0, 0.0),
            np.where(t > 6, np.nan, 0.0), np.where(t < 1, -np.inf, 1.0),
            rng.normal(size=t.size), -rng.random(t.size)]
    got = metrics.growth_ratios(t, np.stack(cols, axis=-1))
    ref = np.array([metrics.growth_ratio(t, c) for c in cols])
    np.testing.assert_array_equal(got, ref)


def test_settling_violation_and_tracking_metrics():
    zeta = 0.5 * np.exp(-T)  # |zeta| <= 0.05 from t = ln 10 = 2.3026 s
    zeta[T >= 3.0] = 0.0
    zeta[(T >= 3.0) & (T < 3.1)] = 1.5  # outside the +-1 bounds for 10 samples
    y0 = np.sin(T)
    df = metrics.compute(synthetic(T, zeta=zeta, y=y0 + 0.1, y_leader=y0), CFG, run="r")
    assert value(df, "settling_time") == pytest.approx(3.1)  # back inside F_inf after the jump
    assert value(df, "bound_violations") == 1
    assert value(df, "first_violation_time") == pytest.approx(3.0)
    assert value(df, "t_enter_bounds") == pytest.approx(3.1)
    assert value(df, "max_abs_zeta_after_T_b") == pytest.approx(1.5)
    assert value(df, "abs_zeta_at_T_b") == pytest.approx(0.5 * math.exp(-2.0))
    np.testing.assert_allclose(value(df, "rms_tracking_error_after_T_b"), 0.1, rtol=1e-12)
    assert value(df, "zeta0_utilisation") == pytest.approx(0.5)
    assert value(df, "bound_utilisation_max") == pytest.approx(1.5)
    assert value(df, "max_bound_halfwidth_after_T_a") == pytest.approx(1.0)  # +-1 throughout
    wide = np.where(T > 1.0, 1.0 + T, 1.0)  # upper bound widening to 5 at t = 4 s
    dw = metrics.compute(synthetic(T, zeta=zeta, upper=wide), CFG, run="r")
    assert value(dw, "max_bound_halfwidth_after_T_a") == pytest.approx(0.5 * (5.0 + 1.0))
    # fraction of the 201 samples t >= 2 with |zeta| <= 0.05: from 2.31 to 3.0, and after 3.1
    within = np.mean(np.abs(zeta[T >= 2.0]) <= 0.05)
    assert value(df, "frac_within_F_inf_after_T_b") == pytest.approx(within)
    assert 0.0 < within < 1.0


def test_saturation_episodes_and_input_metrics():
    sat = ((T >= 0.0) & (T < 0.2)) | ((T >= 1.0) & (T <= 1.5)) | (T >= 3.5)
    v = np.where(sat, 30.0, 10.0)
    v[0] = -3000.0
    u = np.clip(v, -20, 20)
    half = np.where(T >= 1.2, 2.0, 1.0)  # bounds widen during the first episode after T_a
    zeta = np.where((T >= 1.0) & (T < 2.0), 0.3, 0.01)
    df = metrics.compute(synthetic(T, v=v, u=u, saturated=sat, lower=-half, upper=half,
                                   zeta=zeta), CFG, run="r")
    assert value(df, "sat_episodes") == 3
    assert value(df, "sat_episodes_after_T_a") == 2
    assert value(df, "sat_startup_end") == pytest.approx(0.19)
    assert value(df, "sat_start_1") == pytest.approx(1.0)
    assert value(df, "sat_end_1") == pytest.approx(1.5)
    assert value(df, "sat_start_2") == pytest.approx(3.5)
    assert value(df, "sat_end_2") == pytest.approx(4.0)
    assert value(df, "sat_zeta_start_1") == pytest.approx(0.3)
    assert value(df, "sat_widening_1") == pytest.approx(1.0)
    assert value(df, "sat_widening_2") == pytest.approx(0.0)
    assert value(df, "sat_fraction") == pytest.approx(np.mean(sat))
    assert value(df, "peak_abs_v") == 3000.0
    assert value(df, "peak_abs_v_after_T_a") == 30.0
    assert value(df, "peak_abs_u") == 20.0
    np.testing.assert_allclose(value(df, "control_energy"), np.trapezoid(u**2, T), rtol=1e-12)


def test_observer_error_after_T_a():
    d_true = np.sin(3 * T)
    d_hat = d_true + np.where(T < 0.5, 5.0, 0.01)  # a large start-up error is not counted
    df = metrics.compute(synthetic(T, d_hat_2=d_hat, d_true_2=d_true), CFG, run="r")
    np.testing.assert_allclose(value(df, "obs_rmse_2"), 0.01, rtol=1e-9)
    np.testing.assert_allclose(value(df, "obs_max_error_2"), 0.01, rtol=1e-9)
    scale = np.sqrt(np.mean(d_true[T >= 0.5] ** 2))
    np.testing.assert_allclose(value(df, "obs_nrmse_2"), 0.01 / scale, rtol=1e-9)


def test_run_level_metrics_and_truncated_run():
    t = T[T <= 1.5]
    df = metrics.compute(synthetic(t, status="singular"), CFG, run="r", variant="v")
    assert set(df.columns) == set(metrics.COLUMNS)
    assert value(df, "status_code", 0) == 1
    assert value(df, "singularity_time", 0) == pytest.approx(1.5)
    assert value(df, "completed", 0) == 0
    # nothing after T_b = 2 s: not measurable
    assert math.isnan(value(df, "max_abs_zeta_after_T_b"))
    assert math.isnan(value(df, "rms_tracking_error_after_T_b"))
    ok = metrics.compute(synthetic(T), CFG, run="r")
    assert value(ok, "completed", 0) == 1
    assert math.isnan(value(ok, "singularity_time", 0))


def test_worst_over_agents_and_view():
    zeta = np.stack([0.01 * np.ones_like(T), 0.2 * np.ones_like(T)], axis=1)
    df = metrics.compute(synthetic(T, n_agents=2, zeta=zeta), CFG, run="r")
    w = metrics.worst_over_agents(df).set_index("metric")
    assert w.loc["max_abs_zeta_after_T_b", "value"] == pytest.approx(0.2)
    assert w.loc["max_abs_zeta_after_T_b", "worst_agent"] == 2
    assert w.loc["frac_within_F_inf_after_T_b", "value"] == 0.0  # smaller is worse
    assert w.loc["frac_within_F_inf_after_T_b", "worst_agent"] == 2
    assert w.loc["status_code", "worst_agent"] == 0
    assert not any(m.startswith("sat_start_") for m in w.index)
    view = metrics.View(df, "r")
    np.testing.assert_allclose(view.agents("max_abs_zeta_after_T_b"), [0.01, 0.2])
    assert view.status() == "ok"
    assert view.orders("obs_nrmse") == [1, 2]


def test_sat_time_counts_saturated_samples_and_episode_window_keeps_its_tail():
    """sat_time = (number of saturated samples) x sample interval; the window of episode k
    (sat_zeta_peak_k, sat_widening_k, sat_utilisation_k) runs from its start to its end plus
    EPISODE_TAIL_S, inclusive, and no further."""
    assert metrics.EPISODE_TAIL_S == 1.0
    sat = ((T >= 1.0) & (T <= 1.5)) | ((T >= 3.5) & (T <= 3.6))
    n_sat = 51 + 11  # samples 1.00..1.50 and 3.50..3.60
    zeta = np.full(T.size, 0.01)
    zeta[np.isclose(T, 2.5)] = 0.4  # inside the first window (1.5 + 1 s, inclusive)
    zeta[np.isclose(T, 2.51)] = 0.9  # one sample past it
    half = np.ones(T.size)
    half[(T >= 2.4) & (T <= 2.5)] = 1.75  # widening reached only in the tail
    half[(T > 2.5) & (T < 3.0)] = 3.0  # a larger widening just past the window
    df = metrics.compute(synthetic(T, saturated=sat, zeta=zeta, lower=-half, upper=half),
                         CFG, run="r")
    assert value(df, "sat_time") == pytest.approx(n_sat * 0.01, abs=1e-12)
    assert value(df, "sat_zeta_peak_1") == pytest.approx(0.4)
    assert value(df, "sat_widening_1") == pytest.approx(0.75)
    assert value(df, "sat_utilisation_1") == pytest.approx(0.4 / 1.75)
    assert value(df, "sat_widening_2") == pytest.approx(0.0)


def test_every_metric_has_a_meaning_and_its_unit_in_the_glossary():
    """Each metric the module computes (here with saturation episodes, so the ``_k`` ones
    appear) is explained by :mod:`stppc.viz.glossary`, which captions the report's figures."""
    from stppc.viz import glossary

    half = np.where((T > 1.0) & (T < 1.5), 3.0, 1.0)
    v = np.where((T > 1.0) & (T < 1.2), 30.0, 1.0)
    df = metrics.compute(synthetic(T, v=v, u=np.clip(v, -20, 20), saturated=(v > 20) * 1.0,
                                   lower=-half, upper=half), CFG, run="r")
    names = sorted(set(df["metric"]))
    assert any(n.startswith("sat_start_") for n in names)
    unexplained = [n for n in names if glossary.describe(n) == n or glossary.unit_of(n) is None]
    assert not unexplained, unexplained
    assert glossary.describe("obs_nrmse_2") != glossary.describe("obs_nrmse_1")
    assert "d_2" in glossary.describe("obs_nrmse_2")
    assert glossary.describe("no_such_metric") == "no_such_metric"


def test_view_of_a_run_is_the_view_of_its_metrics_table():
    """:meth:`metrics.View.of` looks up the same values as a view of :func:`metrics.compute`'s
    table, on a completed run and on one stopped at its barrier."""
    from stppc.config.scenario import build_problem
    from stppc.engine.simulate import run_rk4
    from tests.conftest import compose_plain

    for over in (["solver.t_end=2"], ["solver.t_end=2", "aux=off"]):
        cfg = compose_plain(over)
        res = run_rk4(build_problem(cfg), progress=False)[0]
        fast, slow = (metrics.View.of(res, cfg, "r"),
                      metrics.View(metrics.compute(res, cfg, run="r"), "r"))
        assert fast.n_agents == slow.n_agents == 3
        assert fast._v.keys() == slow._v.keys() and len(fast._v) > 50
        np.testing.assert_array_equal(list(fast._v.values()), list(slow._v.values()))
