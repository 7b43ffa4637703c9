"""The mutation harness's own logic (tools/mutants.py), without running a mutant."""

import functools
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.unit]

ROOT = Path(__file__).resolve().parent.parent


@functools.cache
def _harness():
    spec = importlib.util.spec_from_file_location("mutants", ROOT / "tools" / "mutants.py")
    mod = sys.modules.setdefault("mutants", importlib.util.module_from_spec(spec))
    spec.loader.exec_module(mod)  # registered first: its dataclasses look their module up
    return mod


def test_first_tests_are_the_files_named_after_the_mutated_module():
    h = _harness()
    assert h.first_tests("stppc/model/controller.py") == ["tests/test_controller.py"]
    assert h.first_tests("stppc/engine/kernel.py") == ["tests/test_engine_kernel.py",
                                                        "tests/test_engine.py"]
    assert h.first_tests("stppc/designs/lcppc.py") == ["tests/test_designs.py"]
    assert h.first_tests("stppc/analysis/claims.py") == ["tests/test_claims.py",
                                                          "tests/test_claims_thresholds.py"]
    assert h.first_tests("stppc/nowhere/unknown.py") == []


def test_every_mutated_module_has_its_own_tests_to_run_first():
    h = _harness()
    bare = sorted({m.file for m in h.MUTANTS if not h.first_tests(m.file)})
    assert not bare, f"no tests/test_<module>.py for {bare}"


def test_the_tests_run_in_the_order_given():
    """pytest collects the files in the order of :func:`tests_in_order` (the mutated module's
    tests first), every test file once."""
    h = _harness()
    order = h.tests_in_order("stppc/model/controller.py")
    assert order[0] == "tests/test_controller.py" and len(order) == len(set(order))
    assert set(order) == {f"tests/{p.name}" for p in (ROOT / "tests").glob("test_*.py")}
    # three light files, not in the order of their names (which a directory would give)
    picked = ["tests/test_mutants.py", "tests/test_layers.py", "tests/test_makefile.py"]
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                          "-p", "no:cacheprovider", *picked], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    files = list(dict.fromkeys(ln.split("::")[0] for ln in out.splitlines() if "::" in ln))
    assert files == picked
