"""Tradeoff stage: ``python -m pipelines.tradeoff [overrides]``.

STPPC's own trade-off: the auxiliary system's relaxation rates b_l, b_u of eq. (9) (tied over
the orders j) on a grid, each tuning run at the robustness stage's design points and the paper
scenario, against completion, RMS tracking error after T_b and bound half-width, with the Pareto
front (:func:`stppc.stages.tradeoff.tradeoff_stage`). Writes ``tradeoff_runs.parquet``,
``tradeoff.parquet`` and ``run.json`` (last) into ``out_dir``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from pipelines.common import CONF_DIR, cli, guarded, register_configs, run_stage
from stppc.stages.tradeoff import tradeoff_stage

register_configs(["tradeoff_schema"])


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="tradeoff")
@guarded
def main(cfg: DictConfig) -> dict:
    return run_stage("tradeoff", tradeoff_stage, cfg)


if __name__ == "__main__":
    cli(main)
