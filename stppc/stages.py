"""Stage functions called by the thin Hydra entry points: config dict in, files out.

Each stage validates everything first (a :class:`~stppc.errors.ConfigError` leaves nothing
behind), computes, then writes its tables atomically and its ``run.json`` last.
"""

from __future__ import annotations

from pathlib import Path

from . import io, tracking
from .scenario import build_problem
from .simulate import run_rk4, run_solve_ivp, trajectories_table


def run_one(cfg: dict):
    """Validate ``cfg`` and simulate it with the configured solver; returns the Result."""
    problem = build_problem(cfg)
    sol = cfg["solver"]
    if sol["name"] == "rk4":
        return run_rk4(problem, parallel=False)[0]
    return run_solve_ivp(problem, method=sol["method"], rtol=sol["rtol"], atol=sol["atol"],
                         max_step=sol.get("max_step") or float("inf"))


def simulate_stage(cfg: dict, out_dir, overrides=None) -> dict:
    """Run one closed-loop simulation and write ``trajectories.parquet`` and ``run.json``.

    A finished run with the same config hash and code fingerprint in ``out_dir`` is reused
    (``force=true`` recomputes)."""
    cached = tracking.reused_record(out_dir, cfg)
    if cached is not None:
        return cached
    timer = tracking.Timer()
    result = run_one(cfg)
    out = Path(out_dir)
    table = trajectories_table(result)
    io.write_parquet(table, out / "trajectories.parquet",
                     metadata={"config_hash": tracking.config_hash(cfg), **result.summary()})
    rec = tracking.run_record(cfg, "simulate", result.status, timer, overrides,
                              extra={"event_time": result.event_time,
                                     "event_agent": result.event_agent,
                                     "singularity_time": result.event_time
                                     if result.status == "singular" else None,
                                     "singularity_agent": result.event_agent
                                     if result.status == "singular" else None,
                                     "n_samples": int(result.t.size),
                                     "metrics": tracking.headline_metrics(table, cfg),
                                     "files": ["trajectories.parquet"]})
    io.write_json(rec, out / tracking.RECORD_NAME)
    return rec
