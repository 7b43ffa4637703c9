"""Preflight: size estimates from the plain config, and clear refusals of work that does not
fit the machine (memory, disk, steps), overridable with force_size."""

import copy
import shutil
import time
from collections import namedtuple

import pytest

from stppc.engine import preflight
from stppc.errors import ConfigError


def _with(cfg, **keys):
    c = copy.deepcopy(cfg)
    for dotted, value in keys.items():
        sec, name = dotted.split("__")
        c[sec][name] = value
    return c


def test_estimate_of_the_paper_run(cfg):
    est = preflight.estimate(cfg)
    assert (est.steps, est.samples, est.agents, est.order, est.n_runs) == (20000, 20001, 3, 2, 1)
    assert est.solver == "rk4"
    assert est.output_bytes == 20001 * 3 * (13 + 8 * 2) * 8
    # the real file is 13.9 MB, the real peak about 80 MB: the estimate is of that order
    assert 10e6 < est.disk_bytes < 20e6
    assert 50e6 < est.memory_bytes < 200e6
    assert est.seconds < preflight.PROGRESS_AFTER_S
    line = preflight.describe(est)
    assert "\n" not in line and "3 agents" in line and "20,000 RK4 steps" in line


def test_estimate_scales_linearly_in_agents_and_samples(cfg):
    one = preflight.estimate(_with(cfg, topology__n_agents=100))
    two = preflight.estimate(_with(cfg, topology__n_agents=200))
    assert two.steps == one.steps and two.samples == one.samples
    assert two.output_bytes == 2 * one.output_bytes
    o = preflight.MEMORY_OVERHEAD
    assert two.memory_bytes - o == pytest.approx(2 * (one.memory_bytes - o), rel=1e-6)
    assert two.disk_bytes == pytest.approx(2 * one.disk_bytes, rel=0.01)
    assert two.seconds == pytest.approx(2 * one.seconds, rel=1e-6)
    # twice the samples (half the sample spacing) at the same steps
    dense = preflight.estimate(_with(cfg, topology__n_agents=100, solver__sample_dt=5e-4,
                                     solver__dt=5e-4))
    assert dense.samples == 2 * one.samples - 1 and dense.steps == 2 * one.steps
    assert dense.memory_bytes - o == pytest.approx(2 * (one.memory_bytes - o), rel=1e-3)
    assert dense.disk_bytes == pytest.approx(2 * one.disk_bytes, rel=1e-3)
    # steps alone: a finer dt with the same output adds no memory
    fine = preflight.estimate(_with(cfg, topology__n_agents=100, solver__dt=1e-4))
    assert fine.steps == 10 * one.steps and fine.samples == one.samples
    assert fine.memory_bytes == one.memory_bytes
    # runs multiply everything
    batch = preflight.estimate(_with(cfg, topology__n_agents=100), n_runs=4)
    assert batch.memory_bytes - o == pytest.approx(4 * (one.memory_bytes - o), rel=1e-6)
    assert batch.disk_bytes == pytest.approx(4 * one.disk_bytes, rel=1e-6)
    # a higher order has more channels per sample
    assert preflight.estimate(_with(cfg, plant__order=3)).output_bytes == 20001 * 3 * 37 * 8


@pytest.mark.parametrize("key, value", [("solver.dt", 1e-7), ("solver.t_end", 1e6),
                                        ("topology.n_agents", 100000)])
def test_check_refuses_runaway_work_quickly_naming_the_key(cfg, tmp_path, key, value):
    sec, name = key.split(".")
    cfg[sec][name] = value
    start = time.perf_counter()
    with pytest.raises(ConfigError) as err:
        preflight.check(cfg, tmp_path / "run")
    assert time.perf_counter() - start < 5.0  # hang guard only: it takes microseconds
    assert err.value.key == key and err.value.value == value
    msg = str(err.value)
    assert "force_size=true" in msg
    if key == "solver.dt":
        assert "steps per run" in msg
    else:
        assert "of memory" in msg and "available" in msg and "on disk" in msg
        assert " TB" in msg or " GB" in msg
    assert not (tmp_path / "run").exists()


