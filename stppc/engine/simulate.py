"""Python front of the engine: run a :class:`~stppc.engine.problem.Problem` with the batched RK4
kernel or with the ``solve_ivp`` reference path, and tidy the result into a table."""

from __future__ import annotations

import functools
import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
import pandas as pd
from numba import get_num_threads
from scipy.integrate import solve_ivp

from . import preflight
from . import progress as progress_bars
from .kernel import initial_state, observe_flat, rhs_flat, rk4_chunk_kernels
from .layout import (
    NST,
    ST_AGENT,
    ST_CODE,
    ST_NSAMP,
    ST_TIME,
    STATUS_NAMES,
    channel_names,
    n_channels,
    n_states,
)
from .problem import Problem

__all__ = [
    "CHUNK_SECONDS",
    "IVP_METHODS",
    "SOLVERS",
    "STOP_CHUNK_SECONDS",
    "Precompile",
    "Result",
    "order_kernels_cached",
    "precompile_orders",
    "run_rk4",
    "run_solve_ivp",
    "solve",
    "trajectories_table",
]


@dataclass
class Result:
    """One run: sample times, observation channels (n_samples, N, C) and the outcome."""

    t: np.ndarray
    obs: np.ndarray
    status: str
    event_time: float | None
    event_agent: int | None  # 1-based follower index
    order: int

    @property
    def channels(self) -> list[str]:
        return channel_names(self.order)

    def channel(self, name: str) -> np.ndarray:
        """(n_samples, N) array of one channel."""
        where = _channel_index(self.order)
        if name not in where:
            raise ValueError(f"no output channel {name!r} (order {self.order}: "
                             f"{', '.join(where)})")
        return self.obs[:, :, where[name]]

    def summary(self) -> dict:
        return {"status": self.status, "event_time": self.event_time,
                "event_agent": self.event_agent, "n_samples": int(self.t.size)}


@functools.cache
def _channel_index(order: int) -> dict[str, int]:
    """Channel name -> index in the output of a system of order ``order``."""
    return {name: k for k, name in enumerate(channel_names(order))}


def _steps(problem: Problem):
    n_steps = round(problem.t_end / problem.dt)
    stride = max(1, round(problem.sample_dt / problem.dt))
    n_samples = n_steps // stride + 1
    return n_steps, stride, n_samples


def _status(row, order, stride, dt, obs) -> Result:
    code = int(row[ST_CODE])
    ns = int(row[ST_NSAMP])
    t = np.arange(ns) * stride * dt
    ev_t = None if code == 0 else float(row[ST_TIME])
    ev_a = None if code == 0 or row[ST_AGENT] < 0 else int(row[ST_AGENT]) + 1
    return Result(t, obs[:ns], STATUS_NAMES[code], ev_t, ev_a, order)


def run_rk4(problem: Problem, parallel: bool = True, progress: bool | None = None,
            chunk_steps: int | None = None) -> list[Result]:
    """Integrate every member of the batch with the compiled fixed-step RK4 kernel.

    Parameters
    ----------
    problem : Problem
        The batch to integrate.
    parallel : bool
        Members in parallel (numba prange) or on one thread.
    progress : bool or None
        Show a progress bar of the steps; only ever on a terminal (:mod:`stppc.engine.progress`).
        None: for a single run (batch of one) whose estimated integration time
        (:func:`stppc.engine.preflight.from_counts`) exceeds :data:`stppc.engine.preflight.PROGRESS_AFTER_S`.
    chunk_steps : int or None
        Steps per kernel call. None: one call, or chunks of about :data:`CHUNK_SECONDS` when
        a bar is shown, or of about :data:`STOP_CHUNK_SECONDS` for a longer run without one
        (a signal is handled between two calls). The results are bit-identical for every chunking.

    Returns
    -------
    list of Result
        One per batch member.
    """
    n_steps, stride, n_samples = _steps(problem)
    B, N = problem.batch, problem.n_agents
    # every sample up to a stop is written by the kernel and only those are read (_status)
    out = np.empty((B, n_samples, N, n_channels(problem.order)))
    status = np.zeros((B, NST))
    est = preflight.from_counts(n_steps, n_samples, N, problem.order, B)
    wall = est.seconds / (min(B, get_num_threads()) if parallel else 1)
    # automatic for a single run only: a batch is a sweep's or a comparison's unit of work,
    # whose caller shows its own bar (or passes progress=True)
    auto = B == 1 and wall > preflight.PROGRESS_AFTER_S
    show = progress_bars.enabled() and (auto if progress is None else bool(progress))
    if chunk_steps is None:
        # a signal (Ctrl-C) is handled between two kernel calls: a long run without a bar
        # is cut into calls of about STOP_CHUNK_SECONDS (bit-identical for any chunking)
        per_call = CHUNK_SECONDS if show else STOP_CHUNK_SECONDS
        chunk_steps = (max(1, math.ceil(per_call * n_steps / max(wall, 1e-9)))
                       if show or wall > STOP_CHUNK_SECONDS else n_steps + 1)
    _integrate(problem, n_steps, stride, max(1, int(chunk_steps)), parallel, show, out, status)
    return [_status(status[b], problem.order, stride, problem.dt, out[b]) for b in range(B)]


