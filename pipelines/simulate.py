"""Simulate stage: ``python -m pipelines.simulate [overrides]``.

Writes ``trajectories.parquet`` (tidy by agent) and ``run.json`` (resolved config, status,
singularity time and agent, wall time, provenance, headline metrics) into ``out_dir``. A
finished run with the same config hash and code is reused (``force=true`` recomputes); in a
multirun, rerunning with the same ``hydra.sweep.dir`` computes only the missing jobs.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from pipelines.common import CONF_DIR, cli, guarded, register_configs, run_stage
from stppc.config import loader
from stppc.store import commit as store
from stppc.store import tracking

register_configs(loader.schemas_of("config"))


def simulate(cfg: dict, out_dir, overrides=None) -> dict:
    """The simulate stage (:func:`stppc.stages.simulate.simulate_stage`), but a finished run that
    verifies is returned before the simulation code is imported: numba, scipy and the
    kernels cost about a second per process, which a rerun of a finished sweep would pay in
    every worker only to find that there is nothing to do. The check is the stage's own
    first step (:func:`stppc.store.tracking.reuse` after :func:`stppc.store.commit.check_target`,
    read without the lock, quiet); anything else goes to the stage, which repeats it."""
    target = store.check_target(cfg.get("out_dir") if out_dir is None else out_dir,
                                stage="simulate")
    rec = tracking.reuse(target, cfg, "simulate")
    if rec is not None:
        return rec
    # deferred: loads the compiled engine (numba); not needed before the stage runs
    from stppc.stages import simulate as stages

    return stages.simulate_stage(cfg, out_dir, overrides=overrides)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
@guarded
def main(cfg: DictConfig) -> dict:
    return run_stage("simulate", simulate, cfg)


if __name__ == "__main__":
    cli(main)
