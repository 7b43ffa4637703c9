"""Benchmarks of the engine (``make bench`` = ``python -m stppc.analysis.bench``).

Every figure is measured in this process and, where a target asks for one, set against a
reference measured in the same process:

* ``paper_run``: one 20 s paper run (N = 3, n = 2, RK4 dt = 1 ms, sampled every 1 ms) with
  :func:`stppc.engine.simulate.run_rk4` after JIT warm-up, against ``scipy.integrate.solve_ivp``
  (LSODA, rtol 1e-8, atol 1e-10, same t_eval) on the same compiled right-hand side; also the
  project's full reference path (:func:`stppc.engine.simulate.run_solve_ivp`: barrier event and output
  channels) and the ``parallel=True`` kernel on a batch of one.
* ``batch``: runs per minute of batches of 1, 16, 256, 4096 paper runs (parameters varied,
  output decimated) on one and on two numba threads, against the single serial run.
* ``peer_jax``: the same closed loop written for JAX (:mod:`stppc.analysis.peers.jax_loop`:
  jit, ``lax.scan`` RK4 over a leading batch axis, float64, CPU), first checked against the
  engine (y within 1e-12 relative on 2 s), then its runs per minute at B = 1, 256, 4096 against
  the engine's 2-thread batch rows of the same run; one ``skipped`` row saying why when JAX is
  not installed (the extra ``peers``).
* ``scale_N``: cost per agent-step (CPU time of a serial run, one step = four right-hand-side
  evaluations) for N = 3 ... 30,000 on ``ring_with_chords``, against N = 30.
* ``scale_n``: the same for chains of order n = 2 ... 8, against n = 2.
* ``limit``: floating-point operations and library calls per right-hand-side evaluation and
  agent (counted by running the kernel's own Python source on counting floats), this CPU's
  scalar and vector throughput for those operations, and the engine's time as a multiple of the
  resulting lower bounds.
* peak memory (``peak_rss``: growth of the process's peak resident set over the case) of each.
* ``target``: each performance target (:data:`TARGETS`: the speed targets of the engine, the
  stretch targets of the faster engine and the scaling targets in N and n) against the
  measured figure, ``value`` 1 when it holds and 0 when not (computed here, printed after the
  table).

Tidy output: one row per figure with ``case, parameter, setting, value, unit, reference,
reference_value, ratio`` and the descriptors ``B, threads, N, n``.
"""

from __future__ import annotations

import argparse
import copy
import ctypes
import math
import operator
import os
import re
import sys
import time
import types
from collections import Counter
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import pandas as pd
from numba import njit
from numba.core.registry import CPUDispatcher

from ..config import loader
from ..config.scenario import build_problem
from ..engine import kernel as engine
from ..engine.layout import A_UMAX, G_C, NST, n_channels, n_states
from ..engine.problem import Problem
from ..engine.simulate import run_rk4, run_solve_ivp
from ..store import io

__all__ = [
    "COLUMNS",
    "LSODA_RATIO_TARGET",
    "TARGETS",
    "Counted",
    "PeakMemory",
    "Sizes",
    "batch_problem",
    "bench_batch",
    "bench_limit",
    "bench_paper_run",
    "bench_peer_jax",
    "bench_scale_N",
    "bench_scale_n",
    "chain_config",
    "count_operations",
    "cpu_throughput",
    "format_table",
    "lower_bound",
    "main",
    "member_draws",
    "ring_config",
    "run_benchmarks",
    "scaling_figure",
    "target_rows",
]

COLUMNS = ["case", "parameter", "setting", "value", "unit", "reference", "reference_value",
           "ratio", "B", "threads", "N", "n"]

#: Ratio to LSODA the speed target asks of the paper run (used by the ``limit`` case as well).
LSODA_RATIO_TARGET = 60.0

#: Performance targets on this 2-core machine: (label, case, parameter, descriptors of the
#: row, column judged, comparison, bound). Scale rows are judged at their largest N or n.
#: Speed targets: what the engine must reach; stretch targets: the tighter goals of the
#: faster engine; scaling targets: cost per agent-step against N and n.
TARGETS = [
    ("speed target: paper run <= 40 ms", "paper_run", "time_per_run", {}, "value", "<=",
     0.040),
    ("speed target: paper run >= 60x LSODA", "paper_run", "time_per_run", {}, "ratio", ">=",
     LSODA_RATIO_TARGET),
    ("speed target: batch of 256 >= 3,000 runs/min", "batch", "throughput",
     {"B": 256, "threads": 2}, "value", ">=", 3000.0),
    ("stretch target: paper run <= 20 ms", "paper_run", "time_per_run", {}, "value", "<=",
     0.020),
    ("stretch target: paper run >= 100x LSODA", "paper_run", "time_per_run", {}, "ratio",
     ">=", 100.0),
    ("stretch target: batch of 4096 >= 10,000 runs/min (2 cores)", "batch", "throughput",
     {"B": 4096, "threads": 2}, "value", ">=", 10000.0),
    ("scaling target: cost per agent-step at the largest N <= 1.5x N=30", "scale_N",
     "cost_per_agent_step", {"N": "max"}, "ratio", "<=", 1.5),
    ("scaling target: cost per agent-step at most linear in n", "scale_n",
     "cost_per_agent_step_per_order", {"n": "max"}, "ratio", "<=", 1.0),
]


