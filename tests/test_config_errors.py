"""Bad configuration through the real command line: a bad value in a config file, invalid
YAML in conf/, a ``+key`` typo, and the values the builder now refuses. Each stops with exit
status 2 and one line on stderr naming the file or key and the value, and writes nothing; with
``HYDRA_FULL_ERROR=1`` set by the user the traceback still shows.

Config-file errors are tested on a copy of conf/ (``-cp``, Hydra's ``--config-path``). The
command lines run in forked children of the test process (:func:`tests.stage_configs.run_cli`,
no interpreter start-up per case); the one with ``HYDRA_FULL_ERROR=1`` is a real process."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.stage_configs import run_cli

pytestmark = [pytest.mark.cli]

ROOT = Path(__file__).resolve().parent.parent


def _env(full_error=False):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["NUMBA_CACHE_DIR"] = str(ROOT / ".numba_cache")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    if full_error:
        env["HYDRA_FULL_ERROR"] = "1"
    return env


def _run(cwd: Path, *args, module="pipelines.simulate", full_error=False):
    if not full_error:
        return run_cli(module, *args, cwd=cwd, env=_env(), timeout=300)
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, capture_output=True,
                          text=True, env=_env(full_error), timeout=300, check=False)


def _one_line(p) -> str:
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("error: ") and "Traceback" not in p.stderr
    return lines[0]


@pytest.fixture
def conf_copy(tmp_path):
    """A working directory holding a copy of conf/ (and nothing else)."""
    shutil.copytree(ROOT / "conf", tmp_path / "conf")
    return tmp_path


def _edit(path: Path, old: str, new: str):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def _written(cwd: Path):
    return sorted(str(p.relative_to(cwd)) for p in cwd.rglob("*")
                  if not str(p.relative_to(cwd)).startswith("conf"))


# ----------------------------------------------------------------------------- config files
def test_bad_value_in_a_group_file_names_file_key_and_value(conf_copy):
    _edit(conf_copy / "conf/controller/stppc.yaml", "tau: 0.002", "tau: fast")
    line = _one_line(_run(conf_copy, "-cp", str(conf_copy / "conf")))
    assert "invalid config controller.tau='fast' in conf/controller/stppc.yaml" in line
    assert _written(conf_copy) == []


def test_unknown_key_in_a_group_file_names_file_key_and_value(conf_copy):
    (conf_copy / "conf/controller/stppc.yaml").open("a").write("gama: 3\n")
    line = _one_line(_run(conf_copy, "-cp", str(conf_copy / "conf"), module="pipelines.compare"))
    assert "invalid config controller.gama=3 in conf/controller/stppc.yaml" in line


def test_bad_value_in_the_primary_config_names_it(conf_copy):
    _edit(conf_copy / "conf/config.yaml", "force: false", "force: maybe")
    line = _one_line(_run(conf_copy, "-cp", str(conf_copy / "conf")))
    assert "invalid config force='maybe' in conf/config.yaml" in line


@pytest.mark.parametrize("old,new,where", [
    ("c: [52.0, 58.0]", "c: [52.0, 58.0", "line 5, column 6"),  # unclosed bracket
    ("tau: 0.002", "\ttau: 0.002", "line 12, column 1"),       # a tab
])
def test_invalid_yaml_is_one_line_with_file_and_line(conf_copy, old, new, where):
    _edit(conf_copy / "conf/controller/stppc.yaml", old, new)
    line = _one_line(_run(conf_copy, "-cp", str(conf_copy / "conf")))
    assert f"invalid YAML in conf/controller/stppc.yaml, {where}:" in line
    assert _written(conf_copy) == []


def test_invalid_yaml_keeps_the_traceback_with_hydra_full_error(conf_copy):
    _edit(conf_copy / "conf/controller/stppc.yaml", "tau: 0.002", "\ttau: 0.002")
    p = _run(conf_copy, "-cp", str(conf_copy / "conf"), full_error=True)
    assert p.returncode != 0 and "Traceback" in p.stderr and "ScannerError" in p.stderr


# ----------------------------------------------------------------------------- command line
@pytest.mark.parametrize("args,text", [
    (["controller.F_0=0.2"], "invalid config controller.F_0=0.2: F(t) = (F_0 - t/T_b)"),
    (["controller.T_a=4"], "invalid config controller.T_a=4.0: must be < controller.T_b=3.0"),
    (["topology.edges=[[2,1,1.0],[3,2,1.0],[3,2,1.0]]"],
     "invalid config topology.edges[2]=[3, 2, 1.0]: duplicate edge"),
    (["topology.edges=[[2.7,1,1.0],[3,2,1.0]]"],
     "invalid config topology.edges[0]=[2.7, 1, 1.0]: the receiver must be an integer"),
    (["topology=ring", "topology.n_agents=5", "topology.n_chords=20",
      "scenario.initial_states=spread"],
     "invalid config topology.n_chords=20: at most 15 chords fit on topology.kind=ring with 5 followers"),
    (["topology=ring", "topology.n_agents=5"],
     "expected 5 lists (one per follower) of 2 states, got 3 entries"),
])
def test_refused_values_at_the_command_line(tmp_path, args, text):
    line = _one_line(_run(tmp_path, *args))
    assert text in line, line
    assert _written(tmp_path) == []


@pytest.mark.parametrize("module,override,text", [
    ("pipelines.simulate", "+controller.gama=3",
     "invalid config controller.gama=3: unknown key controller.gama"),
    ("pipelines.compare", "+baseline.gama=3",
     "invalid config baseline.gama=3: unknown key baseline.gama"),
    ("pipelines.figures", "+dpix=300", "invalid config dpix=300: unknown key dpix"),
])
def test_plus_added_unknown_key_stops_the_stage(tmp_path, module, override, text):
    line = _one_line(_run(tmp_path, override, f"out_dir={tmp_path / 'never'}", module=module))
    assert text in line, line
    assert _written(tmp_path) == []
