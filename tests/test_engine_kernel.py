"""The optimised RK4 kernel (fused stage updates, hoisted time-only terms, inlined right-hand
side) against a textbook RK4 loop over the public :func:`stppc.engine.kernel.closed_loop_rhs`: the
same arithmetic in the same order, so the trajectories must agree bit for bit."""

import copy

import numpy as np
import pytest
from numba import njit

from stppc.config.scenario import build_problem
from stppc.engine.kernel import closed_loop_rhs, initial_state
from stppc.engine.layout import A_F0, n_channels
from stppc.engine.simulate import run_rk4

pytestmark = [pytest.mark.unit]


@njit(cache=True)
def textbook_rk4(X0, dt, n_steps, stride, gains, agent, scen, flags, dist, indptr, indices,
                 weights, pins, out):
    N, S = X0.shape
    n = gains.shape[1]
    X = X0.copy()
    k1 = np.empty((N, S))
    k2 = np.empty((N, S))
    k3 = np.empty((N, S))
    k4 = np.empty((N, S))
    tmp = np.empty((N, S))
    obs = np.empty((N, out.shape[2]))
    no = np.empty((1, 1))
    sc = np.zeros((4, n))
    ns = 0
    for step in range(n_steps + 1):
        t = step * dt
        want = step % stride == 0
        m, _ = closed_loop_rhs(t, X, k1, obs, want, gains, agent, scen, flags, dist, indptr,
                               indices, weights, pins, sc)
        if not m > 0.0:
            return ns, t
        if want:
            out[ns] = obs
            ns += 1
        if step == n_steps:
            break
        tmp[:] = X + 0.5 * dt * k1
        m, _ = closed_loop_rhs(t + 0.5 * dt, tmp, k2, no, False, gains, agent, scen, flags,
                               dist, indptr, indices, weights, pins, sc)
        if not m > 0.0:
            return ns, t + 0.5 * dt
        tmp[:] = X + 0.5 * dt * k2
        m, _ = closed_loop_rhs(t + 0.5 * dt, tmp, k3, no, False, gains, agent, scen, flags,
                               dist, indptr, indices, weights, pins, sc)
        if not m > 0.0:
            return ns, t + 0.5 * dt
        tmp[:] = X + dt * k3
        m, _ = closed_loop_rhs((step + 1) * dt, tmp, k4, no, False, gains, agent, scen, flags,
                               dist, indptr, indices, weights, pins, sc)
        if not m > 0.0:
            return ns, (step + 1) * dt
        X[:] = X + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ns, np.nan


def reference_run(p):
    """:func:`textbook_rk4` of member 0 of the problem ``p`` over its horizon: (samples, the
    time it stopped at or NaN, the output array)."""
    n_steps = round(p.t_end / p.dt)
    stride = round(p.sample_dt / p.dt)
    out = np.zeros((n_steps // stride + 1, p.n_agents, n_channels(p.order)))
    ns, t_stop = textbook_rk4(initial_state(*p.args(0), 0.0), p.dt, n_steps, stride,
                              *p.args(0), out)
    return ns, t_stop, out


def _variant(cfg, name):
    c = copy.deepcopy(cfg)
    c["solver"].update(t_end=3.0, sample_dt=2e-3)
    if name == "aux_off":
        c["controller"]["aux"] = False
        c["solver"]["t_end"] = 8.0
    elif name == "integrated":
        c["controller"]["aux_top"] = "integrated"
    elif name == "ptftc":
        c["controller"]["name"] = "ptftc"
    elif name == "per_agent_terms":  # F_0 and disturbances differ across agents: no sharing
        c["saturation"]["u_max"] = [20.0, 22.0, 24.0]
        c["disturbance"]["components"] = [
            {"agent": 2, "j": 2, "kind": "sine", "amplitude": 0.3, "omega": 3.0, "phase": 0.1},
            {"agent": "all", "j": 1, "kind": "pulse", "amplitude": 0.2, "t_on": 1.0,
             "t_off": 1.5}]
    return c


@pytest.mark.parametrize("name", ["paper", "aux_off", "integrated", "ptftc", "per_agent_terms"])
def test_kernel_equals_textbook_rk4(cfg, name):
    p = build_problem(_variant(cfg, name))
    if name == "per_agent_terms":
        p.agent[0, 1, A_F0] = 4.5  # F(t) of agent 2 differs: evaluated per agent
    res = run_rk4(p, parallel=False)[0]
    ns, t_stop, out = reference_run(p)
    assert res.obs.shape[0] == ns
    np.testing.assert_array_equal(res.obs, out[:ns])
    if res.status == "singular":
        assert res.event_time == t_stop
    else:
        assert res.status == "ok" and np.isnan(t_stop)
