"""The suite's time limit (tests/conftest.py): a test that runs past its ``time_limit`` mark
fails with a TimeoutError naming the limit instead of hanging the suite."""

import subprocess
import sys

from tests.stage_configs import ROOT


def test_a_test_over_its_time_limit_fails_instead_of_hanging(tmp_path):
    (tmp_path / "test_hang.py").write_text(
        "import time\nimport pytest\n\n"
        "@pytest.mark.time_limit(1)\ndef test_hangs():\n    while True:\n        time.sleep(0.05)\n\n"
        "def test_quick():\n    assert True\n")
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "tests.conftest",
                        "-p", "no:cacheprovider", "--rootdir", str(tmp_path),
                        str(tmp_path / "test_hang.py")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "exceeded its 1 s time limit" in p.stdout
    assert "1 failed, 1 passed" in p.stdout
