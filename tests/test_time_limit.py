"""The suite's time limit (pytest-timeout, configured in pyproject.toml): a test that runs past
its ``timeout`` mark fails naming the limit instead of hanging the suite, and the tests after
it still run; a test without a mark gets the suite's default."""

import subprocess
import sys
import tomllib

import pytest

from tests.stage_configs import ROOT

pytestmark = [pytest.mark.cli]


def _pytest(tmp_path, body: str) -> subprocess.CompletedProcess:
    (tmp_path / "test_hang.py").write_text(body)
    # the project's own pytest settings (timeout, method), applied to a scratch test file
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-c", str(ROOT / "pyproject.toml"), "--rootdir", str(tmp_path),
                           str(tmp_path / "test_hang.py")],
                          cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.timeout(120)
def test_a_test_over_its_timeout_fails_instead_of_hanging(tmp_path):
    p = _pytest(tmp_path, "import time\nimport pytest\n\n"
                "@pytest.mark.timeout(1)\ndef test_hangs():\n    while True:\n"
                "        time.sleep(0.05)\n\ndef test_quick():\n    assert True\n")
    assert p.returncode == 1, p.stdout + p.stderr
    assert "Timeout (>1.0s)" in p.stdout
    assert "1 failed, 1 passed" in p.stdout


def test_every_test_has_a_default_limit():
    ini = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert 0 < float(ini["timeout"]) <= 900
    assert ini["timeout_method"] == "signal"  # the failing test ends, the suite goes on
