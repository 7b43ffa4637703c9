"""The benchmark's JAX peer (stppc.analysis.peers.jax_loop): the engine's closed loop within
1e-12 relative, the same statuses, what it refuses, and the bench without JAX.

The tests that run JAX run in a forked child of the test process (:func:`in_child`): JAX
starts threads when it loads, and a process that has them must not fork, which the other tests
of the same worker do (their stages run in forked children)."""

import copy
import importlib.util
import os
import traceback

import numpy as np
import pytest

from stppc.analysis import bench
from stppc.analysis.peers import jax_loop


@pytest.mark.unit
@pytest.mark.parametrize("key,value", [("controller.aux_top", "integrated"),
                                       ("controller.F_form", "exponential"),
                                       ("controller.name", "ptftc"), ("plant.kind", "chain"),
                                       ("leader.kind", "smooth_step")])
def test_a_config_the_peer_does_not_write_is_named(paper_cfg, key, value):
    cfg = copy.deepcopy(paper_cfg)
    group, leaf = key.split(".")
    cfg[group][leaf] = value
    assert jax_loop.unsupported(paper_cfg) == []
    assert any(f"{key.split('.')[-1]}={value!r}" in w for w in jax_loop.unsupported(cfg))


@pytest.mark.unit
def test_a_failure_in_the_child_fails_the_test():
    with pytest.raises(AssertionError, match="ZeroDivisionError"):
        in_child(lambda: 1 / 0)


def test_without_jax_the_bench_says_so_in_one_row(paper_cfg, monkeypatch):
    monkeypatch.setattr(jax_loop, "available", lambda: "JAX not installed (jax)")
    said = []
    rows = bench.bench_peer_jax(paper_cfg, [], bench.Sizes.tiny(), progress=said.append)
    assert [(r["case"], r["parameter"], r["setting"]) for r in rows] == [
        ("peer_jax", "skipped", "JAX not installed (jax)")]
    assert said == ["[bench] peer_jax: skipped: JAX not installed (jax)"]


def in_child(fn, *args):
    """Run ``fn(*args)`` in a forked child and fail here with its traceback if it raised: the
    child may load JAX, this process never does."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report and leave without running pytest's exit handlers
        os.close(r)
        try:
            fn(*args)
            msg = b""
        except BaseException:  # noqa: BLE001 (every failure goes to the parent)
            msg = traceback.format_exc().encode()
        os.write(w, msg or b"ok")
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as fh:
        out = fh.read().decode()
    os.waitpid(pid, 0)
    assert out == "ok", out


needs_jax = pytest.mark.skipif(importlib.util.find_spec("jax") is None,
                               reason="JAX not installed (the extra peers)")


def _engine_batch(cfg, c1, umax, sample_dt):
    from stppc.config.scenario import build_problem
    from stppc.engine.simulate import run_rk4

    p = build_problem(cfg)
    return run_rk4(bench.batch_problem(p, len(c1), sample_dt, draws=(c1, umax)),
                   parallel=False)


@needs_jax
@pytest.mark.timeout(600)
def test_the_peer_is_the_engine_within_1e_12_on_2_s(paper_cfg):
    in_child(_peer_is_the_engine, paper_cfg)


def _peer_is_the_engine(paper_cfg):
    cfg = copy.deepcopy(paper_cfg)
    cfg["solver"].update(t_end=2.0, dt=1e-3, sample_dt=0.01)
    c1, umax = [48.0, 52.0, 56.0], [20.0, 17.5, 30.0]
    eng = _engine_batch(cfg, c1, umax, 0.01)
    pp = jax_loop.paper_batch(cfg, c1, umax)
    ys, X, status, _ = jax_loop.make_runner(pp, 2.0, 1e-3, 0.01)(jax_loop.initial_state(pp, 3))
    ye = np.stack([r.channel("y") for r in eng], axis=1)
    np.testing.assert_allclose(np.asarray(ys), ye, rtol=0, atol=1e-12 * np.abs(ye).max())
    assert [int(s) for s in status] == [0, 0, 0] and all(r.status == "ok" for r in eng)
    # and y at the end state
    np.testing.assert_allclose(np.asarray(X["x"][0]), np.stack([r.channel("y")[-1]
                                                                for r in eng]), rtol=1e-12)


@needs_jax
@pytest.mark.timeout(600)
def test_a_member_that_hits_its_barrier_stops_where_the_engine_does(paper_cfg):
    in_child(_stops_where_the_engine_does, paper_cfg)


def _stops_where_the_engine_does(paper_cfg):
    cfg = copy.deepcopy(paper_cfg)
    cfg["solver"].update(t_end=3.0, dt=1e-3, sample_dt=0.01)
    cfg["controller"]["aux"] = False  # fixed bounds under the paper's limits: singular
    c1, umax = [52.0, 52.0], [17.5, 200.0]
    eng = _engine_batch(cfg, c1, umax, 0.01)
    assert [r.status for r in eng] == ["singular", "ok"], [r.status for r in eng]
    pp = jax_loop.paper_batch(cfg, c1, umax)
    _, _, status, t_stop = jax_loop.make_runner(pp, 3.0, 1e-3, 0.01)(
        jax_loop.initial_state(pp, 2))
    assert [int(s) for s in status] == [1, 0]
    assert abs(float(t_stop[0]) - eng[0].event_time) <= 1e-3 + 1e-9


def test_this_process_never_loads_jax():
    """(Last in the file.) The peer's tests and the bench without JAX leave the test process
    free of JAX's threads, so the later tests of this worker may fork."""
    import sys

    assert "jax" not in sys.modules