#: Target seconds per kernel call when a progress bar is shown (a few updates a second;
#: each call costs a thread launch and a state copy, nothing measurable at this length).
CHUNK_SECONDS = 0.25
#: Longest kernel call (estimated seconds) of a run without a bar, so that an interruption
#: stops it within about this time.
STOP_CHUNK_SECONDS = 1.0


def _integrate(problem: Problem, n_steps: int, stride: int, chunk: int, parallel: bool,
               show: bool, out: np.ndarray, status: np.ndarray) -> None:
    """Steps [0, n_steps] in kernel calls of ``chunk`` steps (one call when ``chunk`` covers
    them), with a bar when ``show``."""
    B, N = problem.batch, problem.n_agents
    X = np.empty((B, N, n_states(problem.order)))  # the states between two chunks
    kern = rk4_chunk_kernels(problem.order)[0 if parallel else 1]
    args = (problem.gains, problem.agent, problem.scen, problem.flags, problem.dist,
            problem.indptr, problem.indices, problem.weights, problem.pins, out, status, X)
    if chunk > n_steps and not show:
        kern(0.0, problem.dt, n_steps, stride, 0, n_steps + 1, *args)
        return
    desc = f"RK4 {N} agent{'s' if N != 1 else ''}" + (f" x {B} runs" if B > 1 else "")
    with progress_bars.bar(total=n_steps, desc=desc, unit="step", unit_scale=True,
                           disable=not show) as bar:
        for k0 in range(0, n_steps + 1, chunk):
            k1 = min(k0 + chunk, n_steps + 1)
            kern(0.0, problem.dt, n_steps, stride, k0, k1, *args)
            bar.update(min(k1, n_steps) - min(k0, n_steps))
            if np.all(status[:, ST_CODE] != 0.0):  # every member stopped
                bar.set_postfix_str(", ".join(sorted({STATUS_NAMES[int(c)]
                                                      for c in status[:, ST_CODE]})))
                break


def run_solve_ivp(problem: Problem, method="LSODA", rtol=1e-8, atol=1e-10, max_step=np.inf,
                  b: int = 0) -> Result:
    """Integrate member ``b`` with ``scipy.integrate.solve_ivp`` through the same compiled
    right-hand side; a terminal event stops the run at the barrier."""
    args = problem.args(b)
    N, n = problem.n_agents, problem.order
    x0 = initial_state(*args, 0.0).ravel()
    _, stride, n_samples = _steps(problem)
    t_eval = np.arange(n_samples) * stride * problem.dt

    def fun(t, y):
        return rhs_flat(t, np.ascontiguousarray(y), N, *args)[0]

    def barrier(t, y):
        return rhs_flat(t, np.ascontiguousarray(y), N, *args)[1]

    barrier.terminal = True
    barrier.direction = -1
    sol = solve_ivp(fun, (0.0, t_eval[-1]), x0, method=method, rtol=rtol, atol=atol,
                    t_eval=t_eval, events=barrier, max_step=max_step)
    obs = np.array([observe_flat(t, np.ascontiguousarray(sol.y[:, k]), N, *args) for k, t in enumerate(sol.t)])
    if obs.size == 0:
        obs = np.zeros((0, N, n_channels(n)))
    status, ev_t, ev_a = "ok", None, None
    if sol.t_events[0].size:
        status = "singular"
        ev_t = float(sol.t_events[0][0])
        # agent attaining the smallest margin just before the event
        ev_a = int(np.argmin(obs[-1, :, channel_names(n).index("margin")])) + 1 if len(obs) else None
    elif sol.status != 0 or not np.all(np.isfinite(sol.y)):
        status = "diverged"
        ev_t = float(sol.t[-1]) if sol.t.size else 0.0
    return Result(sol.t, obs, status, ev_t, ev_a, n)


