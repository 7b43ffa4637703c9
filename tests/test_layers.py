"""The import contracts of pyproject.toml ([tool.importlinter]) hold, and breaking a layer
(a model module importing the store) makes `lint-imports` fail."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.cli

ROOT = Path(__file__).resolve().parent.parent
LINT = shutil.which("lint-imports", path=os.pathsep.join(
    [str(Path(sys.executable).parent), os.environ.get("PATH", "")]))


def _lint(tree: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([LINT, "--no-cache"], cwd=tree, env=env, capture_output=True,
                          text=True, timeout=300, check=False)


def _copy(tmp_path: Path) -> Path:
    tree = tmp_path / "tree"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for d in ("stppc", "pipelines"):
        shutil.copytree(ROOT / d, tree / d, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    return tree


@pytest.mark.skipif(LINT is None, reason="import-linter not installed")
def test_contracts_hold_and_a_broken_layer_fails(tmp_path):
    tree = _copy(tmp_path)
    ok = _lint(tree)
    assert ok.returncode == 0, ok.stdout[-3000:] + ok.stderr[-2000:]
    plant = tree / "stppc" / "model" / "plant.py"
    plant.write_text(plant.read_text() + "\nfrom ..store import io  # noqa: E402,F401\n")
    bad = _lint(tree)
    assert bad.returncode != 0, bad.stdout[-3000:]
    assert "stppc.model.plant -> stppc.store.io" in bad.stdout, bad.stdout[-3000:]
