"""Tolerance gate: ``python -m pipelines.check [overrides]``.

Recomputes the comparison (STPPC, baseline, the variants of the claim ledger) and compares its
statuses, verdicts and the gated metrics with ``gate.golden`` (:mod:`stppc.analysis.gate`). Within
tolerance: one line, exit 0. Drift: the table ``metric, golden, now, tolerance, delta`` of the
quantities that moved, exit 1. Overrides (``make check ARGS=...``) change the scenario that is
recomputed; the golden file stays the paper scenario's, so a changed scenario shows as drift.

``gate.mode=golden`` (``make golden``) rewrites the golden file, and refuses (one line, exit 2,
nothing written) when the source tree has uncommitted changes (:func:`dirty_sources`) or when
overrides other than ``gate.*`` are given: a golden file records the paper scenario of a commit.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from pipelines.common import CONF_DIR, ROOT, cli, guarded, overrides, plain, register_configs
from stppc.analysis import comparison, gate, gate_scenarios
from stppc.engine.simulate import precompile_orders
from stppc.errors import ConfigError
from stppc.store import io, tracking

register_configs(["compare_schema"])
EXIT_DRIFT = 1
EXIT_REFUSED = 2
#: Golden file of :mod:`stppc.analysis.gate_scenarios`, in the directory of ``gate.golden``.
SCENARIO_GOLDEN = "scenario_metrics.json"
#: The source paths whose git status decides whether the tree is clean: those of
#: :func:`stppc.store.tracking.code_version` (which records the dirty flag in every golden file).
SOURCE_PATHS = ("stppc", "pipelines", "conf", "pyproject.toml")


def dirty_sources(root=ROOT) -> list[str] | None:
    """The changed or untracked files under :data:`SOURCE_PATHS` (``git status
    --porcelain``), or None when git cannot tell (not a repository, no git)."""
    try:
        st = subprocess.run(["git", "status", "--porcelain", "--", *SOURCE_PATHS], cwd=root,
                            capture_output=True, text=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if st.returncode != 0:
        return None
    return [ln[3:] for ln in st.stdout.splitlines() if ln.strip()]


def source_state() -> tuple:
    """The commit, the changed files (:func:`dirty_sources`) and the code fingerprint: equal
    before and after ``make golden`` computes, or the file would not match its commit."""
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True, check=False).stdout.strip()
    return head, tuple(dirty_sources() or ()), tracking.code_fingerprint()


def golden_refusal(given_overrides) -> str | None:
    """Why ``make golden`` must not write the golden file now, as one line (None: it may).

    A golden file holds the paper scenario of a commit: no overrides but ``gate.*`` (where
    to write), and a clean source tree (untracked files count: they change what runs)."""
    scenario = [o for o in given_overrides if not o.lstrip("+~").startswith("gate.")]
    if scenario:
        return (f"golden: refusing overrides {' '.join(scenario)}: the golden file holds the "
                "paper scenario (make check ARGS=... compares a changed scenario with it)")
    dirty = dirty_sources()
    if dirty is None:
        return "golden: refusing: git cannot tell whether the source tree is clean"
    if dirty:
        shown = ", ".join(dirty[:4]) + (f" and {len(dirty) - 4} more" if len(dirty) > 4 else "")
        return (f"golden: refusing to write from a dirty tree ({shown}): commit the changes "
                "first, a golden file must come from a commit")
    return None


def golden_path(value: str) -> Path:
    p = Path(value)
    return p if p.is_absolute() else ROOT / p


def scenario_golden_path(paper_path: Path) -> Path:
    """The scenario golden file (:mod:`stppc.analysis.gate_scenarios`): beside the paper one."""
    return paper_path.with_name(SCENARIO_GOLDEN)


def check_scenarios(args: dict, paper_path: Path) -> bool:
    """Compare the short scenarios with their golden file; print one line (and the drift
    table). True when within tolerance."""
    path = scenario_golden_path(paper_path)
    if not path.is_file():
        raise ConfigError("gate.golden", str(path), "no scenario golden file beside it (make "
                          "golden writes it)")
    table = gate_scenarios.check(args, path)
    failing = table[~table["ok"]]
    if failing.empty:
        print(f"check: {len(table)} scenario quantities within tolerance of {path}")
        return True
    print(f"check: DRIFT in {len(failing)} of {len(table)} scenario quantities against {path}")
    print(gate.format_drift(table))
    return False


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="check")
@guarded
def main(cfg: DictConfig) -> None:
    args = plain(cfg)
    path = golden_path(cfg.gate.golden)
    if cfg.gate.mode == "golden":
        if why := golden_refusal(overrides()):
            print(f"error: {why}", file=sys.stderr)
            sys.exit(EXIT_REFUSED)
        before = source_state()
        gold = gate.make_golden(args)
        spath = scenario_golden_path(path)
        sgold = gate_scenarios.make_golden(args)
        if source_state() != before:  # an edit or a commit while it computed (minutes)
            print("error: golden: the sources changed while the golden metrics were computed; "
                  "nothing written, run make golden again", file=sys.stderr)
            sys.exit(EXIT_REFUSED)
        io.write_json(gold, path)
        print(f"golden: {len(gold['metrics'])} metrics gated, {len(gold['excluded'])} excluded, "
              f"statuses {gold['statuses']} -> {path}")
        io.write_json(sgold, spath)
        print(f"golden: {len(sgold['metrics'])} scenario metrics gated, "
              f"{len(sgold['excluded'])} excluded -> {spath}")
        return
    if cfg.gate.mode != "check":
        raise ConfigError("gate.mode", cfg.gate.mode, "choose check or golden")
    if not path.is_file():
        raise ConfigError("gate.golden", str(path), "no golden file (make golden writes it)")
    golden = gate.read_golden(path)
    if golden["config_hash"] != gate.scenario_hash(args):
        print(f"check: the config differs from the golden's (overrides: {overrides()})")
    # the scenarios' other orders (chain3) compile in a second process meanwhile
    warm = precompile_orders([r.cfg for r in gate_scenarios.runs(args)],
                             skip=(int(args["plant"].get("order", 2)),))
    table = gate.drift(golden, comparison.compute(args))
    failing = table[~table["ok"]]
    if failing.empty:
        print(f"check: {len(table)} quantities within tolerance of {path}")
    else:
        print(f"check: DRIFT in {len(failing)} of {len(table)} quantities against {path}")
        print(gate.format_drift(table))
    # the paper table first: its count and header are what make check documents
    warm.wait()
    scenarios_ok = check_scenarios(args, path)
    if not failing.empty or not scenarios_ok:
        sys.exit(EXIT_DRIFT)


if __name__ == "__main__":
    cli(main)
