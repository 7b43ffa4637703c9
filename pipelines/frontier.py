"""Frontier stage: ``python -m pipelines.frontier [overrides]``.

Where each controller design works as a function of how far the input limits exceed the
torque the leader demands: a scrambled Sobol design over the limit margins, the initial-error
scale, the disturbance amplitudes, F_inf and the robustness design's unknowns, every design of
the registry at every point (:func:`stppc.stages.frontier.frontier_stage`). Writes
``frontier_points.parquet``, ``frontier_curves.parquet``, ``frontier_margins.parquet`` and
``run.json`` (last) into ``out_dir``. ``frontier.runner=dask frontier.scheduler=tcp://host:8786``
runs the chunks on a Dask cluster; an interrupted study resumes from its finished chunks.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from pipelines.common import CONF_DIR, cli, guarded, register_configs, run_stage
from stppc.stages.frontier import frontier_stage

register_configs(["frontier_schema"])


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="frontier")
@guarded
def main(cfg: DictConfig) -> dict:
    return run_stage("frontier", frontier_stage, cfg)


if __name__ == "__main__":
    cli(main)
