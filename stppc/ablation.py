"""Ablation jobs and their aggregation.

A sweep (``python -m pipelines.ablate -m observer=on,off aux=on,off shift=on,off``) runs one
job per combination; each job writes, into its own job directory, ``trajectories.parquet``,
``metrics.parquet`` (:mod:`stppc.metrics`) and ``run.json`` (:func:`job_stage`).

:func:`aggregate` builds ``<sweep dir>/ablation_summary.parquet`` from whatever job
directories exist: one row per job and metric, the per-follower metrics reduced to the worst
follower (:func:`stppc.metrics.worst_over_agents`). A job that failed or was interrupted has
no metrics; it still gets its row (``completed = 0``, ``status`` ``failed`` or
``incomplete``), so a partial sweep aggregates too. Hydra calls the aggregation at the end of
a multirun (``pipelines.ablate.AblationSummary``) but skips that callback when a job fails,
hence the standalone command::

    python -m stppc.ablation aggregate SWEEP_DIR

:data:`STANDARD_SET` is the set ``make ablate`` runs.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import pandas as pd

from . import io, metrics, tracking
from .simulate import trajectories_table
from .stages import run_one

SUMMARY_NAME = "ablation_summary.parquet"
SUMMARY_COLUMNS = ["job", "variant", "status", "controller", "event_time", "event_agent",
                   "metric", "value", "unit", "worst_agent"]
#: The standard ablation set: one Hydra multirun per entry, all into the same sweep directory
#: (2 x 2 x 2 factorial of the design parts, then the two alternative readings R5 and R8).
STANDARD_SET = (
    ("observer=on,off", "aux=on,off", "shift=on,off"),
    ("controller.aux_top=integrated",),
    ("controller.observer_base=barrier",),
)
DEFAULT_VARIANT = "default"


def job_stage(cfg: dict, out_dir, overrides=None, variant: str | None = None) -> dict:
    """Simulate one ablation job and write its trajectories, metrics and ``run.json`` into
    ``out_dir``; a finished identical job there is reused.

    Parameters
    ----------
    variant : str, optional
        Label of the job (the sweep's override string); default ``"default"``.
    """
    cached = tracking.reused_record(out_dir, cfg)
    if cached is not None:
        return cached
    variant = variant or DEFAULT_VARIANT
    timer = tracking.Timer()
    result = run_one(cfg)
    out = Path(out_dir)
    traj = trajectories_table(result, run=variant)
    table = metrics.compute(result, cfg, run=variant, variant=variant)
    meta = {"config_hash": tracking.config_hash(cfg), **result.summary()}
    io.write_parquet(traj, out / "trajectories.parquet", metadata=meta)
    io.write_parquet(table, out / "metrics.parquet", metadata=meta)
    singular = result.status == "singular"
    rec = tracking.run_record(cfg, "ablate", result.status, timer, overrides, extra={
        "variant": variant,
        "event_time": result.event_time,
        "event_agent": result.event_agent,
        "singularity_time": result.event_time if singular else None,
        "singularity_agent": result.event_agent if singular else None,
        "n_samples": int(result.t.size),
        "metrics": tracking.headline_metrics(traj, cfg),
        "files": ["trajectories.parquet", "metrics.parquet"]})
    io.write_json(rec, out / tracking.RECORD_NAME)
    return rec


def job_dirs(sweep_dir) -> list[Path]:
    """The job directories of a sweep: its non-hidden subdirectories that hold anything."""
    root = Path(sweep_dir)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir()
                  if p.is_dir() and not p.name.startswith(".") and any(p.iterdir()))


def _job_rows(job: Path) -> list[dict]:
    rec = tracking.load_record(job)
    status = rec.get("status", "incomplete") if rec else "incomplete"
    variant = (rec or {}).get("variant") or job.name
    head = {"job": job.name, "variant": variant, "status": status,
            "controller": ((rec or {}).get("config") or {}).get("controller", {}).get("name"),
            "event_time": (rec or {}).get("event_time"),
            "event_agent": (rec or {}).get("event_agent")}
    table = None
    if status in tracking.TERMINAL_STATUSES and tracking.files_intact(job, ["metrics.parquet"]):
        table = io.read_parquet(job / "metrics.parquet")
    if table is None:
        if status in tracking.TERMINAL_STATUSES:
            head["status"] = "incomplete"
        return [{**head, "metric": "completed", "value": 0.0, "unit": "1",
                 "worst_agent": 0}]
    worst = metrics.worst_over_agents(table)
    return [{**head, "metric": r.metric, "value": r.value, "unit": r.unit,
             "worst_agent": int(r.worst_agent)} for r in worst.itertuples(index=False)]


def aggregate(sweep_dir, write: bool = True) -> pd.DataFrame:
    """Summarise every job directory of ``sweep_dir`` (finished, failed or interrupted) into
    one table and, with ``write``, save it as ``<sweep_dir>/ablation_summary.parquet``."""
    rows = [row for job in job_dirs(sweep_dir) for row in _job_rows(job)]
    df = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    df["event_time"] = pd.to_numeric(df["event_time"]).astype(float)
    df["event_agent"] = pd.to_numeric(df["event_agent"]).astype(float)
    df["value"] = df["value"].astype(float)
    df["worst_agent"] = df["worst_agent"].astype("int32")
    if write:
        io.write_parquet(df, Path(sweep_dir) / SUMMARY_NAME)
    return df


def headline(summary: pd.DataFrame, names=("completed", "singularity_time",
                                           "max_abs_zeta_after_T_b",
                                           "rms_tracking_error_after_T_b", "obs_nrmse_2",
                                           "peak_abs_U_1", "growth_ratio_aux")) -> pd.DataFrame:
    """One line per job with a few metrics (for printing)."""
    d = summary[summary["metric"].isin(names)]
    # one row per job (a pivot_table with dropna=False would cross every job with every status)
    wide = d.drop_duplicates(["job", "metric"]).set_index(["job", "status", "metric"])["value"]
    wide = wide.unstack("metric")
    return wide.reindex(columns=[n for n in names if n in wide.columns]).reset_index()


def _status_line(summary: pd.DataFrame) -> str:
    jobs = summary.drop_duplicates("job")
    counts = ", ".join(f"{n} {s}" for s, n in jobs["status"].value_counts().items())
    return f"{len(jobs)} jobs ({counts})" if len(jobs) else "0 jobs"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m stppc.ablation",
                                description="Aggregate an ablation sweep directory.")
    sub = p.add_subparsers(dest="cmd", required=True)
    agg = sub.add_parser("aggregate", help=f"write <SWEEP_DIR>/{SUMMARY_NAME}")
    agg.add_argument("sweep_dir")
    args = p.parse_args(argv)
    if not Path(args.sweep_dir).is_dir():
        print(f"error: not a directory: {args.sweep_dir}", file=sys.stderr)
        return 2
    summary = aggregate(args.sweep_dir)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(headline(summary).to_string(index=False, float_format=lambda x: f"{x:.4g}"
                                          if math.isfinite(x) else str(x)))
    print(f"ablation: {_status_line(summary)} -> {Path(args.sweep_dir) / SUMMARY_NAME}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
