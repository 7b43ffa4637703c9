"""Stage functions called by the thin Hydra entry points: config dict in, files out.

Each stage validates everything first (a :class:`~stppc.errors.ConfigError` leaves nothing
behind), computes into a staging directory and commits it as a run in one step
(:func:`stppc.store.tracking.tracked_run`, :mod:`stppc.store.commit`).
"""

from __future__ import annotations

from ..analysis.comparison import run_one
from ..config.scenario import build_problem
from ..engine.simulate import trajectories_table
from ..store import tracking

__all__ = ["simulate_stage"]


def simulate_stage(cfg: dict, out_dir, overrides=None) -> dict:
    """Run one closed-loop simulation and commit ``trajectories.parquet`` and ``run.json``
    as the run ``out_dir`` (:func:`stppc.store.tracking.tracked_run`).

    A finished run with the same config hash and code fingerprint in ``out_dir`` that
    verifies is reused (``force=true`` recomputes)."""
    return tracking.tracked_run("simulate", cfg, out_dir, _simulate_into, overrides,
                                validate=build_problem)


def _simulate_into(cfg: dict, staging) -> tuple[str, dict]:
    result = run_one(cfg)
    table = trajectories_table(result)
    staging.write_parquet(table, "trajectories.parquet", metadata=result.summary())
    return result.status, {"event_time": result.event_time,
                           "event_agent": result.event_agent,
                           "singularity_time": result.event_time
                           if result.status == "singular" else None,
                           "singularity_agent": result.event_agent
                           if result.status == "singular" else None,
                           "n_samples": int(result.t.size),
                           "metrics": tracking.headline_metrics(table, cfg)}
