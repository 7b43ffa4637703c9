import copy
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from stppc.config.scenario import build_problem, stack
from stppc.engine.simulate import run_rk4, run_solve_ivp

pytestmark = [pytest.mark.cli]


def _episodes(result, agent):
    s = result.channel("saturated")[:, agent].astype(int)
    d = np.diff(np.r_[0, s, 0])
    starts, ends = np.where(d == 1)[0], np.where(d == -1)[0] - 1
    return [(result.t[a], result.t[b]) for a, b in zip(starts, ends)]


def test_rk4_fourth_order_on_linear_system(cfg):
    # open loop (u = 0) on a linear chain: x1' = x2 - 0.3 x1, x2' = -0.7 x2, exact solution by expm
    cfg["controller"]["name"] = "open_loop"
    cfg["plant"].update(kind="chain", order=2, k_sin=[0.0, 0.0], k_lin=[-0.3, -0.7],
                        k_cub=[0.0, 0.0], input_gain=1.0)
    cfg["disturbance"]["components"] = []
    cfg["solver"].update(t_end=2.0)
    cfg["controller"]["tau"] = 1.0  # the filter is irrelevant in open loop; keep its limit away
    A = np.array([[-0.3, 1.0], [0.0, -0.7]])
    x0 = np.array(cfg["scenario"]["initial_states"][0])
    exact = expm(A * 2.0) @ x0
    errs = []
    for dt in (0.2, 0.1, 0.05):
        cfg["solver"].update(dt=dt, sample_dt=dt)
        r = run_rk4(build_problem(cfg))[0]
        assert r.status == "ok"
        xe = np.array([r.channel("x_1")[-1, 0], r.channel("x_2")[-1, 0]])
        errs.append(np.abs(xe - exact).max())
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    np.testing.assert_allclose(ratios, 16.0, rtol=0.1)


@pytest.mark.timeout(120)
def test_rk4_matches_solve_ivp_unsaturated(cfg):
    cfg["saturation"].update(u_min=-1e9, u_max=1e9)
    cfg["solver"].update(dt=1e-4, sample_dt=1e-3, t_end=4.0)
    p = build_problem(cfg)
    a = run_rk4(p)[0]
    b = run_solve_ivp(p, method="LSODA", rtol=1e-11, atol=1e-12)
    assert a.status == b.status == "ok"
    for ch in ("y", "zeta", "x_2", "d_hat_1", "d_hat_2", "theta_1", "theta_2"):
        np.testing.assert_allclose(a.channel(ch), b.channel(ch), atol=1e-6, rtol=0, err_msg=ch)
    # v is O(1e3) at start-up: compare relative to its scale
    scale = np.abs(a.channel("v")).max()
    np.testing.assert_allclose(a.channel("v") / scale, b.channel("v") / scale, atol=1e-6)


@pytest.fixture(scope="module")
def paper_run(paper_cfg):
    return run_rk4(build_problem(paper_cfg))[0]


def test_paper_scenario_ok_and_inside_bounds(paper_run, paper_cfg):
    r = paper_run
    assert r.status == "ok"
    t_a = paper_cfg["controller"]["T_a"]
    after = r.t >= t_a
    eta, lo, up = r.channel("eta"), r.channel("lower"), r.channel("upper")
    zeta = r.channel("zeta")
    assert np.all((lo < eta) & (eta < up))
    # after T_a, T = 1 so eta = zeta: the error itself is inside (-P_l, P_u)
    assert np.all((lo[after] < zeta[after]) & (zeta[after] < up[after]))


def test_paper_scenario_saturates_near_7_and_12(paper_run):
    for agent in (0, 2):
        eps = [e for e in _episodes(paper_run, agent) if e[1] - e[0] > 0.05 and e[0] > 1.0]
        assert any(s <= 8.0 and e >= 6.0 for s, e in eps), eps
        assert any(s <= 14.0 and e >= 11.0 for s, e in eps), eps


def test_aux_off_reaches_barrier(cfg):
    cfg["controller"]["aux"] = False
    r = run_rk4(build_problem(cfg))[0]
    assert r.status == "singular"
    assert cfg["controller"]["T_a"] < r.event_time < cfg["solver"]["t_end"]
    assert r.event_agent in (1, 2, 3)
    # it happens while the input is saturated: the last samples before it are saturated
    assert r.channel("saturated")[-5:, r.event_agent - 1].all()
    assert r.t[-1] <= r.event_time


