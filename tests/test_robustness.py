"""Tests of stppc.analysis.robustness and the robustness stage: ranges and design, configs of a design
point, statistics (intervals, first-order index, sensitivity), calibration errors, and small
end-to-end sweeps."""

import copy
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from stppc.analysis import comparison, metrics
from stppc.analysis import robustness as rob
from stppc.analysis.claims import Thresholds
from stppc.analysis.robustness import simulation as rob_sim
from stppc.analysis.robustness import statistics as rob_stats
from stppc.errors import ConfigError
from stppc.stages.robustness import robustness_stage
from stppc.store import io, tracking
from tests.stage_configs import compose_stage, run_module

pytestmark = [pytest.mark.cli]


def compose_robustness(overrides=()) -> dict:
    import pipelines.robustness  # noqa: F401  (registers robustness_schema)

    return compose_stage("robustness", overrides)


@pytest.fixture(scope="module")
def rcfg():
    return compose_robustness()


@pytest.fixture(scope="module")
def params(rcfg):
    return rob.parameters(rcfg["robustness"]["parameters"])


SMALL = ["robustness.samples=8", "robustness.calibration.top=5",
         "robustness.calibration.maxiter=1", "robustness.check_samples=1", "solver.t_end=8.0"]


# ----------------------------------------------------------------------------- ranges
def test_every_range_has_a_register_id_and_a_reason(rcfg, params):
    ids = {p.register for p in params}
    assert {"A1", "A3", "A4", "A5", "A6", "A7", "A8", "A14", "A15"} <= ids
    assert all(len(p.reason) >= 10 for p in params)
    not_sampled = rcfg["robustness"]["not_sampled"]
    for key in ("A9", "A10", "A11", "A12", "readings"):
        assert len(not_sampled[key]) > 20


def test_default_point_lies_inside_every_range(rcfg, params):
    d = rob.default_values(rcfg, params)
    for p in params:
        assert d[p.name] is not None, p.name
        assert 0.0 <= p.unit(d[p.name]) <= 1.0, (p.name, d[p.name])


@pytest.mark.parametrize("entry, key", [
    ({"kind": "normal", "register": "A1", "key": "plant.mass", "reason": "x", "low": 0,
      "high": 1}, "kind"),
    ({"kind": "uniform", "register": "A1", "key": "plant.mass", "reason": "x", "low": 2,
      "high": 1}, "low"),
    ({"kind": "loguniform", "register": "A1", "key": "plant.mass", "reason": "x", "low": 0,
      "high": 1}, "low"),
    ({"kind": "uniform", "register": "A1", "key": "plant.mass", "reason": "", "low": 0,
      "high": 1}, "reason"),
    ({"kind": "choice", "register": "A14", "key": "controller.beta", "reason": "x",
      "choices": [1.0]}, "choices"),
])
def test_bad_range_names_the_key(entry, key):
    with pytest.raises(ConfigError) as e:
        rob.parameters({"bad": entry})
    assert e.value.key == f"robustness.parameters.bad.{key}"


def test_unknown_config_key_names_the_parameter(rcfg):
    bad = {"x": {"kind": "uniform", "register": "A1", "key": "plant.mas", "reason": "typo",
                 "low": 0.5, "high": 2.0}}
    with pytest.raises(ConfigError) as e:
        rob.check_keys(rcfg, rob.parameters(bad))
    assert e.value.key == "robustness.parameters.x.key" and e.value.value == "plant.mas"


def test_value_and_unit_are_inverse():
    u = np.array([0.0, 0.1, 0.5, 0.9, 1.0])
    lin = rob.Parameter("a", "A1", "plant.mass", "uniform", 0.5, 2.0)
    log = rob.Parameter("b", "A3", "plant.friction", "loguniform", 0.5, 30.0)
    for p in (lin, log):
        back = [p.unit(p.value(x)) for x in u]
        np.testing.assert_allclose(back, u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.value(0.5), math.sqrt(0.5 * 30.0), rtol=1e-12)
    ch = rob.Parameter("c", "A14", "controller.beta", "choice", choices=[0.5, 1.0])
    assert [ch.value(x) for x in (0.0, 0.49, 0.5, 1.0)] == [0.5, 0.5, 1.0, 1.0]
    assert ch.unit(1.0) == 0.75 and math.isnan(lin.unit(3.0))