@dataclass
class Sizes:
    """What to run; the defaults are the cases the targets are judged on, :meth:`tiny` is for
    the smoke test."""

    paper_t_end: float = 20.0
    repeats: int = 7
    lsoda_repeats: int = 3
    batches: tuple = (1, 16, 256, 4096)
    threads: tuple = (1, 2)
    batch_sample_dt: float = 0.5
    agents: tuple = (3, 30, 300, 3000, 30000)
    orders: tuple = (2, 3, 4, 6, 8)
    order_agents: int = 300
    scale_t_end: float = 0.6
    scale_sample_dt: float = 0.3
    scale_budget_s: float = 1.5  # repeat a scaling case until this much time is spent
    n_chords_per_agent: float = 0.02
    throughput_elements: int = 4096
    extra: dict = field(default_factory=dict)

    @classmethod
    def tiny(cls) -> Sizes:
        return cls(paper_t_end=0.6, repeats=2, lsoda_repeats=1, batches=(1, 2), threads=(1,),
                   batch_sample_dt=0.3, agents=(3, 6), orders=(2, 3), order_agents=4,
                   scale_budget_s=0.0, throughput_elements=256)


# ----------------------------------------------------------------------------- measurement
def _status_kib():
    with open("/proc/self/status") as fh:
        s = fh.read()
    return (int(re.search(r"VmRSS:\s+(\d+)", s).group(1)),
            int(re.search(r"VmHWM:\s+(\d+)", s).group(1)))


def _large_allocations_via_mmap(threshold: int = 1 << 16) -> bool:
    """Make glibc serve allocations of at least ``threshold`` bytes with mmap and give them back
    on free (a fixed threshold, no dynamic raise), so that the resident set follows the live
    arrays and :class:`PeakMemory` sees each case's own peak. False where unavailable."""
    try:

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        return bool(libc.mallopt(m_mmap_threshold, threshold)) and bool(
            libc.mallopt(m_trim_threshold, threshold))
    except (OSError, AttributeError):
        return False


class PeakMemory:
    """Growth of the process's peak resident set size over a block (Linux: the peak is reset
    through ``/proc/self/clear_refs``). ``mib`` is NaN where that is not available."""

    def __enter__(self):
        self.mib = math.nan
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
            self._rss0 = _status_kib()[0]
        except OSError:
            self._rss0 = None
        return self

    def __exit__(self, *exc):
        if self._rss0 is not None:
            self.mib = (_status_kib()[1] - self._rss0) / 1024.0
        return False


def _timed(fn, repeats, clock=time.perf_counter):
    """Times of ``repeats`` calls of ``fn`` (s; wall clock unless ``clock`` is another, e.g.
    :func:`time.thread_time` for this thread's CPU time), after one warm-up call."""
    fn()
    out = []
    for _ in range(repeats):
        t = clock()
        fn()
        out.append(clock() - t)
    return np.array(out)


def _row(case, parameter, value, unit, setting="", reference="", reference_value=math.nan,
         ratio=math.nan, **desc):
    r = {"case": case, "parameter": parameter, "setting": setting, "value": float(value),
         "unit": unit, "reference": reference, "reference_value": float(reference_value),
         "ratio": float(ratio)}
    for k in ("B", "threads", "N", "n"):
        r[k] = float(desc.get(k, math.nan))
    return r


def _steps(problem):
    return round(problem.t_end / problem.dt)


# ----------------------------------------------------------------------------- configs
def ring_config(base: dict, n_agents: int, n_chords: int, t_end: float, sample_dt: float) -> dict:
    """The paper config on ``ring_with_chords`` with N agents (initial states cycle through
    the paper's three), a short horizon and decimated output."""
    c = copy.deepcopy(base)
    c["topology"] = {"kind": "ring", "n_agents": n_agents, "n_chords": n_chords, "seed": 0,
                     "edges": [], "pins": []}
    x0 = base["scenario"]["initial_states"]
    c["scenario"]["initial_states"] = [list(x0[i % len(x0)]) for i in range(n_agents)]
    c["solver"].update(t_end=t_end, sample_dt=sample_dt)
    return c