def test_all_three_at_once_names_one_key(cfg, tmp_path):
    cfg["solver"].update(dt=1e-7, t_end=1e6)
    cfg["topology"]["n_agents"] = 100000
    start = time.perf_counter()
    with pytest.raises(ConfigError) as err:
        preflight.check(cfg, tmp_path)
    assert time.perf_counter() - start < 5.0
    # memory is exceeded first; of its keys t_end is furthest from the paper (5e4 x)
    assert err.value.key == "solver.t_end"


def test_force_size_lets_an_oversized_estimate_pass(cfg, tmp_path):
    cfg["topology"]["n_agents"] = 100000
    est = preflight.check(cfg, tmp_path, force_size=True)
    assert est.memory_bytes > preflight.available_memory()
    cfg["force_size"] = True  # the config key is the default
    assert preflight.check(cfg, tmp_path) == est
    with pytest.raises(ConfigError):
        preflight.check(cfg, tmp_path, force_size=False)


def test_paper_run_passes(cfg, tmp_path):
    assert preflight.check(cfg, tmp_path / "a" / "b") == preflight.estimate(cfg)
    assert preflight.check(cfg, None).steps == 20000
    assert not (tmp_path / "a").exists()  # nothing is created


def test_check_refuses_when_the_disk_is_too_small(cfg, tmp_path, monkeypatch):
    usage = namedtuple("usage", "total used free")
    seen = []

    def small_disk(path):
        seen.append(path)
        return usage(10**9, 10**9 - 10**6, 10**6)

    monkeypatch.setattr(shutil, "disk_usage", small_disk)
    cfg["topology"]["n_agents"] = 30
    with pytest.raises(ConfigError) as err:
        preflight.check(cfg, tmp_path / "new" / "run")
    assert err.value.key == "topology.n_agents"
    assert "on disk, 1 MB free" in str(err.value) and "force_size=true" in str(err.value)
    assert seen == [tmp_path]  # the nearest existing directory of out_dir
    assert preflight.check(cfg, tmp_path, force_size=True).disk_bytes > 10**6


def test_check_refuses_when_memory_is_short(cfg, tmp_path, monkeypatch):
    monkeypatch.setattr(preflight, "available_memory", lambda: 10**8)
    cfg["solver"]["sample_dt"] = 1e-3
    cfg["topology"]["n_agents"] = 30  # about 350 MB
    with pytest.raises(ConfigError) as err:
        preflight.check(cfg, tmp_path)
    assert err.value.key == "topology.n_agents"
    assert "100 MB available" in str(err.value)


def test_check_refuses_an_output_location_that_is_a_file(cfg, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    for where in (f, f / "below"):
        with pytest.raises(ConfigError) as err:
            preflight.check(cfg, where)
        assert err.value.key == "out_dir"
    # not a size refusal: force_size does not override it
    with pytest.raises(ConfigError):
        preflight.check(cfg, f, force_size=True)


def test_bad_values_are_named(cfg):
    for key, value in [("solver.dt", 0.0), ("solver.t_end", "long"), ("topology.n_agents", 0),
                       ("solver.sample_dt", float("nan"))]:
        c = copy.deepcopy(cfg)
        sec, name = key.split(".")
        c[sec][name] = value
        with pytest.raises(ConfigError) as err:
            preflight.estimate(c)
        assert err.value.key == key


def test_solve_ivp_estimate_uses_max_step(cfg):
    cfg["solver"].update(name="solve_ivp", max_step=0.01)
    est = preflight.estimate(cfg)
    assert est.solver == "solve_ivp" and est.steps == 2000 and est.samples == 20001
    cfg["solver"]["max_step"] = 1e-7
    with pytest.raises(ConfigError) as err:
        preflight.check(cfg, None)
    assert err.value.key == "solver.max_step"