def test_design_is_seeded_space_filling_and_a_power_of_two(params):
    a = rob.design(params, 64, seed=3)
    assert a.shape == (64, len(params))
    assert np.all((a >= 0) & (a < 1))
    np.testing.assert_array_equal(a, rob.design(params, 64, seed=3))
    assert not np.allclose(a, rob.design(params, 64, seed=4))
    # balance of a Sobol net: each half of each axis holds exactly half the points
    np.testing.assert_array_equal((a < 0.5).sum(axis=0), 32)
    with pytest.raises(ConfigError) as e:
        rob.design(params, 100, seed=0)
    assert e.value.key == "robustness.samples"


# ----------------------------------------------------------------------------- configs
def test_point_config_sets_keys_mirrors_shared_gains_and_scales_limits(rcfg, params):
    cfg = copy.deepcopy(rcfg)
    # a pendulum whose torque demand is J y0'' only: peak J A omega^2 = 0.375 J
    cfg["plant"].update(gravity=0.0, friction=0.0)
    vals = rob.unit_values(params, np.full(len(params), 0.5))
    vals["friction"] = 0.0
    pt = rob.make_point(cfg, params, 0, rob.SOBOL, vals, 0.01, point_mass=True)
    m, l_ = vals["mass"], vals["length"]
    assert pt.stppc["plant"]["inertia"] == pytest.approx(m * l_ ** 2, rel=1e-12)
    peak = 0.375 * m * l_ ** 2
    np.testing.assert_allclose(pt.stppc["saturation"]["u_max"], vals["u_max_ratio"] * peak,
                               rtol=1e-5)
    np.testing.assert_allclose(pt.stppc["saturation"]["u_min"], vals["u_min_ratio"] * peak,
                               rtol=1e-5)
    for run in (pt.stppc, pt.baseline):
        assert run["controller"]["r"] == [vals["r1"], vals["r2"]]
        assert run["controller"]["beta"] == vals["beta"]
        assert run["solver"]["sample_dt"] == 0.01
        assert run["disturbance"]["components"][1]["omega"] == vals["d2_omega"]
    assert pt.stppc["controller"]["name"] == "stppc"
    assert pt.baseline["controller"]["name"] == "ptftc"
    assert pt.baseline["controller"]["T_p"] == vals["T_p"]
    assert pt.stppc["controller"]["T_p"] == rcfg["controller"]["T_p"]  # baseline-only key
    assert pt.baseline_unsat["saturation"]["u_max"] >= 1e8
    topo = params[[p.name for p in params].index("topology")]
    chosen = topo.choices[vals["topology"]]
    assert pt.stppc["topology"]["pins"] == chosen["pins"]
    assert pt.stppc["topology"]["edges"] == chosen["edges"]
    # the stage config itself is untouched
    assert rcfg["controller"]["r"] == [1.0, 1.0] and rcfg["plant"]["friction"] == 25.0


def test_default_point_is_the_configured_scenario(rcfg, params):
    pt = rob.make_point(rcfg, params, -1, rob.DEFAULT, None, 0.01, point_mass=True)
    for k in ("plant", "topology", "saturation", "disturbance", "controller"):
        assert pt.stppc[k] == rcfg[k]
    assert pt.baseline["controller"] == rcfg["baseline"]


# ----------------------------------------------------------------------------- statistics
def test_wilson_and_clopper_pearson_intervals():
    z = stats.norm.ppf(0.975)
    for k, n in ((0, 512), (37, 64), (64, 64)):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        f, lo, hi = rob.proportion_ci(k, n, 0.95, "wilson")
        assert f == p
        np.testing.assert_allclose([lo, hi], [max(0, centre - half), min(1, centre + half)],
                                   rtol=0, atol=1e-9)
    _, lo, hi = rob.proportion_ci(0, 512, 0.95, "exact")
    assert lo == 0.0
    np.testing.assert_allclose(hi, 1 - 0.025 ** (1 / 512), rtol=1e-9)