def chain_config(base: dict, order: int, n_agents: int, t_end: float, sample_dt: float) -> dict:
    """A ``plant=chain`` config of order n (``h_j = 0.5 sin(x_1) - 0.2 x_j`` for j >= 2, as in
    conf/plant/chain3.yaml) on a ring of N agents started at rest on the leader (x = 0), with
    moderate gains of length n (c_j = 2, k_d = 10, gamma = sigma = 1, the paper's b, r) and wide
    input limits. Not a tuned design: it stays finite for the benchmark's short horizon (the
    paper's gains drive v to about 60^n at start-up and diverge for n >= 3)."""
    c = ring_config(base, n_agents, max(1, n_agents // 50), t_end, sample_dt)
    tail = order - 1
    c["plant"] = {"kind": "chain", "order": order, "k_sin": [0.0] + [0.5] * tail,
                  "k_lin": [0.0] + [-0.2] * tail, "k_cub": [0.0] * order, "input_gain": 1.0}
    ctl = c["controller"]
    for key in ("b_l", "b_u", "r", "theta0"):
        ctl[key] = [ctl[key][0]] * order
    ctl.update(c=[2.0] * order, k_d=[10.0] * order, gamma=[1.0] * order, sigma=[1.0] * order)
    c["disturbance"]["components"] = [dict(d) for d in base["disturbance"]["components"]
                                      if d.get("j", 1) <= order]
    c["saturation"].update(u_min=-1e3, u_max=1e3)
    c["scenario"]["initial_states"] = [[0.0] * order for _ in range(n_agents)]
    return c


def member_draws(batch: int, seed: int = 0):
    """c_1 in [48, 56] and u_max in [20, 30] per member: the parameters a batch varies."""
    rng = np.random.default_rng(seed)
    return rng.uniform(48.0, 56.0, batch), rng.uniform(20.0, 30.0, batch)


def batch_problem(p: Problem, batch: int, sample_dt: float, seed: int = 0, draws=None) -> Problem:
    """``batch`` copies of the single-run problem ``p`` with c_1 and u_max per run
    (``draws``, default :func:`member_draws`) and output every ``sample_dt``."""
    c1, u_max = member_draws(batch, seed) if draws is None else draws

    def rep(a):
        return np.repeat(a, batch, axis=0)

    gains = rep(p.gains)
    gains[:, :, 0, G_C] = np.asarray(c1, dtype=float)[:, None]
    agent = rep(p.agent)
    agent[:, :, A_UMAX] = np.asarray(u_max, dtype=float)[:, None]
    return Problem(gains, agent, rep(p.scen), rep(p.flags), rep(p.dist), rep(p.indptr),
                   rep(p.indices), rep(p.weights), rep(p.pins), p.t_end, p.dt, sample_dt)


# ----------------------------------------------------------------------------- cases
def bench_paper_run(cfg: dict, sizes: Sizes) -> tuple[list, dict]:
    """Paper run with RK4 against solve_ivp/LSODA on the same right-hand side."""
    # deferred: scipy's submodule takes ~0.8 s to load; only this function needs it
    from scipy.integrate import solve_ivp

    c = copy.deepcopy(cfg)
    c["solver"].update(t_end=sizes.paper_t_end, dt=1e-3, sample_dt=1e-3)
    p = build_problem(c)
    rows = []
    walls = _timed(lambda: run_rk4(p, parallel=False), sizes.repeats)
    t_rk4, t_rk4_best = np.median(walls), walls.min()
    cpu_rk4 = np.median(_timed(lambda: run_rk4(p, parallel=False), sizes.repeats,
                               clock=time.thread_time))
    # the compiled kernel alone, into an output array already in memory (no allocation)
    n_steps = _steps(p)
    out = np.zeros((n_steps + 1, p.n_agents, n_channels(p.order)))
    status = np.zeros((1, NST))

    serial_kernel = engine.rk4_kernels(p.order)[1]

    def kernel():
        serial_kernel(0.0, p.dt, n_steps, 1, p.gains, p.agent, p.scen, p.flags, p.dist,
                      p.indptr, p.indices, p.weights, p.pins, out[None], status)

    t_kernel = np.median(_timed(kernel, sizes.repeats, clock=time.thread_time))
    with PeakMemory() as mem:
        res = run_rk4(p, parallel=False)[0]
    args = p.args(0)
    N = p.n_agents
    x0 = engine.initial_state(*args, 0.0).ravel()
    t_eval = res.t

    def lsoda():
        return solve_ivp(lambda t, y: engine.rhs_flat(t, y, N, *args)[0], (0.0, t_eval[-1]),
                         x0, method="LSODA", rtol=1e-8, atol=1e-10, t_eval=t_eval)

    walls_l = _timed(lsoda, sizes.lsoda_repeats)
    t_lsoda, t_lsoda_best = np.median(walls_l), walls_l.min()
    with PeakMemory() as mem_l:
        sol = lsoda()
    S = n_states(p.order)
    y_ivp = sol.y.reshape(N, S, -1)[:, 0, :].T
    diff = float(np.abs(y_ivp - res.channel("y")[: y_ivp.shape[0]]).max())
    t0 = time.perf_counter()
    run_solve_ivp(p, method="LSODA", rtol=1e-8, atol=1e-10)
    t_full = time.perf_counter() - t0
    ref = "solve_ivp LSODA rtol=1e-8 (same RHS)"
    rows += [
        _row("paper_run", "time_per_run", t_rk4, "s",
             f"median of {sizes.repeats}; RK4 dt=1e-3, 20 s, serial", ref, t_lsoda,
             t_lsoda / t_rk4, N=N, n=p.order, B=1, threads=1),
        _row("paper_run", "time_per_run_best", t_rk4_best, "s",
             f"fastest of {sizes.repeats} runs", "fastest LSODA run", t_lsoda_best,
             t_lsoda_best / t_rk4_best, N=N, n=p.order, B=1, threads=1),
        _row("paper_run", "time_per_run_cpu", cpu_rk4, "s",
             "CPU time of the same run (thread_time): unaffected by other processes' load",
             "wall time", t_rk4, cpu_rk4 / t_rk4, N=N, n=p.order, B=1, threads=1),
        _row("paper_run", "kernel_time_per_run_cpu", t_kernel, "s",
             "rk4_batch_serial alone into a resident output array (CPU time)", "run_rk4 CPU time",
             cpu_rk4, t_kernel / cpu_rk4, N=N, n=p.order, B=1, threads=1),
        _row("paper_run", "lsoda_time", t_lsoda, "s", f"{sol.nfev} RHS calls", N=N, n=p.order),
        _row("paper_run", "lsoda_full_path_time", t_full, "s",
             "run_solve_ivp: barrier event + output channels", "RK4 run", t_rk4, t_full / t_rk4,
             N=N, n=p.order),
        _row("paper_run", "max_abs_diff_y_rk4_vs_lsoda", diff, "rad", N=N, n=p.order),
        _row("paper_run", "peak_rss", mem.mib, "MiB", "RK4 run", N=N, n=p.order),
        _row("paper_run", "peak_rss_lsoda", mem_l.mib, "MiB", "LSODA", N=N, n=p.order),
    ]
    # prange overhead on a batch of one (simulate.py runs single runs with parallel=False)
    t_par = np.median(_timed(lambda: run_rk4(p, parallel=True), sizes.repeats))
    rows.append(_row("paper_run", "time_per_run_parallel_kernel", t_par, "s",
                     "rk4_batch (prange) with B=1", "serial kernel", t_rk4, t_par / t_rk4,
                     N=N, n=p.order, B=1))
    return rows, {"problem": p, "t_rk4": t_rk4, "t_rk4_best": t_rk4_best, "t_lsoda": t_lsoda}


def bench_batch(ctx: dict, sizes: Sizes) -> list:
    """Runs per minute for each batch size and thread count."""
    # deferred: numba takes ~1 s to load; only this function needs it
    import numba

    p, t_rk4 = ctx["problem"], ctx["t_rk4"]
    single_rate = 60.0 / t_rk4
    rows = []
    n_default = numba.get_num_threads()
    try:
        for threads in sizes.threads:
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            run_rk4(batch_problem(p, 2, sizes.batch_sample_dt), parallel=True)  # warm-up
            for B in sizes.batches:
                bp = batch_problem(p, B, sizes.batch_sample_dt)
                wall = math.inf
                for _ in range(max(1, min(5, 64 // B))):  # small batches: best of a few
                    with PeakMemory() as mem:
                        t0, c0 = time.perf_counter(), time.process_time()
                        res = run_rk4(bp, parallel=True)
                        w, c = time.perf_counter() - t0, time.process_time() - c0
                    if w < wall:
                        wall, cpu = w, c
                rate = 60.0 * B / wall
                n_ok = sum(r.status == "ok" for r in res)
                setting = f"B={B} threads={threads} sample_dt={sizes.batch_sample_dt}"
                rows += [
                    _row("batch", "throughput", rate, "runs/min", setting,
                         "single serial run", single_rate, rate / single_rate, B=B,
                         threads=threads, N=p.n_agents, n=p.order),
                    _row("batch", "cpu_share", cpu / (wall * threads), "", setting
                         + ": process CPU time / (wall time x threads); < 1: cores shared",
                         B=B, threads=threads),
                    _row("batch", "runs_ok", n_ok, "runs", setting, B=B, threads=threads),
                    _row("batch", "peak_rss", mem.mib, "MiB", setting, B=B, threads=threads),
                ]
                del res
    finally:
        numba.set_num_threads(n_default)
    return rows


#: Batch sizes of the JAX peer, where the bench's batch sizes include them.
PEER_BATCHES = (1, 256, 4096)
#: Horizon of the peer's check against the engine (s) and the largest relative difference
#: of y accepted there.
PEER_CHECK_T = 2.0
PEER_CHECK_RTOL = 1e-12


#: No target is judged on the peer's rows yet: this peer runs a batch of 256 at 1,100-1,450
#: runs/min on the 2-core machine, where a JAX loop measured before it ran 3,224; a ratio to a
#: slower peer than JAX users write would overstate the engine's lead.


def bench_peer_jax(cfg: dict, rows_so_far: list, sizes: Sizes, progress=print) -> list:
    """The JAX peer (:mod:`stppc.analysis.peers.jax_loop`): first checked against the engine
    on :data:`PEER_CHECK_T` s (y of every member and follower, relative to the largest |y|),
    then timed at the batch sizes of :data:`PEER_BATCHES` that the bench runs, compiled
    ahead (``jit(...).lower(...).compile()``, so the time is the run alone), each against the
    engine's 2-thread throughput at the same B from ``rows_so_far`` (ratio: the engine's
    runs/min over the peer's). Without JAX, or for a config the peer does not implement, one
    row says why and nothing is timed."""
    from .peers import jax_loop  # deferred: the peer is optional, its module is small

    why = jax_loop.available() or "; ".join(jax_loop.unsupported(cfg))
    if why:
        progress(f"[bench] peer_jax: skipped: {why}")
        return [_row("peer_jax", "skipped", 1.0, "bool", why)]
    # the check: a small batch of the bench's draws, against the engine on the same problem
    c = copy.deepcopy(cfg)
    c["solver"].update(t_end=min(PEER_CHECK_T, sizes.paper_t_end), dt=1e-3, sample_dt=0.01)
    p = build_problem(c)
    bp = batch_problem(p, 4, 0.01)
    eng = run_rk4(bp, parallel=False)
    c1, umax = member_draws(4)
    pp = jax_loop.paper_batch(c, c1, umax)
    run = jax_loop.make_runner(pp, p.t_end, p.dt, 0.01)
    ys, _, status, _ = run(jax_loop.initial_state(pp, 4))
    ys = np.asarray(ys)
    ye = np.stack([r.channel("y") for r in eng], axis=1)
    rel = float(np.abs(ys - ye).max() / np.abs(ye).max())
    same_status = all(int(s) == (0 if r.status == "ok" else 1) for s, r in zip(status, eng))
    rows = [_row("peer_jax", "max_rel_diff_y_vs_engine", rel, "", f"B=4, {p.t_end:g} s, "
                 f"every 0.01 s; accepted <= {PEER_CHECK_RTOL:g}", "engine (run_rk4)",
                 PEER_CHECK_RTOL, rel / PEER_CHECK_RTOL, B=4, N=p.n_agents, n=p.order),
            _row("peer_jax", "same_status_as_engine", float(same_status), "bool", "B=4")]
    if not (rel <= PEER_CHECK_RTOL and same_status):
        progress(f"[bench] peer_jax: differs from the engine (relative {rel:.3g}); not timed")
        return rows
    import jax  # deferred: optional (the extra peers), imported only when installed

    engine_rate = {r["B"]: r["value"] for r in rows_so_far
                   if r["case"] == "batch" and r["parameter"] == "throughput"
                   and r["threads"] == max(sizes.threads)}
    n_steps = round(sizes.paper_t_end / 1e-3)
    for B in [b for b in PEER_BATCHES if b in sizes.batches]:
        c1, umax = member_draws(B)
        pp = jax_loop.paper_batch(cfg, c1, umax)
        X0 = jax_loop.initial_state(pp, B)
        run = jax_loop.make_runner(pp, sizes.paper_t_end, 1e-3, sizes.batch_sample_dt)
        t0 = time.perf_counter()
        compiled = run.lower(X0).compile()
        t_compile = time.perf_counter() - t0
        walls = []
        for _ in range(3 if B == 1 else 1):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(X0))
            walls.append(time.perf_counter() - t0)
        wall = float(np.median(walls))
        rate = 60.0 * B / wall
        setting = (f"B={B}, RK4 dt=1e-3 {n_steps} steps, output every {sizes.batch_sample_dt} s"
                   f"; XLA CPU with its own threads; compile {t_compile:.1f} s not counted")
        ref = engine_rate.get(float(B), math.nan)
        rows += [_row("peer_jax", "throughput", rate, "runs/min", setting,
                      f"engine, {max(sizes.threads)} threads", ref, ref / rate, B=B),
                 _row("peer_jax", "compile_time", t_compile, "s", f"B={B}", B=B)]
        if B == 1:
            rows.append(_row("peer_jax", "time_per_run", wall, "s", setting, B=1))
    return rows


def _cost_per_agent_step(p: Problem, budget_s: float):
    """CPU seconds (this thread, user + system) per agent-step of a serial run, the minimum
    over repeats within ``budget_s`` (CPU time, so that other processes' load on the shared
    cores does not count); status; peak memory."""
    run_rk4(p, parallel=False)  # warm-up at this size (allocation, caches)
    times = []
    with PeakMemory() as mem:
        spent = 0.0
        while True:
            t0 = time.thread_time()
            res = run_rk4(p, parallel=False)[0]
            dt = time.thread_time() - t0
            times.append(dt)
            spent += dt
            if spent >= budget_s or len(times) >= 50:
                break
    return min(times) / (_steps(p) * p.n_agents), res.status, mem.mib


def bench_scale_N(cfg: dict, sizes: Sizes) -> list:
    """Cost per agent-step against the number of followers N (chain-with-chords graphs)."""
    rows, costs = [], {}
    for N in sizes.agents:
        chords = max(1, round(sizes.n_chords_per_agent * N))
        p = build_problem(ring_config(cfg, N, chords, sizes.scale_t_end, sizes.scale_sample_dt))
        cost, status, mib = _cost_per_agent_step(p, sizes.scale_budget_s)
        costs[N] = (cost, status, mib, chords)
    ref_N = 30 if 30 in costs else min(costs)
    for N, (cost, status, mib, chords) in costs.items():
        setting = f"ring_with_chords N={N} chords={chords} n=2 t_end={sizes.scale_t_end} [{status}]"
        rows += [_row("scale_N", "cost_per_agent_step", cost * 1e9, "ns", setting,
                      f"N={ref_N}", costs[ref_N][0] * 1e9, cost / costs[ref_N][0], N=N, n=2),
                 _row("scale_N", "peak_rss", mib, "MiB", setting, N=N, n=2)]
    return rows


def bench_scale_n(cfg: dict, sizes: Sizes) -> list:
    """Cost per agent-step against the system order n."""
    rows, costs = [], {}
    N = sizes.order_agents
    for n in sizes.orders:
        p = build_problem(chain_config(cfg, n, N, sizes.scale_t_end, sizes.scale_sample_dt))
        cost, status, mib = _cost_per_agent_step(p, sizes.scale_budget_s)
        counts = count_operations(p, t=1.0)["per_agent"]
        costs[n] = (cost, status, mib, counts)
    n0 = min(costs)
    for n, (cost, status, mib, counts) in costs.items():
        setting = f"chain n={n} N={N} t_end={sizes.scale_t_end} [{status}]"
        flops = counts["add"] + counts["mul"] + counts["div"]
        flops0 = sum(costs[n0][3][k] for k in ("add", "mul", "div"))
        rows += [_row("scale_n", "cost_per_agent_step", cost * 1e9, "ns", setting, f"n={n0}",
                      costs[n0][0] * 1e9, cost / costs[n0][0], N=N, n=n),
                 _row("scale_n", "cost_per_agent_step_per_order", cost * 1e9 / n, "ns", setting,
                      f"n={n0}", costs[n0][0] * 1e9 / n0, (cost / n) / (costs[n0][0] / n0),
                      N=N, n=n),
                 _row("scale_n", "flops_per_agent_rhs", flops, "flop", setting, f"n={n0}",
                      flops0, flops / flops0, N=N, n=n),
                 _row("scale_n", "peak_rss", mib, "MiB", setting, N=N, n=n)]
    return rows


# ----------------------------------------------------------------------------- counting
class Counted(float):
    """A float that tallies the arithmetic done with it into :attr:`tally`."""

    tally: ClassVar[Counter] = Counter()


def _counted_op(kind, op, reflected=False):
    def f(a, b):
        Counted.tally[kind] += 1
        x, y = (float(b), float(a)) if reflected else (float(a), float(b))
        return Counted(op(x, y))
    return f


for _name, _op, _kind in [("add", operator.add, "add"), ("sub", operator.sub, "add"),
                          ("mul", operator.mul, "mul"), ("truediv", operator.truediv, "div"),
                          ("pow", operator.pow, "pow")]:
    setattr(Counted, f"__{_name}__", _counted_op(_kind, _op))
    setattr(Counted, f"__r{_name}__", _counted_op(_kind, _op, reflected=True))
Counted.__neg__ = lambda a: Counted(-float(a))  # sign flips and |x| are not counted
Counted.__abs__ = lambda a: Counted(abs(float(a)))


class _CountingMath:
    """Stand-in for :mod:`math` in the counted functions: library calls are tallied."""

    def __getattr__(self, name):
        fn = getattr(math, name)
        if name in ("sin", "cos", "exp", "log", "sqrt", "tan", "atan", "pow"):
            def counted(*a):
                Counted.tally[name] += 1
                return Counted(fn(*(float(x) for x in a)))
            return counted
        return fn


def _counting_version(fn, memo):
    """The Python source of a compiled kernel function with :mod:`math` and every compiled
    callee replaced by counting versions (same code objects: nothing is rewritten)."""
    if fn in memo:
        return memo[fn]
    py = fn.py_func if isinstance(fn, CPUDispatcher) else fn
    g = dict(py.__globals__)
    new = types.FunctionType(py.__code__, g, py.__name__, py.__defaults__, py.__closure__)
    memo[fn] = new
    g["math"] = _CountingMath()
    for name in py.__code__.co_names:
        v = py.__globals__.get(name)
        if isinstance(v, CPUDispatcher):
            g[name] = _counting_version(v, memo)
    return new


def _as_counted(a):
    a = np.asarray(a)
    if a.dtype.kind != "f":
        return a
    return np.array([Counted(x) for x in a.ravel()], dtype=object).reshape(a.shape)


def count_operations(p: Problem, t: float = 1.0, b: int = 0) -> dict:
    """Operations of one right-hand-side evaluation of batch member ``b`` at time ``t``:
    ``per_agent`` (the agent loop, divided by N) and ``per_time`` (:func:`engine.time_terms`,
    done once per distinct time for all agents). Keys: add (add/sub), mul, div, pow and the
    :mod:`math` calls (sin, exp, ...); also the state ``X`` (the initial state) and the
    counted run's ``dX``, for checking that the counted code is the compiled one."""
    memo = {}
    rhs = _counting_version(engine._rhs, memo)
    tterms = _counting_version(engine.time_terms, memo)
    gains, agent, scen, flags, dist, indptr, indices, weights, pins = p.args(b)
    N, n = p.n_agents, p.order
    X = engine.initial_state(*p.args(b), 0.0)
    shared = np.empty(1 + n, dtype=np.int64)
    engine.shared_terms(agent, dist, shared)
    cv = _as_counted
    tt = cv(np.zeros(engine.NTT + n))
    Counted.tally = Counter()
    tterms(Counted(t), cv(agent), cv(scen), flags, cv(dist), shared, tt)
    per_time = dict(Counted.tally)
    Counted.tally = Counter()
    work = [cv(np.zeros(n)) for _ in range(4)]
    dX = cv(np.zeros_like(X))
    rhs(Counted(t), tt, shared, cv(X[None]), 0, cv(X[None, :, 0].copy()), 0, dX, dX, -1, 0.0,
        cv(np.zeros((1, 1, 1))), 0, False, cv(gains), cv(agent), cv(scen), flags, cv(dist),
        indptr, indices, cv(weights), cv(pins), *work, n)
    per_agent = {k: v / N for k, v in Counted.tally.items()}
    keys = ("add", "mul", "div", "pow", "sin", "exp")
    return {"per_agent": {k: per_agent.get(k, 0.0) for k in keys},
            "per_time": {k: float(per_time.get(k, 0)) for k in keys},
            "X": X, "dX": dX.astype(float)}


# ----------------------------------------------------------------------------- CPU limits
@njit(cache=True)
def _scalar_addmul(m, a, b):
    x0, x1, x2, x3, x4, x5, x6, x7 = 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7
    for _ in range(m):  # 8 independent chains: throughput, not latency
        x0 = x0 * a + b
        x1 = x1 * a + b
        x2 = x2 * a + b
        x3 = x3 * a + b
        x4 = x4 * a + b
        x5 = x5 * a + b
        x6 = x6 * a + b
        x7 = x7 * a + b
    return x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7


@njit(cache=True, error_model="numpy")
def _scalar_div(m, a):
    x0, x1, x2, x3, x4, x5, x6, x7 = 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7
    for _ in range(m):
        x0 = a / (x0 + 1.0)
        x1 = a / (x1 + 1.0)
        x2 = a / (x2 + 1.0)
        x3 = a / (x3 + 1.0)
        x4 = a / (x4 + 1.0)
        x5 = a / (x5 + 1.0)
        x6 = a / (x6 + 1.0)
        x7 = a / (x7 + 1.0)
    return x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7


@njit(cache=True)
def _scalar_lib(x, out, reps, which):
    for _ in range(reps):
        for i in range(x.size):
            out[i] = math.sin(x[i]) if which == 0 else math.exp(x[i])


@njit(cache=True)
def _vector_addmul(y, reps, a, b):
    for _ in range(reps):  # elementwise: auto-vectorised; each pass depends on the last
        for i in range(y.size):
            y[i] = y[i] * a + b


@njit(cache=True, error_model="numpy")  # no zero check: lets LLVM vectorise
def _vector_div(y, reps, a):
    for _ in range(reps):
        for i in range(y.size):
            y[i] = a / (y[i] + 1.0)


def _per_op(fn, ops, budget=0.1):
    """Seconds per operation of ``fn`` (min of timed repeats within ``budget`` s)."""
    fn()
    best = math.inf
    t_end = time.perf_counter() + budget
    while True:
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        if time.perf_counter() > t_end:
            break
    return best / ops


def cpu_throughput(elements: int = 4096) -> dict:
    """Seconds per operation on this CPU. Scalar: 8 independent scalar chains (add+mul, div)
    and libm sin/exp in a loop. Vector: auto-vectorised numba loops over an L1-resident array
    (add+mul, div) and numpy's SIMD sin/exp over an L2-resident one."""
    m = 200_000
    reps = max(1, 2_000_000 // elements)
    x = np.linspace(0.1, 3.0, elements)
    y = np.empty_like(x)
    big = np.linspace(0.1, 3.0, 8 * elements)
    big_out = np.empty_like(big)

    def np_vec(f):
        def run():
            for _ in range(20):
                f(big, out=big_out)
        return run

    ne = elements * reps
    return {
        "scalar": {"addmul": _per_op(lambda: _scalar_addmul(m, 0.999, 1e-3), 16 * m),
                   "div": _per_op(lambda: _scalar_div(m, 0.7), 8 * m),
                   "sin": _per_op(lambda: _scalar_lib(x, y, reps // 10 + 1, 0),
                                  elements * (reps // 10 + 1)),
                   "exp": _per_op(lambda: _scalar_lib(x, y, reps // 10 + 1, 1),
                                  elements * (reps // 10 + 1))},
        "vector": {"addmul": _per_op(lambda: _vector_addmul(x.copy(), reps, 0.999, 1e-3), 2 * ne),
                   "div": _per_op(lambda: _vector_div(x.copy(), reps, 0.7), ne),
                   "sin": _per_op(np_vec(np.sin), 20 * big.size),
                   "exp": _per_op(np_vec(np.exp), 20 * big.size)},
    }


def lower_bound(counts: dict, rates: dict) -> float:
    """Seconds for ``counts`` operations at ``rates`` (s per op); pow is priced as exp + log,
    i.e. two exp."""
    return ((counts["add"] + counts["mul"]) * rates["addmul"] + counts["div"] * rates["div"]
            + counts["sin"] * rates["sin"] + (counts["exp"] + 2 * counts["pow"]) * rates["exp"])


def bench_limit(cfg: dict, rows_so_far: list, ctx: dict, sizes: Sizes) -> list:
    """The CPU's lower bound of the paper run (operations counted, measured throughput)."""
    p = ctx["problem"]
    ops = count_operations(p, t=1.0)
    thr = cpu_throughput(sizes.throughput_elements)
    rows = []
    for where in ("per_agent", "per_time"):
        for k, v in ops[where].items():
            rows.append(_row("limit", f"{k}_{where}_rhs", v, "op",
                             "paper scenario, one RHS evaluation at t=1 s", N=p.n_agents, n=2))
    for kind in ("scalar", "vector"):
        for k, v in thr[kind].items():
            rows.append(_row("limit", f"{kind}_{k}_time", v * 1e9, "ns/op", "this CPU"))
    # engine time per agent-RHS evaluation: the fastest paper run (N = 3; the least disturbed
    # by other load) and the largest N of scale_N (CPU time)
    steps = _steps(p)
    per_eval = {"paper_run N=3 (fastest run)": ctx["t_rk4_best"] / (4 * steps * p.n_agents)}
    big = [r for r in rows_so_far if r["case"] == "scale_N" and r["parameter"] ==
           "cost_per_agent_step"]
    if big:
        r = max(big, key=lambda r: r["N"])
        per_eval[f"scale_N N={int(r['N'])}"] = r["value"] * 1e-9 / 4
    n_agents = p.n_agents
    for kind in ("scalar", "vector"):
        agent_bound = lower_bound(ops["per_agent"], thr[kind])
        time_bound = lower_bound(ops["per_time"], thr[kind])
        for label, t_eval in per_eval.items():
            N = n_agents if label.startswith("paper") else float(label.split("N=")[1])
            # time-only terms are shared by all agents: per agent-RHS a share of theirs
            bound = agent_bound + time_bound * engine.TIME_TERMS_PER_STEP / (4 * N)
            rows.append(_row("limit", f"engine_vs_{kind}_bound", t_eval * 1e9, "ns/agent-RHS",
                             label, f"{kind} lower bound", bound * 1e9, t_eval / bound, N=N))
        # the whole paper run at this bound against the time the LSODA-ratio target allows
        n_time = engine.TIME_TERMS_PER_STEP * steps
        run_bound = 4 * steps * n_agents * agent_bound + n_time * time_bound
        allowed = ctx["t_lsoda"] / LSODA_RATIO_TARGET
        rows.append(_row("limit", f"paper_run_{kind}_bound", run_bound, "s",
                         f"{4 * steps * n_agents} agent-RHS + {n_time} time-term evaluations",
                         f"LSODA time / {LSODA_RATIO_TARGET:g} (target)", allowed,
                         run_bound / allowed, N=n_agents, n=p.order))
    return rows


# ----------------------------------------------------------------------------- driver
def run_benchmarks(cfg: dict, sizes: Sizes | None = None, progress=print) -> pd.DataFrame:
    """Run every case on the resolved paper config ``cfg`` and return the tidy table."""
    sizes = sizes or Sizes()
    rows = []
    t0 = time.perf_counter()
    mmap_ok = _large_allocations_via_mmap()
    steps = [("paper_run", None), ("batch", None), ("peer_jax", None), ("scale_N", None),
             ("scale_n", None), ("limit", None)]
    ctx = {}
    for name, _ in steps:
        ts = time.perf_counter()
        if name == "paper_run":
            r, ctx = bench_paper_run(cfg, sizes)
        elif name == "batch":
            r = bench_batch(ctx, sizes)
        elif name == "peer_jax":
            r = bench_peer_jax(cfg, rows, sizes, progress)
        elif name == "scale_N":
            r = bench_scale_N(cfg, sizes)
        elif name == "scale_n":
            r = bench_scale_n(cfg, sizes)
        else:
            r = bench_limit(cfg, rows, ctx, sizes)
        rows += r
        progress(f"[bench] {name}: {time.perf_counter() - ts:.1f} s")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    rows.append(_row("context", "load_average_1min", load, "", "at the end of the bench"))
    rows.append(_row("context", "cpu_count", os.cpu_count() or 0, "cores"))
    rows.append(_row("context", "peak_rss_tracks_live_arrays", float(mmap_ok), "bool",
                     "glibc mallopt(M_MMAP_THRESHOLD) set"))
    rows.append(_row("context", "bench_wall_time", time.perf_counter() - t0, "s"))
    df = pd.DataFrame(rows, columns=COLUMNS)
    return pd.concat([df, target_rows(df)], ignore_index=True)


def target_rows(df: pd.DataFrame) -> pd.DataFrame:
    """One ``target`` row per entry of :data:`TARGETS` whose measured row is in ``df``: the
    measured figure in ``reference_value``, the comparison in ``setting``, and ``value`` 1.0
    when the target holds, 0.0 when it does not."""
    out = []
    for label, case, parameter, desc, column, op, bound in TARGETS:
        sel = df[(df["case"] == case) & (df["parameter"] == parameter)]
        for key, want in desc.items():
            sel = sel[sel[key] == (sel[key].max() if want == "max" else want)]
        if sel.empty:
            continue
        measured = float(sel[column].iloc[0])
        holds = measured <= bound if op == "<=" else measured >= bound
        out.append(_row("target", label, float(holds), "bool", f"{column} {op} {bound:g}",
                        f"{case}/{parameter} {column}", measured, math.nan))
    return pd.DataFrame(out, columns=COLUMNS)


def format_table(df: pd.DataFrame) -> str:
    """Readable text table of the benchmark figures."""
    def fmt(v):
        if math.isnan(v):
            return ""
        if v == 0 or 1e-3 <= abs(v) < 1e6:
            return f"{v:.4g}"
        return f"{v:.3e}"

    view = df[["case", "parameter", "setting", "value", "unit", "reference_value", "ratio"]]
    view = view.assign(value=view["value"].map(fmt), reference_value=view["reference_value"]
                       .map(fmt), ratio=view["ratio"].map(fmt))
    return view.to_string(index=False, max_colwidth=60)


def scaling_figure(df: pd.DataFrame):
    """Cost per agent-step against N and against n, and batch throughput against batch size
    (one line per thread count). Returns a matplotlib Figure; writes nothing."""
    # deferred: matplotlib takes ~2 s to load; only drawing needs it
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.8), layout="constrained")
    ax_n, ax_o, ax_b = fig.subplots(1, 3)
    sel = df[(df["case"] == "scale_N") & (df["parameter"] == "cost_per_agent_step")]
    ax_n.plot(sel["N"], sel["value"], "o-")
    ref = sel.loc[sel["N"] == 30, "value"]
    if len(ref):
        ax_n.axhline(1.5 * ref.iloc[0], ls=":", color="grey", label="1.5 x N=30 (target)")
        ax_n.legend(frameon=False)
    ax_n.set(xscale="log", xlabel="agents N", ylabel="ns per agent-step",
             title="cost per agent-step vs N (n = 2)")
    ax_n.set_ylim(bottom=0)
    sel = df[(df["case"] == "scale_n") & (df["parameter"] == "cost_per_agent_step")]
    ax_o.plot(sel["n"], sel["value"], "o-", label="measured")
    if len(sel):
        n0, c0 = sel["n"].iloc[0], sel["value"].iloc[0]
        ax_o.plot(sel["n"], c0 * sel["n"] / n0, "--", color="grey", label="linear from n=2")
    ax_o.set(xlabel="order n", ylabel="ns per agent-step", title="cost per agent-step vs n")
    ax_o.set_ylim(bottom=0)
    ax_o.legend(frameon=False)
    sel = df[(df["case"] == "batch") & (df["parameter"] == "throughput")]
    for threads, g in sel.groupby("threads"):
        ax_b.plot(g["B"], g["value"], "o-", label=f"{int(threads)} thread(s)")
    ax_b.plot([256, 4096], [3000, 10000], "k_", ms=14, mew=2, label="targets (B=256, 4096)")
    ax_b.set(xscale="log", yscale="log", xlabel="batch size B", ylabel="runs per minute",
             title="batch throughput (paper run, 20 s)")
    ax_b.legend(frameon=False)
    return fig


def _paper_config() -> dict:
    """The resolved paper config, composed from conf/ like the entry points do
    (:func:`stppc.config.loader.load`, which imports Hydra only when the bench runs)."""

    return loader.load(name="config", validate=False)


def main(argv=None) -> int:
    """``make bench``: run the benchmarks, write ``results/bench.parquet``; the exit status."""

    ap = argparse.ArgumentParser(prog="python -m stppc.analysis.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/bench.parquet")
    ap.add_argument("--tiny", action="store_true", help="tiny sizes (smoke test of the machinery)")
    a = ap.parse_args(argv)
    sizes = Sizes.tiny() if a.tiny else Sizes()
    df = run_benchmarks(_paper_config(), sizes, progress=lambda s: print(s, file=sys.stderr))
    print(format_table(df[df["case"] != "target"]))
    targets = df[df["case"] == "target"]
    print("\ntargets:")
    for r in targets.itertuples():
        print(f"  {'MET    ' if r.value else 'NOT MET'} {r.parameter}: {r.reference_value:.4g}"
              f" ({r.setting})")
    io.write_parquet(df, a.out, metadata={"sizes": sizes.__dict__})
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
