"""Tolerance gate: ``python -m pipelines.check [overrides]``.

Recomputes the comparison (STPPC, baseline, the variants of the claim ledger) and compares its
statuses, verdicts and the gated metrics with ``gate.golden`` (:mod:`stppc.gate`). Within
tolerance: one line, exit 0. Drift: the table ``metric, golden, now, tolerance, delta`` of the
quantities that moved, exit 1. ``gate.mode=golden`` (``make golden``) rewrites the golden file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from pipelines.common import CONF_DIR, ROOT, cli, guarded, overrides, plain
from stppc import comparison, gate
from stppc.errors import ConfigError

ConfigStore.instance().store(name="compare_schema", node=comparison.CompareConfig)
EXIT_DRIFT = 1


def golden_path(value: str) -> Path:
    p = Path(value)
    return p if p.is_absolute() else ROOT / p


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="check")
@guarded
def main(cfg: DictConfig) -> None:
    args = plain(cfg)
    path = golden_path(cfg.gate.golden)
    if cfg.gate.mode == "golden":
        gold = gate.write_golden(args, path)
        print(f"golden: {len(gold['metrics'])} metrics gated, {len(gold['excluded'])} excluded, "
              f"statuses {gold['statuses']} -> {path}")
        return
    if cfg.gate.mode != "check":
        raise ConfigError("gate.mode", cfg.gate.mode, "choose check or golden")
    if not path.is_file():
        raise ConfigError("gate.golden", str(path), "no golden file (make golden writes it)")
    golden = gate.read_golden(path)
    if golden["config_hash"] != gate.scenario_hash(args):
        print(f"check: the config differs from the golden's (overrides: {overrides()})")
    table = gate.drift(golden, comparison.compute(args))
    failing = table[~table["ok"]]
    if failing.empty:
        print(f"check: {len(table)} quantities within tolerance of {path}")
        return
    print(f"check: DRIFT in {len(failing)} of {len(table)} quantities against {path}")
    print(gate.format_drift(table))
    sys.exit(EXIT_DRIFT)


if __name__ == "__main__":
    cli(main)
