"""The run store's cases as users meet them on the command line: a failure or oversized
request into a folder holding a good run, bad output paths, the results path of
``make reproduce`` being a file, and no stray Hydra folder when ``out_dir`` is given. Each
ends with one line, a non-zero exit and the good run untouched. The command lines run in
forked children of the test process (:func:`tests.stage_configs.run_cli`); the good run, the
explicit ``out_dir`` and the full traceback are real processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from stppc.store import commit as store
from stppc.store import io
from tests.stage_configs import run_cli

pytestmark = [pytest.mark.cli, pytest.mark.faults]

ROOT = Path(__file__).resolve().parent.parent
SHORT = ["solver.t_end=1", "solver.sample_dt=0.01"]


def _run(args, cwd=ROOT, real=False, **env):
    """``python -m args`` in ``cwd``: a forked child, or a ``real`` process."""
    e = {k: v for k, v in os.environ.items()
         if k not in ("HYDRA_FULL_ERROR", "STPPC_FAULT", "CI")}
    e.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    e["PYTHONPATH"] = str(ROOT)
    e.update(env)
    if not real:
        return run_cli(*args, cwd=cwd, env=e, timeout=300)
    return subprocess.run([sys.executable, "-m", *args], cwd=cwd, capture_output=True,
                          text=True, env=e, timeout=300, check=False)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    out = tmp_path_factory.mktemp("good") / "run"
    p = _run(["pipelines.simulate", *SHORT, f"out_dir={out}"], real=True)
    assert p.returncode == 0, p.stderr
    return out, {q.name: q.read_bytes() for q in out.iterdir()}


def _one_line(p):
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    return lines[0]


@pytest.mark.parametrize("override, key", [
    ("solver.t_end=1e9", "solver.t_end"),
    ("solver.dt=1e-9", "solver.dt"),
    ("topology.n_agents=100000", "topology.n_agents"),
])
def test_oversized_request_into_a_good_run_is_refused_before_compute(good, override, key):
    out, before = good
    p = _run(["pipelines.simulate", "topology=ring", "scenario.initial_states=spread",
              override, f"out_dir={out}"])  # the paper horizon, 20 s
    assert p.returncode == 2
    line = _one_line(p)
    assert f"invalid config {key}=" in line and "force_size=true" in line
    assert {q.name: q.read_bytes() for q in out.iterdir()} == before


def test_unexpected_failure_into_a_good_run_keeps_it_and_exits_with_one_line(good):
    out, before = good
    p = _run(["pipelines.simulate", *SHORT, "saturation.u_max=25", f"out_dir={out}"],
             STPPC_FAULT="enospc@1")
    assert p.returncode == 1
    line = _one_line(p)
    assert "No space left on device" in line and f"the last good run in {out} is kept" in line
    assert {q.name: q.read_bytes() for q in out.iterdir()} == before
    rec = io.read_json(store.attempts(out)[-1])
    assert rec["status"] == "failed" and rec["config"]["saturation"]["u_max"] == 25.0


def test_full_traceback_on_request(good):
    out, _ = good
    p = _run(["pipelines.simulate", *SHORT, "saturation.u_max=26", f"out_dir={out}"],
             real=True, STPPC_FAULT="enospc@1", HYDRA_FULL_ERROR="1")
    assert p.returncode != 0 and "Traceback" in p.stderr


@pytest.mark.parametrize("value, why", [
    ("null", "must name a directory"), ("''", "must name a directory"),
    ("FILE", "is a file"), ("FILE/sub", "lies under the file"),
    ("FOREIGN", "not a stppc run"), (".", "not a stppc run"),
])
def test_bad_output_location_is_one_line_naming_out_dir(tmp_path, value, why):
    f = tmp_path / "f.txt"
    f.write_text("x")
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "data.csv").write_text("1,2")
    value = value.replace("FILE", str(f)).replace("FOREIGN", str(foreign))
    p = _run(["pipelines.simulate", *SHORT, f"out_dir={value}"], cwd=tmp_path)
    assert p.returncode == 2, p.stdout + p.stderr
    line = _one_line(p)
    assert line.startswith("error: invalid config out_dir=") and why in line
    assert sorted(q.name for q in tmp_path.iterdir()) == ["f.txt", "mine"]  # nothing written
    assert f.read_text() == "x" and [q.name for q in foreign.iterdir()] == ["data.csv"]


def test_explicit_out_dir_leaves_no_empty_hydra_folder(tmp_path):
    p = _run(["pipelines.simulate", *SHORT, f"out_dir={tmp_path / 'run'}"], cwd=tmp_path,
             real=True)
    assert p.returncode == 0, p.stderr
    assert not (tmp_path / "outputs").exists()
    assert store.verify(tmp_path / "run") == []


def test_default_out_dir_is_hydras_folder(tmp_path):
    p = _run(["pipelines.simulate", *SHORT], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    (run,) = [d for d in (tmp_path / "outputs" / "simulate").iterdir()
              if not d.name.startswith(".")]  # beside it, its hidden sidecar
    assert store.verify(run) == []


@pytest.mark.parametrize("flag", ["--results", "--build"])
def test_reproduce_with_a_file_for_its_output_stops_before_any_stage(tmp_path, flag):
    f = tmp_path / "out"
    f.write_text("not a directory")
    p = _run(["pipelines.reproduce", flag, str(f)], cwd=tmp_path)
    assert p.returncode == 2
    assert _one_line(p) == f"error: {flag} {f}: is a file"
    assert "[1/" not in p.stdout and sorted(q.name for q in tmp_path.iterdir()) == ["out"]
