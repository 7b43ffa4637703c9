"""Preflight of a run: its size estimated from the plain config alone, and a clear refusal of
work that does not fit the machine, before anything is built, computed or written.

:func:`estimate` reads only the solver, topology and plant sections (no graph, no kernel
arrays: a config of 100,000 agents is judged in microseconds). :func:`check` refuses, with a
:class:`~stppc.errors.ConfigError` naming the key most responsible, when

* the output location is not a writable directory (nor creatable in a writable one),
* the estimated peak memory exceeds :data:`MEMORY_FRACTION` of the memory available now,
* the estimated parquet output exceeds the free space of the filesystem of the output,
* a run has more than :data:`MAX_STEPS` RK4 steps,
* the estimated wall time (:func:`wall_seconds`) exceeds ``max_hours`` (default
  :data:`MAX_HOURS`).

The size refusals are overridden by ``force_size=true`` (the time limit also by a larger
``max_hours``); an unwritable location is not (the run would fail at its first write anyway).

Calibration (this machine: 2 shared cores, 23 GB, numba 0.68, pandas 3.1, pyarrow 26; the
simulate stage's work: :func:`stppc.engine.simulate.run_rk4` serial, the trajectories table,
:func:`stppc.store.io.write_parquet`, the headline metrics; ring graphs of N = 3 ... 1000 agents,
order n = 2, outputs of 14 MB ... 1.4 GB):

* memory: the peak RSS (``ru_maxrss``) grows by 2.27 ... 2.34 times the kernel's output
  array (n_samples, N, 13 + 8n) float64 for outputs of 0.46 ... 1.4 GB (1.0 the array, 1.09
  the table, which pandas copies into its own column blocks, 0.2 ... 0.26 the parquet
  conversion and writer buffers), 2.26 through :func:`stppc.stages.simulate.simulate_stage` itself
  (N = 1000, 1.4 GB output, 3.4 GB peak RSS of the process), plus a few tens of MB fixed
  (pyarrow's pools): small runs are dominated by that part (5.9x of the paper run's 14 MB).
  :data:`MEMORY_FACTOR` rounds the factor up by about 10 %.
* disk: the zstd parquet file holds 0.976 (N = 3), 0.765 (N = 30), 0.752 (N = 100), 0.740
  (N = 300), 0.65 ... 0.72 (N = 1000) of the raw row bytes 8 C + 5 (C channels of float64
  except the one-byte ``saturated``, ``t`` float64 and ``agent`` int32): the columns shared
  by all agents at a sample (``t``, ``y_leader``, ``F``, ``T``, mostly the bounds) compress
  away as N grows, the state channels do not. Modelled as :data:`DISK_ROW_FRACTION` of the
  raw bytes per row plus :data:`DISK_SAMPLE_FRACTION` of them per sample.
* time: the serial kernel costs 210 ... 290 ns per agent-step at steady state (N = 3 ...
  1000); in a fresh process the first touch of the output array adds about 2.6 ms per MB
  (page faults of a virtual machine); the table plus parquet write cost 1.3 ... 2.1 us per
  row, the whole stage after the integration (also metrics, checksums, fsync) 4.8 us per row
  with the two cores shared.
* wall time: with the two cores shared by several busy processes, as they usually are here,
  the same kernel took 600 ... 800 ns per agent-step (N = 3 and 1000, serial and parallel):
  :data:`SHARED_MACHINE_FACTOR` times the quiet figure. The guard uses that pessimistic
  figure, so that a request of hours (1,000 agents, ``t_end=5e4``: about 11 h) is refused
  before it starts rather than found out the next morning.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError
from .layout import NBLK, NSC

__all__ = [
    "DISK_ROW_FRACTION",
    "DISK_SAMPLE_FRACTION",
    "IVP_MEMORY_FACTOR",
    "IVP_SECONDS_PER_AGENT_SAMPLE",
    "IVP_SECONDS_PER_AGENT_STEP",
    "MAX_HOURS",
    "MAX_STEPS",
    "MEMORY_FACTOR",
    "MEMORY_FRACTION",
    "MEMORY_OVERHEAD",
    "PROGRESS_AFTER_S",
    "REFERENCE",
    "SECONDS_PER_AGENT_STEP",
    "SECONDS_PER_OUTPUT_BYTE",
    "SECONDS_PER_ROW_WRITTEN",
    "SHARED_MACHINE_FACTOR",
    "Estimate",
    "available_memory",
    "check",
    "describe",
    "estimate",
    "from_counts",
    "max_hours",
    "show_progress",
    "wall_seconds",
]

#: Peak memory of a run over the bytes of its kernel output array (measured 2.27 ... 2.34
#: for the RK4 path, see the module docstring).
MEMORY_FACTOR = 2.5
#: The same for the ``solve_ivp`` path, which also holds the per-sample observation list and
#: its stacked copy (about one more output array each) and the solver's states (measured
#: 5.1 with the fixed part for a 35 MB output, about 3.3 without it).
IVP_MEMORY_FACTOR = 4.5
#: Fixed part of the peak (pyarrow and pandas pools, the writer), bytes.
MEMORY_OVERHEAD = 64 * 2**20
#: Refuse when the estimated peak exceeds this fraction of the memory available now, which
#: leaves room for the other processes of a shared machine and for the estimate's error.
MEMORY_FRACTION = 0.8
#: Parquet bytes per (sample, agent) row as a fraction of its raw bytes 8 C + 5 ...
DISK_ROW_FRACTION = 0.76
#: ... plus this fraction of one row's raw bytes per sample (columns shared by all agents).
DISK_SAMPLE_FRACTION = 0.65
#: Most RK4 steps of one run: 5,000 times the paper run's 2e4 steps. Beyond it the rounding
#: accumulated over the steps (about k eps) exceeds RK4's truncation error at so small a
#: step, so more steps only cost time (at least 26 s per agent at the measured cost).
MAX_STEPS = 10**8
#: Serial RK4 kernel, seconds per agent-step (measured 210 ... 290 ns).
SECONDS_PER_AGENT_STEP = 2.6e-7
#: First touch of the kernel's output memory, seconds per byte (measured about 2.6 ms/MB).
SECONDS_PER_OUTPUT_BYTE = 2.6e-9
#: Tables, parquet write and commit, seconds per (sample, agent) row (1.3 ... 4.8 us).
SECONDS_PER_ROW_WRITTEN = 3e-6
#: ``solve_ivp`` path (LSODA through the compiled right-hand side and one Python call per
#: output sample): seconds per agent and output sample (measured 3.4 ... 4.9 us) ...
IVP_SECONDS_PER_AGENT_SAMPLE = 5e-6
#: ... and per agent and step of length ``solver.max_step`` (a rough floor of the solver's
#: own steps, each a few right-hand side calls through Python).
IVP_SECONDS_PER_AGENT_STEP = 2.5e-5
#: The integration on a machine whose cores are shared, over the quiet estimate (measured
#: 600 ... 800 ns per agent-step against 210 ... 290 ns): the wall-time guard's factor.
SHARED_MACHINE_FACTOR = 3.0
#: Default of the ``max_hours`` key: work estimated to take longer is refused (hours).
MAX_HOURS = 6.0
#: A single run expected to integrate longer than this shows a progress bar.
PROGRESS_AFTER_S = 3.0

#: The paper scenario's values (the schema defaults); the key most responsible for a refusal
#: is the one furthest from its reference in the direction that grows the estimate.
REFERENCE = {"solver.dt": 1e-3, "solver.t_end": 20.0, "solver.sample_dt": 1e-3,
             "solver.max_step": 0.01, "topology.n_agents": 3}


@dataclass(frozen=True)
class Estimate:
    """Size of the work of one stage: ``n_runs`` closed-loop runs of one configuration size.

    Attributes
    ----------
    solver : str
        ``rk4`` or ``solve_ivp``.
    steps : int
        Integration steps per run (RK4: ``round(t_end / dt)``; ``solve_ivp``: the steps of
        length ``max_step``, a floor of the adaptive solver's steps).
    samples : int
        Output samples per run.
    agents, order, n_runs : int
        Followers N, system order n, runs.
    memory_bytes : int
        Estimated peak memory of the whole work (kernel output, table, parquet conversion).
    disk_bytes : int
        Estimated parquet output.
    seconds : float
        Estimated integration time (serial), the part a progress bar covers.
    write_seconds : float
        Estimated time to build the tables and write them.
    """

    solver: str
    steps: int
    samples: int
    agents: int
    order: int
    n_runs: int
    memory_bytes: int
    disk_bytes: int
    seconds: float
    write_seconds: float

    @property
    def channels(self) -> int:
        """Output channels per sample and agent, 13 + 8 n."""
        return NSC + NBLK * self.order

    @property
    def output_bytes(self) -> int:
        """Bytes of the kernel output arrays of all runs (float64)."""
        return self.n_runs * self.samples * self.agents * self.channels * 8

    @property
    def per_run_seconds(self) -> float:
        """Estimated integration time of one run."""
        return self.seconds / max(1, self.n_runs)


def _number(key: str, value, positive: bool = True, finite: bool = True) -> float:
    """``value`` as a float, or a ConfigError naming ``key`` (the config is not yet
    validated when the preflight runs)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:  # numpy scalars
            value = float(value)
        except (TypeError, ValueError):
            raise ConfigError(key, value, "must be a number") from None
    v = float(value)
    if math.isnan(v) or (finite and not math.isfinite(v)):
        raise ConfigError(key, value, "must be finite")
    if positive and not v > 0:
        raise ConfigError(key, value, "must be > 0")
    return v


def _count(key: str, value, least: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ConfigError(key, value, f"must be an integer >= {least}")
    return int(value)


def _section(cfg: dict, name: str) -> dict:
    sec = cfg.get(name)
    if not isinstance(sec, dict):
        raise ConfigError(name, sec, "missing config section")
    return sec


def from_counts(steps: int, samples: int, agents: int, order: int, n_runs: int = 1,
                solver: str = "rk4") -> Estimate:
    """The estimate of ``n_runs`` runs of known step, sample, agent counts and order.

    Parameters
    ----------
    steps, samples : int
        Integration steps and output samples per run.
    agents, order : int
        Followers N and system order n.
    n_runs : int
        Runs (a batch, or the runs of one stage).
    solver : str
        ``rk4`` or ``solve_ivp``.

    Returns
    -------
    Estimate
    """
    channels = NSC + NBLK * order
    out = samples * agents * channels * 8  # one run's kernel output, float64
    rows = samples * agents
    raw_row = 8 * channels + 5  # float64 channels (saturated: 1 byte), t float64, agent int32
    disk = samples * raw_row * (DISK_ROW_FRACTION * agents + DISK_SAMPLE_FRACTION)
    # integration work arrays: state, stage state, two slope arrays, parameters (small)
    state = agents * (4 * (6 * order + 1) + 12 * order + 9) * 8
    if solver == "solve_ivp":
        factor = IVP_MEMORY_FACTOR
        seconds = agents * (samples * IVP_SECONDS_PER_AGENT_SAMPLE
                            + steps * IVP_SECONDS_PER_AGENT_STEP)
    else:
        factor = MEMORY_FACTOR
        seconds = steps * agents * SECONDS_PER_AGENT_STEP + out * SECONDS_PER_OUTPUT_BYTE
    return Estimate(solver=solver, steps=int(steps), samples=int(samples), agents=int(agents),
                    order=int(order), n_runs=int(n_runs),
                    memory_bytes=int(n_runs * (factor * out + state) + MEMORY_OVERHEAD),
                    disk_bytes=int(n_runs * disk), seconds=float(n_runs * seconds),
                    write_seconds=float(n_runs * rows * SECONDS_PER_ROW_WRITTEN))


def _solver_counts(sol: dict) -> tuple[str, int, int]:
    """Solver name, steps and samples per run of the ``solver`` section, computed as
    ``stppc.engine.simulate._steps`` does (without building the problem)."""
    name = sol.get("name", "rk4")
    name = name if name in ("rk4", "solve_ivp") else "rk4"  # a bad name is refused later
    dt = _number("solver.dt", sol.get("dt"))
    t_end = _number("solver.t_end", sol.get("t_end"))
    sample_dt = _number("solver.sample_dt", sol.get("sample_dt"))
    n_steps = round(t_end / dt)
    stride = max(1, round(sample_dt / dt))
    samples = n_steps // stride + 1
    steps = n_steps
    if name == "solve_ivp":
        ms = sol.get("max_step")
        ms = math.inf if ms is None else _number("solver.max_step", ms, finite=False)
        steps = math.ceil(t_end / ms) if math.isfinite(ms) else samples
    return name, steps, samples


def estimate(cfg: dict, n_runs: int = 1) -> Estimate:
    """Estimate the size of ``n_runs`` runs of the resolved config ``cfg`` (a plain dict).

    Reads ``solver`` (name, dt, sample_dt, t_end, max_step), ``topology.n_agents`` and
    ``plant.order`` only; builds nothing, so it takes microseconds at any size.

    Parameters
    ----------
    cfg : dict
        Resolved configuration.
    n_runs : int
        Runs of this size the stage simulates.

    Returns
    -------
    Estimate

    Raises
    ------
    ConfigError
        When one of those keys is missing or not a positive number (an integer for the
        counts).
    """
    name, steps, samples = _solver_counts(_section(cfg, "solver"))
    agents = _count("topology.n_agents", _section(cfg, "topology").get("n_agents"))
    order = _count("plant.order", _section(cfg, "plant").get("order"))
    return from_counts(steps, samples, agents, order, _count("n_runs", n_runs), name)


def _human_bytes(b: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{int(b)} B"


def _human_seconds(s: float) -> str:
    if s < 60:
        return f"{s:.2g} s"
    if s < 3600:
        return f"{s / 60:.2g} min"
    if s < 86400:
        return f"{s / 3600:.2g} h"
    if s < 86400 * 365:
        return f"{s / 86400:.3g} days"
    return f"{s / (86400 * 365):.3g} years"


def describe(est: Estimate) -> str:
    """A one-line human summary of ``est``.

    Parameters
    ----------
    est : Estimate

    Returns
    -------
    str
        E.g. ``"1 run x 3 agents (n=2), 20,000 RK4 steps, 20,001 samples: about 81 MB of
        memory, 14 MB on disk, 0.05 s to integrate + 0.13 s to write"``.
    """
    runs = f"{est.n_runs:,} run{'s' if est.n_runs != 1 else ''}"
    steps = "RK4 steps" if est.solver == "rk4" else "solver steps (at least)"
    return (f"{runs} x {est.agents:,} agents (n={est.order}), {est.steps:,} {steps}, "
            f"{est.samples:,} samples: about {_human_bytes(est.memory_bytes)} of memory, "
            f"{_human_bytes(est.disk_bytes)} on disk, {_human_seconds(est.seconds)} to "
            f"integrate + {_human_seconds(est.write_seconds)} to write")


def wall_seconds(est: Estimate) -> float:
    """The wall time of ``est`` on a shared machine: the integration at
    :data:`SHARED_MACHINE_FACTOR` times the quiet estimate, plus building and writing the
    tables (seconds)."""
    return est.seconds * SHARED_MACHINE_FACTOR + est.write_seconds


def max_hours(cfg: dict) -> float:
    """The ``max_hours`` of ``cfg`` (default :data:`MAX_HOURS`); ConfigError ``max_hours``
    when it is not a positive number (``inf`` turns the time limit off)."""
    value = cfg.get("max_hours")
    if isinstance(value, bool):
        raise ConfigError("max_hours", value, "must be a number of hours")
    return MAX_HOURS if value is None else _number("max_hours", value, finite=False)


def available_memory() -> int:
    """Memory available to a new allocation now, bytes: ``MemAvailable`` of /proc/meminfo
    (physical memory where it is not readable), capped by the cgroup limit less its usage."""
    avail = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return 2**63 - 1  # unknown: do not refuse on memory
    for limit_f, usage_f in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                             ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                              "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_f).read_text().strip()
            usage = int(Path(usage_f).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit.isdigit():  # v2 "max" means no limit; v1's is a huge number then
            avail = min(avail, max(0, int(limit) - usage))
        break
    return avail


def _existing_base(out_dir) -> Path:
    """``out_dir`` when it exists, else its nearest existing ancestor."""
    p = Path(str(out_dir)).expanduser().absolute()
    for q in (p, *p.parents):
        if q.exists():
            return q
    return Path(p.anchor)


def _check_location(out_dir) -> Path:
    """The nearest existing directory of ``out_dir`` (the filesystem the output goes to);
    ConfigError ``out_dir`` when the location is a file or cannot be written."""
    base = _existing_base(out_dir)
    target = Path(str(out_dir)).expanduser().absolute()
    if not base.is_dir():
        what = "is a file" if base == target else f"lies under the file {base}"
        raise ConfigError("out_dir", str(out_dir), f"{what}; a directory is needed")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError("out_dir", str(out_dir), f"cannot be written ({base} is not "
                          "writable)")
    return base


def _responsible(cfg: dict, keys) -> str:
    """Of ``keys``, the one whose value is furthest (as a ratio) from the paper scenario's
    in the direction that grows the work; the first key on a tie."""
    sol = cfg.get("solver") or {}
    topo = cfg.get("topology") or {}
    values = {"solver.dt": sol.get("dt"), "solver.t_end": sol.get("t_end"),
              "solver.sample_dt": sol.get("sample_dt"), "solver.max_step": sol.get("max_step"),
              "topology.n_agents": topo.get("n_agents")}
    grows_with = {"solver.t_end", "topology.n_agents"}  # the others grow the work as they shrink
    best, best_r = keys[0], -math.inf
    for k in keys:
        try:
            v = float(values[k])
        except (TypeError, ValueError):
            continue
        if not v > 0 or not math.isfinite(v):
            continue
        r = v / REFERENCE[k] if k in grows_with else REFERENCE[k] / v
        if r > best_r:
            best, best_r = k, r
    return best


def _value(cfg: dict, key: str):
    sec, name = key.split(".")
    return (cfg.get(sec) or {}).get(name)


def check(cfg: dict, out_dir, n_runs: int = 1, force_size: bool | None = None) -> Estimate:
    """Refuse work that does not fit: see the module docstring. Writes nothing.

    Parameters
    ----------
    cfg : dict
        Resolved configuration (plain dict).
    out_dir : path or None
        Where the output goes; None skips the location and disk checks.
    n_runs : int
        Runs of this size the stage simulates.
    force_size : bool or None
        Run even when the estimate exceeds the machine; default ``cfg.get('force_size')``.

    Returns
    -------
    Estimate
        The estimate (also when forced past a refusal).

    Raises
    ------
    ConfigError
        ``out_dir`` when the location is not a writable directory, ``max_hours`` when it is
        not a positive number; otherwise, unless forced, the key most responsible
        (``solver.dt``, ``solver.t_end``, ``solver.sample_dt``, ``solver.max_step``,
        ``topology.n_agents``) when the memory, disk, step or time limit is exceeded, the
        message giving the estimate in human units.
    """
    est = estimate(cfg, n_runs)
    if force_size is None:
        force_size = bool(cfg.get("force_size", False))
    base = _check_location(out_dir) if out_dir is not None else None
    hours = max_hours(cfg)
    if force_size:
        return est
    # (what is exceeded, the keys that grow it), in the order memory, disk, steps
    sample_keys = ("topology.n_agents", "solver.t_end", "solver.sample_dt")
    problems = []
    avail = available_memory()
    if est.memory_bytes > MEMORY_FRACTION * avail:
        msg = (f"needs about {_human_bytes(est.memory_bytes)} of memory, "
               f"{_human_bytes(avail)} available (runs may use {MEMORY_FRACTION:.0%} of it)")
        problems.append((msg, sample_keys))
    if base is not None:
        free = shutil.disk_usage(base).free
        if est.disk_bytes > free:
            msg = (f"needs about {_human_bytes(est.disk_bytes)} on disk, "
                   f"{_human_bytes(free)} free on {base}")
            problems.append((msg, sample_keys))
    if est.steps > MAX_STEPS:
        step_key = "solver.max_step" if est.solver == "solve_ivp" else "solver.dt"
        msg = f"{est.steps:.3g} steps per run, more than the {MAX_STEPS:.0e} allowed"
        problems.append((msg, ("solver.t_end", step_key)))
    wall = wall_seconds(est)
    if wall > hours * 3600:
        step_key = "solver.max_step" if est.solver == "solve_ivp" else "solver.dt"
        msg = (f"would take about {_human_seconds(wall)} on this machine with its cores "
               f"shared, more than max_hours={hours:g}")
        problems.append((msg, ("topology.n_agents", "solver.t_end", step_key)))
    if not problems:
        return est
    key = _responsible(cfg, problems[0][1])
    also = " or raise max_hours" if any("max_hours=" in p for p, _ in problems) else ""
    reason = (f"too large for this machine: {'; '.join(p for p, _ in problems)} (estimate: "
              f"{describe(est)}); reduce {key}{also} or set force_size=true to run anyway")
    raise ConfigError(key, _value(cfg, key), reason)


def show_progress(est: Estimate) -> bool:
    """Whether a run of this estimate is long enough for a progress bar
    (:data:`PROGRESS_AFTER_S`)."""
    return est.per_run_seconds > PROGRESS_AFTER_S