def test_first_order_index_of_decisive_irrelevant_and_constant_inputs():
    rng = np.random.default_rng(0)
    x, noise = rng.random(512), rng.random(512)
    y = (x > 0.6).astype(float)
    assert rob.first_order_index(x, y, bins=8) > 0.85
    assert abs(rob.first_order_index(noise, y, bins=8)) < 0.03
    assert math.isnan(rob.first_order_index(x, np.ones(512)))
    cat = rng.integers(0, 3, 512)
    assert rob.first_order_index(cat, (cat == 1).astype(float), categorical=True) > 0.99


@pytest.mark.unit
def test_rbd_fast_and_the_binned_index_agree_on_a_known_first_order_structure():
    """y = 1[x1 > 0.5], x2 irrelevant, on a scrambled Sobol sample as the stage's: S1(x1) = 1,
    S1(x2) = 0. RBD-FAST sums the first M = 10 harmonics of the reordered outputs, and a
    square wave keeps 8 / pi^2 (1 + 1/9 + 1/25 + 1/49 + 1/81) = 0.96 of its variance there: a
    bias of 0.04 on x1; the binned index is exact for a step on a bin edge. Agreement within
    0.1 allows that bias and the spread of either estimator for an irrelevant input (below
    min_index = 0.05 at 512 points)."""
    from scipy.stats import qmc

    u = qmc.Sobol(2, scramble=True, seed=0).random(512)
    y = (u[:, 0] > 0.5).astype(float)
    s1, lo, hi = rob.rbd_fast_index(u, y, harmonics=10, resamples=100, seed=0)
    binned = np.array([rob.first_order_index(u[:, i], y, bins=8) for i in range(2)])
    assert s1[0] > 0.9 and abs(s1[1]) < 0.05 and abs(binned[1]) < 0.05
    np.testing.assert_allclose(s1, binned, rtol=0, atol=0.1)
    assert (lo <= s1).all() and (s1 <= hi).all() and lo[0] > 0.05 and lo[1] < 0.05


@pytest.mark.unit
def test_rbd_fast_index_is_salibs_estimate_and_undefined_for_a_constant_outcome():
    from SALib.analyze import rbd_fast

    rng = np.random.default_rng(3)
    X = rng.random((256, 3))
    y = (X[:, 1] + 0.3 * rng.random(256) > 0.7).astype(float)
    s1, lo, hi = rob.rbd_fast_index(X, y, harmonics=10, resamples=50, seed=1)
    ref = rbd_fast.analyze({"num_vars": 3, "names": ["a", "b", "c"],
                            "bounds": [[0, 1]] * 3}, X, y, M=10, num_resamples=2, seed=1)
    np.testing.assert_allclose(s1, ref["S1"], rtol=1e-12)
    assert np.argmax(s1) == 1 and (hi - lo > 0).all()
    assert np.isnan(rob.rbd_fast_index(X, np.ones(256))[0]).all()
    # M is capped so that the bias correction of SALib's half-samples stays small
    assert rob.rbd_harmonics(64, 10) == 4 and rob.rbd_harmonics(512, 10) == 10


def _salib_s1(x, y, m):
    """SALib's RBD-FAST index of one sample, step by step (0 for a constant y)."""
    from SALib.analyze import rbd_fast

    if np.all(y == y[0]):
        return 0.0
    s1 = rbd_fast.compute_first_order(rbd_fast.permute_outputs(x, y), m)
    return float(rbd_fast.unskew_S1(s1, m, y.size))


