"""The frontier stage (``python -m pipelines.frontier``): the study of
:mod:`stppc.analysis.frontier` computed chunk by chunk, each finished chunk kept through the run
store, and committed as one run.

A finished chunk is kept in the run's sidecar (:class:`stppc.store.chunks.ChunkStore`) as soon
as it is computed, whichever runner computed it (``frontier.runner=local`` in this process,
``dask`` on a cluster); a stage that is interrupted (killed, a full disk, Ctrl-C, a worker
lost) and run again with the same study computes only the chunks not yet kept. The chunks'
key is the config without the keys that only say where the chunks run
(:data:`RUNNER_KEYS`) and the code fingerprint, so a study started on one runner resumes on
another; the merged tables are always read back from the kept chunks, so they are the same
whatever computed them.
"""

from __future__ import annotations

import copy
import hashlib
import math
import time

from ..analysis.frontier import (
    CURVES_FILE,
    MARGINS_FILE,
    POINTS_FILE,
    chunk_count,
    chunk_samples,
    frontier_parameters,
    merge_chunks,
    run_chunks,
    settings_of,
    tables,
)
from ..analysis.robustness import design_configs, simulation_config
from ..engine.progress import bar
from ..store import commit, tracking
from ..store.chunks import ChunkStore

__all__ = ["RUNNER_KEYS", "chunk_key", "frontier_stage"]

#: Keys of ``frontier`` that say where the chunks run, not what they hold.
RUNNER_KEYS = ("runner", "scheduler", "workers", "processes")


def chunk_key(cfg: dict) -> str:
    """What the chunks of ``cfg`` are of: the hash of the config without :data:`RUNNER_KEYS`
    and of the code fingerprint (16 hex digits)."""
    c = copy.deepcopy(cfg)
    for k in RUNNER_KEYS:
        (c.get("frontier") or {}).pop(k, None)
    blob = f"{commit.config_hash(c)}:{tracking.code_fingerprint()}"
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def frontier_stage(cfg: dict, out_dir, overrides=None, client=None) -> dict:
    """Run the frontier study and commit ``frontier_points.parquet``,
    ``frontier_curves.parquet``, ``frontier_margins.parquet`` and ``run.json`` as the run
    ``out_dir`` (:func:`stppc.store.tracking.tracked_run`); a finished identical run there
    that verifies is reused (``force=true`` recomputes).

    Parameters
    ----------
    cfg : dict
        The plain frontier stage config.
    out_dir : path
        The run directory.
    overrides : list of str, optional
        The overrides it was composed with (for the record).
    client : dask.distributed.Client, optional
        With ``frontier.runner=dask``: an existing client instead of one the stage opens.
    """
    s = settings_of(cfg)
    n = chunk_count(s)
    rec = tracking.tracked_run("frontier", cfg, out_dir,
                               lambda c, staging: _frontier_into(c, staging, client), overrides,
                               n_runs=_batch_runs(cfg, s), validate=_validate)
    if not rec.get("reused"):  # committed: its chunks have served (the key it computed them
        # under, recorded: the code may have changed while it ran)
        target = commit.check_target(cfg.get("out_dir") if out_dir is None else out_dir,
                                     stage="frontier")
        with commit.lock(target, rec.get("config_hash") or "", "frontier"):
            ChunkStore(target, rec["chunks"]["key"]).clear()
    rec.setdefault("n_chunks", n)
    return rec


def _batch_runs(cfg: dict, s) -> int:
    """The runs one chunk holds in memory at once (every design at each of its points), as
    runs on the solver's output grid (what the preflight estimate assumes): a chunk's runs
    are sampled every ``frontier.sample_dt``."""
    per_point = 2 + len(design_configs(simulation_config(cfg)))
    ratio = float(cfg["solver"]["sample_dt"]) / float(s.sample_dt)
    return max(1, round(per_point * s.chunk * ratio))


def _validate(cfg: dict) -> None:
    """Bad input of the stage, before anything is written."""
    frontier_parameters(cfg, settings_of(cfg))


def _frontier_into(cfg: dict, staging, client=None) -> tuple[str, dict]:
    s = settings_of(cfg)
    chunks = ChunkStore(staging.target, chunk_key(cfg))
    for line in chunks.open():
        print(f"frontier: {line}", flush=True)
    n = chunk_count(s)
    kept = chunks.finished(range(n))
    todo = [k for k in range(n) if k not in set(kept)]
    t0 = time.perf_counter()
    left = sum(len(chunk_samples(s, k)) for k in todo)
    with bar(total=s.samples, initial=s.samples - left, desc="frontier", unit="point") as b:
        run_chunks(cfg, todo, chunks.write, progress=b, client=client)
    sweep_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    fr = tables(merge_chunks(chunks.read(k) for k in range(n)), s)
    staging.write_parquet(fr.points, POINTS_FILE)
    staging.write_parquet(fr.curves, CURVES_FILE)
    staging.write_parquet(fr.margins, MARGINS_FILE)
    return "ok", {
        "n_samples": int(s.samples),
        "n_runs": len(fr.points),
        "runner": s.runner,
        "chunks": {"total": n, "computed": len(todo), "reused": len(kept),
                   "key": chunks.key},
        "margins": {f"{r.controller}:{r.outcome}": {
            "status": r.status, "margin": _num(r.margin), "ci": [_num(r.ci_low),
                                                                _num(r.ci_high)],
            "fraction_above_1": _num(r.fraction_above_1), "n_above_1": int(r.n_above_1)}
            for r in fr.margins.itertuples()},
        "timings": {"sweep_s": round(sweep_s, 3),
                    "tables_s": round(time.perf_counter() - t0, 3)}}


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None
