"""The tradeoff stage (``python -m pipelines.tradeoff``): STPPC's auxiliary-system rates swept
at the robustness stage's design points (:mod:`stppc.analysis.tradeoff`), committed as one run."""

from __future__ import annotations

import math

from ..analysis.tradeoff import FILES, compute, settings_of, tunings
from ..store import tracking

__all__ = ["tradeoff_stage"]


def tradeoff_stage(cfg: dict, out_dir, overrides=None) -> dict:
    """Run the sweep and commit ``tradeoff_runs.parquet``, ``tradeoff.parquet`` and
    ``run.json`` as the run ``out_dir`` (:func:`stppc.store.tracking.tracked_run`); a finished
    identical run there that verifies is reused (``force=true`` recomputes)."""
    return tracking.tracked_run("tradeoff", cfg, out_dir, _tradeoff_into, overrides,
                                validate=settings_of)


def _tradeoff_into(cfg: dict, staging) -> tuple[str, dict]:
    res = compute(cfg)
    for name, df in zip(FILES, (res.runs, res.summary)):
        staging.write_parquet(df, name)
    s = res.summary

    def criteria(r) -> dict:
        return {"b_l": r.b_l, "b_u": r.b_u, "completion": r.completion,
                "completion_ci": [r.completion_ci_low, r.completion_ci_high],
                "rms_median": _num(r.rms_median), "rms_common_median": _num(r.rms_common_median),
                "halfwidth_median": _num(r.halfwidth_median)}

    paper = s[s["paper"]]
    return "ok", {
        "n_tunings": len(tunings(cfg, settings_of(cfg))),
        "n_points": int(res.runs["sample"].nunique()),
        "n_runs": len(res.runs),
        "paper": criteria(paper.iloc[0]) if len(paper) else None,
        "pareto": [criteria(r) for r in s[s["pareto"]].itertuples()],
        "timings": {k: round(v, 3) for k, v in res.timings.items()}}


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None