@pytest.mark.unit
@pytest.mark.parametrize("n", [64, 512])
def test_rbd_s1_over_resamples_is_salibs_index_of_each_resample(n):
    """The batched index equals SALib's, resample by resample, to the last bit: on bootstrap
    resamples of a Sobol design (with repeated x, so the order of ties counts), on a rare
    binary outcome (some resamples constant: 0) and on a continuous one; and the bootstrap
    standard error the robustness stage reports is the one of SALib's function applied to
    each resample in turn (the stage's former, unbatched path)."""
    from scipy import stats
    from scipy.stats import qmc

    u = qmc.Sobol(2, scramble=True, seed=1).random(n)
    rng = np.random.default_rng(5)
    idx = rng.integers(0, n, (300, n))
    m = rob.rbd_harmonics(n, 10)
    rare = u[:, 0] >= np.sort(u[:, 0])[-2]  # two points: about e^-2 of the resamples miss both
    for y in (rare.astype(float), np.sin(6 * u[:, 0]) + 0.1 * u[:, 1]):
        xs, ys = u[idx, 0], y[idx]
        got = rob.rbd_s1(xs, ys, m)
        ref = np.array([_salib_s1(a, b, m) for a, b in zip(xs, ys)])
        assert np.array_equal(got, ref)
        assert got.shape == (300,) and np.array_equal(rob.rbd_s1(xs.T, ys.T, m, axis=0), ref)
        kw = {"paired": True, "n_resamples": 200, "confidence_level": 0.95,
              "method": "percentile"}
        batched = stats.bootstrap((u[:, 0], y), lambda a, b, axis=-1: rob.rbd_s1(a, b, m, axis),
                                  vectorized=True, rng=np.random.default_rng(2), **kw)
        one_by_one = stats.bootstrap((u[:, 0], y), lambda a, b: _salib_s1(a, b, m),
                                     vectorized=False, rng=np.random.default_rng(2), **kw)
        assert batched.standard_error == one_by_one.standard_error
    assert (~rare[idx].any(axis=1)).sum() > 10  # constant resamples were among them


@pytest.mark.unit
def test_level_index_of_a_categorical_parameter_with_its_interval():
    rng = np.random.default_rng(4)
    cat = rng.integers(0, 7, 256)
    y = (cat == 2).astype(float)
    est, lo, hi = rob.level_index(cat, y, resamples=200, seed=0)
    np.testing.assert_allclose(est, 1.0, atol=1e-12)  # the levels explain all of it
    assert lo <= est <= hi
    other = rng.integers(0, 7, 256)
    est, lo, hi = rob.level_index(other, y, resamples=200, seed=0)
    assert abs(est) < 0.05 and lo < 0.05  # the bias correction removes eta^2's (K-1)/(n-1)
    assert math.isnan(rob.level_index(cat, np.zeros(256))[0])
    # the vectorised statistic equals the scalar binned index over the same groups
    np.testing.assert_allclose(rob.correlation_ratio(other, y),
                               rob.first_order_index(other, y, categorical=True), rtol=1e-12)


@pytest.mark.unit
def test_decides_needs_the_interval_above_min_index():
    part = [{"first_order": 0.3, "first_order_low": 0.04, "first_order_binned": 0.3},
            {"first_order": 0.1, "first_order_low": 0.08, "first_order_binned": 0.1}]
    rob_stats._rank(part, 0.05)
    assert [p["rank"] for p in part] == [1, 2]
    assert not part[0]["decides"] and not part[1]["decides"]
    part[0]["first_order_low"] = 0.06
    rob_stats._rank(part, 0.05)
    assert part[0]["decides"] and not part[1]["decides"]
    part[0]["first_order_binned"] = 0.01  # the cross-check disagrees: RBD-FAST alone is not enough
    rob_stats._rank(part, 0.05)
    assert not part[0]["decides"]


def _synthetic_samples(params, n=256, seed=1):
    u = rob.design(params, n, seed)
    rows = []
    for i, row in enumerate(u):
        vals = rob.unit_values(params, row)
        base = {p.name: (p.label(vals[p.name]) if p.categorical else vals[p.name])
                for p in params}
        for ctrl in rob.CONTROLLERS:
            r = {"sample": i, "design": rob.SOBOL, "controller": ctrl, "status": "ok", **base}
            for k in rob.CLAIM_IDS:
                r[f"claim{k}"] = None if (k == 4 and ctrl == "stppc") else True
                r[f"claim{k}_value"] = 0.0
            # claim 3 of STPPC: decided by friction; its measured value grows with the mass
            r["claim3"] = bool(vals["friction"] > 5.0) if ctrl == "stppc" else False
            r["claim3_value"] = vals["mass"] + 0.01 * vals["length"]
            # claim 4: decided by the baseline's T_p jointly with the upper limit
            r["claim4"] = (bool((vals["T_p"] > 3.0) == (vals["u_max_ratio"] > 0.9))
                           if ctrl == "ptftc" else None)
            rows.append(r)
    return rob_sim._frame(rows), u


