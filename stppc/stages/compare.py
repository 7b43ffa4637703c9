"""The compare stage (``python -m pipelines.compare``): STPPC against the baseline, the
variants and the saturation-handling designs (:mod:`stppc.analysis.comparison`), committed as
one run."""

from __future__ import annotations

import math

import pandas as pd

from ..analysis import demand
from ..analysis.comparison import (
    BASELINE_RUN,
    DESIGN_TRAJECTORIES_FILE,
    STPPC_RUN,
    Run,
    compute,
    design_runs,
    design_trajectories,
    designs_table,
    plan,
    problem_of,
    trajectories,
)
from ..engine.layout import A_UMAX, A_UMIN
from ..store import tracking

__all__ = ["DEMAND_FILES", "all_runs", "compare_stage", "demand_of"]

#: The demand envelope's tables (:func:`demand_of`).
DEMAND_FILES = ("demand.parquet", "demand_intervals.parquet", "demand_summary.parquet")


def compare_stage(cfg: dict, out_dir, overrides=None) -> dict:
    """Run the comparison and commit its tables and ``run.json`` as the run ``out_dir``
    (:func:`stppc.store.tracking.tracked_run`); a finished identical run there that verifies is
    reused (``force=true`` recomputes)."""
    return tracking.tracked_run("compare", cfg, out_dir, _compare_into, overrides,
                                n_runs=len(all_runs(cfg)),
                                validate=lambda c: [problem_of(r) for r in all_runs(c)])


def all_runs(cfg: dict) -> list[Run]:
    """Every run of the stage: :func:`plan`'s and, unless ``designs=false``, the design runs."""
    return plan(cfg) + (design_runs(cfg) if cfg.get("designs", True) else [])


def _compare_into(cfg: dict, staging) -> tuple[str, dict]:
    comp = compute(cfg)
    traj = trajectories(comp)
    staging.write_parquet(traj, "trajectories.parquet")
    staging.write_parquet(comp.metrics, "metrics.parquet")
    staging.write_parquet(comp.claims, "claims.parquet")
    designs = designs_table(comp)
    if comp.designs:
        staging.write_parquet(designs, "designs.parquet")
        staging.write_parquet(design_trajectories(comp), DESIGN_TRAJECTORIES_FILE)
    for df, name in zip(demand_of(comp), DEMAND_FILES):
        staging.write_parquet(df, name)
    base = comp.run(BASELINE_RUN).result
    stppc = comp.run(STPPC_RUN).result
    runs = {r.name: {"controller": r.controller, "variant": r.variant, "role": r.role,
                     **r.result.summary()} for r in comp.runs}
    return "ok", {
        "runs": runs,
        "stppc_status": stppc.status,
        "baseline_status": base.status,
        "singularity_time": base.event_time if base.status == "singular" else None,
        "singularity_agent": base.event_agent if base.status == "singular" else None,
        # the singularity above is the baseline's, not the run's own (status is STPPC's)
        "singularity_controller": (comp.run(BASELINE_RUN).controller
                                   if base.status == "singular" else None),
        "verdicts": dict(zip(comp.claims["claim_id"].astype(int).astype(str),
                             comp.claims["verdict"])),
        "metrics": tracking.headline_metrics(traj[traj["run"] == STPPC_RUN], cfg),
        "designs": {label: {r["metric"]: r["value"] if math.isfinite(r["value"]) else None
                            for _, r in d.iterrows()
                            if r["metric"] in ("completed", "singularity_time")}
                    for label, d in designs.groupby("label", sort=False)}}


def demand_of(comp) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """The demand envelope of the comparison's scenario (:func:`stppc.analysis.demand.demand_tables`
    of the STPPC run's problem: the series, the intervals beyond the limits and the summary),
    the summary with the start-up demand ``v(0)`` of every main and design run."""
    series, intervals, summary = demand.demand_tables(problem_of(comp.run(STPPC_RUN)))
    rows, seen = [], set()
    for r in [*(r for r in comp.runs if r.role == "main"), *comp.designs]:
        if r.result is None or r.name in seen:
            continue
        seen.add(r.name)
        agent = problem_of(r).agent[0]
        rows += demand.startup_rows(r.name, r.result.channel("v")[0], agent[:, A_UMIN],
                                    agent[:, A_UMAX])
    start = pd.DataFrame(rows, columns=demand.SUMMARY_COLUMNS)
    return series, intervals, pd.concat([summary, start], ignore_index=True)