def _solve_rk4(problem: Problem, solver: dict, parallel: bool) -> list[Result]:
    return run_rk4(problem, parallel=parallel)


def _solve_ivp(problem: Problem, solver: dict, parallel: bool) -> list[Result]:
    return [run_solve_ivp(problem, method=solver["method"], rtol=solver["rtol"],
                          atol=solver["atol"], max_step=solver.get("max_step") or np.inf, b=b)
            for b in range(problem.batch)]


#: ``solver.name`` -> ``f(problem, solver, parallel)``, the integrator of every member of a
#: batch: the compiled fixed-step RK4 kernel (one call for the batch) or
#: ``scipy.integrate.solve_ivp`` through the same right-hand side (one call per member,
#: ``solver.method``, ``rtol``, ``atol``, ``max_step``). A new one is a function and a line.
SOLVERS = {"rk4": _solve_rk4, "solve_ivp": _solve_ivp}
#: ``solver.method`` of ``solve_ivp``.
IVP_METHODS = ("LSODA", "Radau", "BDF", "RK45", "DOP853")


def solve(problem: Problem, solver: dict, parallel: bool = True) -> list[Result]:
    """Integrate every member of ``problem`` with the integrator ``solver["name"]``.

    Parameters
    ----------
    problem : Problem
        The batch (:func:`stppc.config.scenario.stack` of single-run problems).
    solver : dict
        The ``solver`` config node (or a dict with its keys; ``solve_ivp`` reads ``method``,
        ``rtol``, ``atol`` and ``max_step``, None for no limit).
    parallel : bool
        RK4: members in parallel (numba prange) or on one thread.

    Returns
    -------
    list of Result
        One per member, in batch order.
    """
    return SOLVERS[solver["name"]](problem, solver, parallel)


def trajectories_table(result: Result, run: str | None = None) -> pd.DataFrame:
    """Tidy trajectories, one row per (sample, agent), agents numbered from 1."""
    ns, N, C = result.obs.shape
    df = pd.DataFrame(result.obs.reshape(ns * N, C), columns=result.channels)
    df.insert(0, "agent", np.tile(np.arange(1, N + 1, dtype=np.int32), ns))
    df.insert(0, "t", np.repeat(result.t, N))
    df["saturated"] = df["saturated"].astype(bool)
    if run is not None:
        df.insert(0, "run", run)
    return df


class Precompile:
    """Worker processes that compile (or load) the RK4 kernels of some system orders while
    this process goes on; :meth:`wait` blocks until they are done. A worker that fails only
    costs the time (this process then compiles that order itself on first use), so its output
    is not shown."""

    def __init__(self, procs: list):
        self.procs = procs

    def wait(self, timeout: float = 900.0) -> None:
        for p in self.procs:
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.kill()
        self.procs = []


def order_kernels_cached(n: int) -> bool:
    """Whether the parallel RK4 kernel of order ``n`` is in numba's cache directory (by its
    index file, :func:`stppc.engine.kernel.order_cache_dir`)."""
    base = numba.config.CACHE_DIR
    return bool(base) and any(Path(base, f"order{int(n)}").glob("*/*rk4_chunk-*.nbi"))


def precompile_orders(cfgs: list, skip: tuple = ()) -> Precompile:
    """Start one process per system order of the simulation configs ``cfgs`` (not in
    ``skip``, and not already cached) that compiles its RK4 kernel by running the first config
    of that order (pass short runs). numba compiles on one core, so a check that needs the n = 2
    and n = 3 kernels compiles both at once instead of one after the other; each order has its
    own cache index (:func:`stppc.engine.kernel.order_cache_dir`), so the workers cannot overwrite
    each other's entries."""
    first = {}
    for c in cfgs:
        first.setdefault(int(c["plant"].get("order", 2)), c)
    procs = []
    pkg_parent = str(Path(__file__).parent.parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        filter(None, [pkg_parent, os.environ.get("PYTHONPATH")])), "STPPC_PROGRESS": "0"}
    for n, c in first.items():
        if n in skip or order_kernels_cached(n):
            continue
        code = ("import json, sys\n"
                "from stppc.config.scenario import build_problem\n"
                "from stppc.engine.simulate import run_rk4\n"
                "cfg = json.load(sys.stdin)\n"
                "run_rk4(build_problem(cfg), progress=False)\n")
        proc = subprocess.Popen([sys.executable, "-c", code], env=env, text=True,
                                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        proc.stdin.write(json.dumps(c))
        proc.stdin.close()
        procs.append(proc)
    return Precompile(procs)
