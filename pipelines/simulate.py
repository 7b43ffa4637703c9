"""Simulate stage: ``python -m pipelines.simulate [overrides]``.

Writes ``trajectories.parquet`` (tidy by agent) and ``run.json`` (resolved config, status,
singularity time and agent, wall time, provenance, headline metrics) into ``out_dir``. A
finished run with the same config hash and code is reused (``force=true`` recomputes); in a
multirun, rerunning with the same ``hydra.sweep.dir`` computes only the missing jobs.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from pipelines.common import CONF_DIR, cli, guarded, run_stage


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
@guarded
def main(cfg: DictConfig) -> dict:
    from stppc import stages  # lazily: bad input at the CLI is reported without loading numba

    return run_stage("simulate", stages.simulate_stage, cfg)


if __name__ == "__main__":
    cli(main)