def test_sensitivity_finds_the_deciding_parameter_and_the_pair(params):
    samples, _ = _synthetic_samples(params)
    sens = rob.sensitivity(samples, params, bins=8, min_index=0.05)
    dec = rob.deciders(sens).set_index(["claim", "controller"])
    assert dec.loc[(3, "stppc"), "decides"] == "friction"
    assert dec.loc[(3, "stppc"), "first_order"] > 0.8
    assert dec.loc[(3, "stppc"), "first_order_low"] >= 0.05
    assert dec.loc[(3, "stppc"), "estimator"] == rob.RBD_FAST
    assert dec.loc[(3, "stppc"), "moves_value"] == "mass"
    assert dec.loc[(4, "ptftc"), "top_pair"] == "u_max_ratio*T_p"
    assert dec.loc[(4, "ptftc"), "top_pair_index"] > 0.6
    # an interaction without main effects decides nothing on its own
    assert pd.isna(dec.loc[(4, "ptftc"), "decides"])
    assert pd.isna(dec.loc[(1, "stppc"), "decides"])  # always holds: nothing to decide
    main = sens[sens["kind"] == "main"]
    assert set(main.loc[main["parameter"] == "topology", "estimator"]) == {rob.CORRELATION_RATIO}
    assert not sens.loc[sens["kind"] == "pair", "decides"].any()  # no interval: never decides
    ok = main["first_order"].notna()
    assert (main.loc[ok, "first_order_low"] <= main.loc[ok, "first_order"]).all()
    # baseline-only parameters cannot change STPPC's runs
    assert main[(main["controller"] == "stppc") & (main["parameter"] == "T_p")][
        "first_order"].isna().all()
    fr = rob.fractions(samples)
    row = fr[(fr["claim"] == 3) & (fr["controller"] == "stppc")].iloc[0]
    assert row["n"] == 256 and row["ci_low"] <= row["fraction"] <= row["ci_high"]
    assert set(fr[fr["claim"] == 4]["controller"]) == {"ptftc"}


def test_sensitivity_figure_has_two_panels_per_controller(params):
    samples, _ = _synthetic_samples(params, n=64)
    from stppc.viz.robustness import sensitivity_figure

    fig = sensitivity_figure(rob.sensitivity(samples, params))
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert len(panels) == 4
    assert "claim 3" in " ".join(t.get_text() for t in panels[0].get_yticklabels())


@pytest.mark.unit
def test_sensitivity_figure_shows_no_negative_index_and_its_colour_bar_matches(params):
    """RBD-FAST's indices near 0 come out slightly negative: the heatmap writes them as
    '≈0' on grey, never as a negative number against a colour bar that starts at 0, and the
    colour bar spans every number written."""
    from stppc.viz.robustness import NEAR_ZERO, decision_table, sensitivity_figure

    samples, _ = _synthetic_samples(params, n=64)
    sens = rob.sensitivity(samples, params, resamples=20)
    main = sens["kind"] == "main"
    sens.loc[main & (sens["parameter"] == "mass"), ["first_order", "first_order_low"]] = -0.07
    fig = sensitivity_figure(sens)
    panels = [ax for ax in fig.axes if ax.get_title()]
    for ax in panels[0::2]:  # the first-order panels
        texts = [t.get_text() for t in ax.texts]
        assert NEAR_ZERO in texts
        assert not any(t.startswith(("-", "\u2212")) for t in texts), texts
        im = ax.images[0]
        lo, hi = im.get_clim()
        assert lo == 0.0
        nums = [float(t) for t in texts if t != NEAR_ZERO]
        assert all(0.0 <= v <= hi for v in nums)
        assert np.nanmin(im.get_array().filled(np.nan), initial=0.0) >= 0.0
    table = decision_table(sens)
    assert list(table.columns) == ["claim", "controller", "fraction holding",
                                   "deciding parameter", "first-order index [interval]"]
    t = table.set_index(["claim", "controller"])
    assert t.loc[(1, "stppc"), "deciding parameter"] == "always holds: nothing to explain"
    assert t.loc[(3, "stppc"), "deciding parameter"].startswith("friction (A3: plant.friction)")
    assert t.loc[(4, "ptftc"), "deciding parameter"].startswith("none: no parameter's index")


