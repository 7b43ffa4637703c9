"""Imports inside functions: only where they defer a heavy import (or break a cycle), each with
its reason in a comment on the import or directly above its group of imports."""

import ast
from pathlib import Path

import pytest

pytestmark = [pytest.mark.unit]

ROOT = Path(__file__).resolve().parent.parent


def local_imports_without_reason(path: Path, root: Path = ROOT) -> list[str]:
    """``file:line`` of every import inside a function of ``path`` with no reason comment (on
    its lines, or on the line above it or above the run of imports it belongs to)."""
    lines = path.read_text().splitlines()
    out = []
    for fn in ast.walk(ast.parse("\n".join(lines))):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            if any("#" in ln for ln in lines[node.lineno - 1:node.end_lineno]):
                continue
            k = node.lineno - 2  # walk up over the imports of the same run
            said = False
            while k >= 0 and lines[k].strip().startswith(("import ", "from ")):
                said = said or "#" in lines[k]
                k -= 1
            if said or (k >= 0 and lines[k].strip().startswith("#")):
                continue
            out.append(f"{path.relative_to(root)}:{node.lineno}")
    return out


def test_every_import_inside_a_function_says_why():
    missing = [m for pkg in ("stppc", "pipelines") for p in sorted((ROOT / pkg).rglob("*.py"))
               for m in local_imports_without_reason(p)]
    assert not missing, "imports inside functions without a reason: " + ", ".join(missing)


def test_the_check_finds_an_import_without_a_reason(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    import json\n\n\ndef g():\n    # deferred: heavy\n"
                 "    import json\n    import os\n")
    assert local_imports_without_reason(f, tmp_path) == ["m.py:2"]
