"""Ablation stage: ``python -m pipelines.ablate``.

* In a multirun (``-m observer=on,off aux=on,off shift=on,off``) each job simulates one
  combination and writes ``trajectories.parquet``, ``metrics.parquet`` and ``run.json`` into its
  own directory ``<sweep dir>/<overrides>/`` (:func:`stppc.ablation.job_stage`); at the end of
  the multirun :class:`AblationSummary` writes ``<sweep dir>/ablation_summary.parquet``
  (Hydra skips it when a job fails: then run ``python -m stppc.ablation aggregate SWEEP_DIR``).
* Run once (``out_dir=DIR``, as ``make ablate`` and ``make reproduce`` do), it runs the standard
  set :data:`stppc.ablation.STANDARD_SET` as Hydra multiruns into ``DIR`` (the other overrides
  apply to every job), aggregates them and writes the sweep's ``run.json``.
"""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig

from pipelines.common import CONF_DIR, ROOT, cli, guarded, run_stage
from stppc import ablation, io, tracking
from stppc.scenario import build_problem

NON_SWEEP_KEYS = ("out_dir", "force")


class AblationSummary(Callback):
    """``on_multirun_end``: aggregate the sweep directory into ``ablation_summary.parquet``."""

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir))
        summary = ablation.aggregate(sweep_dir)
        print(f"ablation: {ablation._status_line(summary)} -> {sweep_dir / ablation.SUMMARY_NAME}")


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def standard_set(cfg: dict, out_dir, overrides=None) -> dict:
    """Run :data:`stppc.ablation.STANDARD_SET` into ``out_dir`` (one Hydra multirun per
    entry, this process's other overrides passed on), aggregate, write ``run.json``."""
    cached = tracking.reused_record(out_dir, cfg)
    if cached is not None:
        return cached
    build_problem(cfg)  # bad input stops here, before any job
    timer = tracking.Timer()
    passed = [o for o in overrides or [] if _key(o) != "out_dir"]
    exclude = sorted({*NON_SWEEP_KEYS, *(_key(o) for o in passed)})
    codes = []
    for sweep in ablation.STANDARD_SET:
        cmd = [sys.executable, "-m", "pipelines.ablate", "-m", *sweep, *passed,
               f"hydra.sweep.dir={Path(out_dir).resolve()}",
               f"hydra.job.config.override_dirname.exclude_keys=[{','.join(exclude)}]"]
        codes.append(subprocess.run(cmd, cwd=ROOT, check=False).returncode)
    summary = ablation.aggregate(out_dir)
    jobs = dict(summary.drop_duplicates("job")[["job", "status"]].itertuples(index=False))
    done = all(s in tracking.TERMINAL_STATUSES for s in jobs.values()) and not any(codes)
    rec = tracking.run_record(cfg, "ablate", "ok" if done else "failed", timer, overrides,
                              extra={"jobs": jobs, "sweeps": [list(s) for s in ablation.STANDARD_SET],
                                     "sweep_exit_codes": codes,
                                     "files": [ablation.SUMMARY_NAME]})
    io.write_json(rec, Path(out_dir) / tracking.RECORD_NAME)
    return rec


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="ablate")
@guarded
def main(cfg: DictConfig) -> dict:
    hc = HydraConfig.get()
    if hc.mode == RunMode.MULTIRUN:
        job = functools.partial(ablation.job_stage, variant=hc.job.override_dirname or None)
        return run_stage("ablate", job, cfg)
    rec = run_stage("ablate", standard_set, cfg)
    if rec["status"] != "ok":
        sys.exit(1)
    return rec


if __name__ == "__main__":
    cli(main)