# ----------------------------------------------------------------------------- calibration
def _view(rows):
    df = pd.DataFrame([("r", "stppc", "v", a, m, v, "") for a, m, v in rows],
                      columns=metrics.COLUMNS)
    return metrics.View(df, "r")


def test_match_errors_count_only_visible_episodes():
    f_inf = 0.05
    rows = [(0, "status_code", 0.0)]
    for a, enter, zb in ((1, 0.3, 0.1), (2, 0.7, 0.02)):
        rows += [(a, "t_enter_bounds", enter), (a, "abs_zeta_at_T_b", zb)]
    # episodes of follower 1: visible at 7.2 s and 13 s, a blip at 11.9 s (no fluctuation)
    for k, (start, rise, widen) in enumerate(((7.2, 0.2, 1.0), (11.9, 0.01, 1.0),
                                              (13.0, 0.3, 2.0)), 1):
        rows += [(1, f"sat_start_{k}", start), (1, f"sat_end_{k}", start + 0.5),
                 (1, f"sat_zeta_start_{k}", 0.1), (1, f"sat_zeta_peak_{k}", 0.1 + rise),
                 (1, f"sat_widening_{k}", widen)]
    ctl = {"T_a": 0.56, "F_inf": f_inf}
    cal = rob.CalibrationSettings()
    e = rob.match_errors(_view(rows), ctl, Thresholds(), cal)
    np.testing.assert_allclose([e["err_sat_7"], e["err_sat_12"], e["err_entry"], e["err_conv"]],
                               [0.2, 1.0, 0.14, 1.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(e["objective"], 0.04 + 1.0 + (0.14 / 0.56) ** 2 + 1.0,
                               rtol=1e-12)
    failed = rob.match_errors(_view(rows[1:] + [(0, "status_code", 1.0)]), ctl, Thresholds(),
                              cal)
    np.testing.assert_allclose(failed["objective"] - e["objective"], cal.failure_penalty,
                               rtol=1e-12)


# ----------------------------------------------------------------------------- end to end
def test_default_verdicts_same_at_fine_and_coarse_output(rcfg, params):
    s = rob.settings_of(rcfg)
    s.check_samples = 0
    check = rob.sampling_check(rcfg, params, rob.design(params, 2, s.seed), s,
                               rob.thresholds_of(rcfg), s.calibration)
    assert check["sample_dts"] == [0.001, 0.01]
    assert check["default_same"], check["default_verdicts"]
    assert check["verdicts_compared"] == 13  # 6 claims of each controller + claim 4


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """(config, directory, record) of a finished robustness stage of :data:`SMALL`."""
    cfg = compose_robustness(SMALL)
    out = tmp_path_factory.mktemp("robustness")
    return cfg, out, robustness_stage(cfg, out)


@pytest.mark.slow
def test_stage_writes_tables_and_reuses_a_finished_run(small_run):
    cfg, tmp_path, rec = small_run
    assert rec["status"] == "ok" and rec["n_samples"] == 8
    files = {p.name for p in tmp_path.iterdir()}
    assert set(rob.FILES) | {tracking.RECORD_NAME} <= files
    fr = io.read_parquet(tmp_path / "robustness.parquet")
    assert list(fr.columns[:7]) == ["claim", "controller", "n", "holds", "fraction", "ci_low",
                                    "ci_high"]
    assert len(fr) == 13 and (fr["n"] == 8).all()
    assert ((fr["ci_low"] <= fr["fraction"]) & (fr["fraction"] <= fr["ci_high"])).all()
    samples = io.read_parquet(tmp_path / "samples.parquet")
    assert len(samples) == 2 * (8 + 2)
    assert set(samples["design"]) == {rob.SOBOL, rob.DEFAULT, rob.CALIBRATED}
    assert samples["status"].isin(["ok", "singular", "diverged"]).all()
    # the holds counts are those of the samples
    st = samples[(samples["design"] == rob.SOBOL) & (samples["controller"] == "stppc")]
    assert fr.set_index(["claim", "controller"]).loc[(1, "stppc"), "holds"] == st["claim1"].sum()
    cal = io.read_parquet(tmp_path / "calibration.parquet")
    par = cal[cal["kind"] == "parameter"].set_index("name")
    assert pd.isna(par.loc["T_p", "calibrated"])  # baseline only
    mass = float(par.loc["mass", "calibrated"])
    assert 0.5 <= mass <= 2.0
    n_good = par.loc["mass", "good_fits"]
    assert n_good >= 0 and (n_good == 0) == pd.isna(par.loc["mass", "good_fit_range"])
    assert set(cal["kind"]) == {"parameter", "target", "claim"}
    sens = io.read_parquet(tmp_path / "sensitivity.parquet")
    assert set(sens["kind"]) == {"main", "pair"}
    again = robustness_stage(cfg, tmp_path)
    assert again.get("reused") is True
    assert again["config_hash"] == rec["config_hash"]


@pytest.mark.slow
def test_stage_writes_the_design_points_listed_in_the_record(small_run, capsys):
    """robustness_design_points.parquet: one row per point (Sobol and default) and design,
    the rows robustness_designs.parquet counts; listed in the record's manifest."""
    from stppc.store import commit as store
    from stppc.store import runs

    cfg, out, rec = small_run
    pts = io.read_parquet(out / rob.DESIGN_POINTS_FILE)
    assert list(pts.columns) == list(rob.DESIGN_POINT_COLUMNS)
    # the two main runs, then every design of the registry (and its readings), in order
    labels = ["stppc", "ptftc", *(comparison.design_label(r)
                                  for r in comparison.design_runs(cfg))]
    assert {"lcppc", "awbs", "awbs[lambda_form=linear]"} <= set(labels)
    assert list(pts["controller"].drop_duplicates()) == labels
    assert len(pts) == len(labels) * (8 + 1)
    assert set(pts["design"]) == {rob.SOBOL, rob.DEFAULT}
    assert pts["status"].isin(["ok", "singular", "diverged"]).all()
    assert (pts["completes"] == (pts["status"] == "ok")).all()
    assert pts.loc[~pts["completes"], "rms"].isna().all()
    fr = io.read_parquet(out / rob.DESIGNS_FILE).set_index(["controller", "outcome"])
    sob = pts[pts["design"] == rob.SOBOL]
    for label, d in sob.groupby("controller"):
        for o in rob.DESIGN_OUTCOMES:
            assert fr.loc[(label, o), "holds"] == d[o].sum() and fr.loc[(label, o), "n"] == 8
        rms = d.loc[d["completes"], "rms"]
        med = fr.loc[(label, "rms_tracking_error_after_T_b"), "median"]
        assert (med == rms.median()) if len(rms) else pd.isna(med)
    assert rob.DESIGN_POINTS_FILE in rec["files"] and not store.verify(out)
    assert runs.main(["show", str(out)]) == 0
    files = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("files"))
    assert rob.DESIGN_POINTS_FILE in files.split()


@pytest.mark.slow
def test_cli_bad_input_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "rob"
    r = run_module("pipelines.robustness", "robustness.samples=100", f"out_dir={out}",
                   timeout=300)
    assert r.returncode == 2
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "robustness.samples" in lines[0] and "100" in lines[0]
    assert not out.exists() or not any(out.iterdir())
