"""``make`` with no target is the help, and the help names every target a user can run."""

import re
import subprocess
from pathlib import Path

import pytest

pytestmark = [pytest.mark.cli]

ROOT = Path(__file__).resolve().parent.parent


def _phony() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return set(re.search(r"^\.PHONY:(.*)$", text, re.MULTILINE)[1].split()) - {"help"}


def _make(*args) -> str:
    p = subprocess.run(["make", "-s", "-C", str(ROOT), *args], capture_output=True, text=True,
                       check=True, timeout=60)
    return p.stdout


def test_make_without_a_target_lists_every_target():
    out = _make()
    assert out == _make("help")
    listed = set(re.findall(r"^make ([a-z-]+)\s+- \S", out, re.MULTILINE))
    assert listed == _phony(), (sorted(_phony() - listed), sorted(listed - _phony()))
    # every target the Makefile defines is phony (so the list above is all of them)
    text = (ROOT / "Makefile").read_text()
    rules = set(re.findall(r"^([a-z][a-z-]*):", text, re.MULTILINE))
    assert rules - {"help"} == _phony(), rules ^ (_phony() | {"help"})