def test_batch_equals_single_runs(cfg):
    cfgs = []
    for c1, sat in [(52.0, 20.0), (40.0, 25.0), (60.0, 18.0), (52.0, 1e9)]:
        c = copy.deepcopy(cfg)
        c["controller"]["c"] = [c1, 58.0]
        c["saturation"]["u_max"] = sat
        c["solver"]["t_end"] = 8.0
        cfgs.append(c)
    batch = run_rk4(stack([build_problem(c) for c in cfgs]))
    for c, rb in zip(cfgs, batch):
        rs = run_rk4(build_problem(c), parallel=False)[0]
        assert rb.status == rs.status
        np.testing.assert_array_equal(rb.obs, rs.obs)


def test_integrated_reading_winds_up(cfg):
    cfg["controller"]["aux_top"] = "integrated"
    r = run_rk4(build_problem(cfg))[0]
    up = r.channel("upper")
    # the top of the chain integrates |v - u|: the bounds and v grow far beyond any limit...
    assert up[-1].max() > 1e6 * cfg["controller"]["F_0"]
    assert np.abs(r.channel("v")).max() > 1e6
    # ...and tracking is lost
    late = r.t > 10
    err = r.channel("y")[late] - r.channel("y_leader")[late]
    assert np.sqrt((err**2).mean(axis=0)).max() > 0.3


def _assert_same_run(a, b):
    assert (a.status, a.event_time, a.event_agent) == (b.status, b.event_time, b.event_agent)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.obs, b.obs)


@pytest.mark.parametrize("parallel", [False, True])
def test_chunked_integration_is_bit_identical_to_one_call(cfg, parallel):
    # the chunks of a progress bar must not change a bit: the paper run, and aux off, which
    # stops at the barrier at 2.435 s (step 2435: first step of a chunk of 2435, last of one
    # of 2436), alone and in a batch beside a member that runs to the end
    paper = copy.deepcopy(cfg)
    paper["solver"]["t_end"] = 3.0
    aux_off = copy.deepcopy(cfg)
    aux_off["controller"]["aux"] = False
    aux_off["solver"]["t_end"] = 4.0
    for c, chunks in ((paper, (1, 7, 1000, 3000, 10**6)), (aux_off, (7, 2435, 2436))):
        p = build_problem(c)
        one = run_rk4(p, parallel=parallel)[0]
        for chunk in chunks:
            _assert_same_run(one, run_rk4(p, parallel=parallel, chunk_steps=chunk)[0])
    assert one.status == "singular" and one.event_time == 2.435
    aux_off["solver"]["t_end"] = 3.0
    batch = stack([build_problem(aux_off), build_problem(paper)])
    ones = run_rk4(batch, parallel=parallel)
    assert [r.status for r in ones] == ["singular", "ok"]
    for chunk in (7, 2435):
        for a, b in zip(ones, run_rk4(batch, parallel=parallel, chunk_steps=chunk)):
            _assert_same_run(a, b)


def test_each_order_has_its_own_kernel_cache_index():
    """numba names a new compiled version by the next free number in the function's index;
    two processes compiling two orders' kernels at once would both write version 1 into one
    index and point one order at the other's machine code. Each order's kernels are filed in
    their own directory, and creating them leaves numba's cache setting as it was."""
    import numba

    from stppc.engine.kernel import rk4_chunk_kernels

    base = numba.config.CACHE_DIR
    assert base  # set by the package in a source checkout
    for n in (1, 2, 3):
        for kern in rk4_chunk_kernels(n):
            path = Path(kern._cache._cache_path)
            assert path.parent == Path(base) / f"order{n}", path
    assert numba.config.CACHE_DIR == base


@pytest.mark.timeout(300)
def test_precompile_worker_runs_the_order_it_is_given(monkeypatch, paper_cfg):
    """precompile_orders starts one worker per order not skipped; the worker's run succeeds
    (it compiles or loads that order's kernel) and removes its config file."""
    import subprocess

    from stppc.engine import simulate

    started = []
    real = subprocess.Popen

    def popen(cmd, **kw):
        kw["stdout"] = kw["stderr"] = subprocess.PIPE
        p = real(cmd, **kw)
        started.append(p)
        return p

    monkeypatch.setattr(subprocess, "Popen", popen)
    monkeypatch.setattr(simulate, "order_kernels_cached", lambda n: False)
    short = copy.deepcopy(paper_cfg)
    short["solver"]["t_end"] = 3.0
    warm = simulate.precompile_orders([short, short], skip=(3,))
    assert len(started) == 1  # one worker for order 2, none for the skipped order
    warm.wait()
    err = started[0].stderr.read()  # its config went in on stdin, already closed
    started[0].wait()
    assert started[0].returncode == 0, err
    assert simulate.precompile_orders([short], skip=(2,)).procs == []
