"""Simulate stage: ``python -m pipelines.simulate [overrides]``.

Writes ``trajectories.parquet`` (tidy by agent) and ``run.json`` (resolved config, status,
singularity time and agent, wall time, provenance) into ``out_dir``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from pipelines.common import CONF_DIR, guarded, overrides, plain
from stppc import stages


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
@guarded
def main(cfg: DictConfig) -> dict:
    rec = stages.simulate_stage(plain(cfg), cfg.out_dir, overrides=overrides())
    print(f"simulate: {rec['status']} -> {cfg.out_dir}")
    return rec


if __name__ == "__main__":
    main()
