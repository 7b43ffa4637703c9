"""Every module of the library says what it is (a docstring and ``__all__``), and every public
function and class it exports has a docstring (after python-control's docstrings_test)."""

import ast
from pathlib import Path

import pytest

pytestmark = [pytest.mark.unit]

ROOT = Path(__file__).resolve().parent.parent
MODULES = sorted(p for p in (ROOT / "stppc").rglob("*.py") if "build" not in p.parts)


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _all(tree: ast.Module) -> list[str] | None:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__"
                                                for t in node.targets):
            return [e.value for e in node.value.elts]
    return None


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(ROOT)) for p in MODULES])
def test_module_has_a_docstring_and_all(path):
    tree = _tree(path)
    doc = ast.get_docstring(tree)
    assert doc and doc.strip().splitlines()[0], f"{path}: no docstring"
    names = _all(tree)
    assert names is not None, f"{path}: no __all__"
    if path.name != "__init__.py":  # a package lists its modules
        defined = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
        defined |= {t.id for n in tree.body if isinstance(n, (ast.Assign, ast.AnnAssign))
                    for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
                    for t in (t.elts if isinstance(t, ast.Tuple) else [t])
                    if isinstance(t, ast.Name)}
        assert set(names) <= defined, f"{path}: __all__ names {set(names) - defined}"


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(ROOT)) for p in MODULES])
def test_public_functions_and_classes_have_docstrings(path):
    tree = _tree(path)
    missing = [n.name for n in tree.body
               if isinstance(n, (ast.FunctionDef, ast.ClassDef)) and not n.name.startswith("_")
               and not ast.get_docstring(n)]
    assert not missing, f"{path}: no docstring: {', '.join(missing)}"
