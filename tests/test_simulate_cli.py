"""The simulate stage as a user runs it: output files, run record, and bad input at the CLI
(the bad input in forked children of the test process, :func:`tests.stage_configs.run_cli`;
the runs that write as real processes)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from tests.stage_configs import run_cli

pytestmark = [pytest.mark.cli]

ROOT = Path(__file__).resolve().parent.parent


def _run(args, tmp_path):
    env = dict(os.environ)
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    return subprocess.run([sys.executable, "-m", "pipelines.simulate", *args], cwd=ROOT,
                          capture_output=True, text=True, env=env, timeout=600, check=False)


def test_simulate_writes_trajectories_and_record(tmp_path):
    out = tmp_path / "run"
    p = _run([f"out_dir={out}", "solver.t_end=8"], tmp_path)
    assert p.returncode == 0, p.stderr
    df = pd.read_parquet(out / "trajectories.parquet")
    need = ["t", "agent", "y", "y_leader", "zeta", "eta", "lower", "upper", "v", "u",
            "saturated", "x_1", "x_2", "d_hat_1", "d_hat_2", "d_true_1", "d_true_2", "L_1",
            "L_2", "U_1", "U_2", "theta_1", "theta_2"]
    assert set(need) <= set(df.columns)
    assert sorted(df.agent.unique()) == [1, 2, 3]
    rec = json.loads((out / "run.json").read_text())
    assert rec["status"] == "ok"
    assert rec["config"]["controller"]["c"] == [52.0, 58.0]
    assert rec["wall_time_s"] > 0 and len(rec["config_hash"]) == 64


def test_simulate_aux_off_is_singular(tmp_path):
    out = tmp_path / "run"
    p = _run([f"out_dir={out}", "aux=off", "solver.t_end=10"], tmp_path)
    assert p.returncode == 0, p.stderr
    rec = json.loads((out / "run.json").read_text())
    assert rec["status"] == "singular"
    assert 0.56 < rec["singularity_time"] < 10.0
    assert rec["singularity_agent"] in (1, 2, 3)
    df = pd.read_parquet(out / "trajectories.parquet")
    assert df.t.max() <= rec["singularity_time"]


@pytest.mark.parametrize("override,named", [
    ("controller.c=[52,-1]", "controller.c[1]=-1"),
    ("saturation.u_min=1", "saturation.u_min=1"),
    ("solver.dt=0.01", "solver.dt=0.01"),
    ("controller.name=pid", "controller.name='pid'"),
    ("topology.pins=[0,0,0]", "topology"),
])
def test_bad_input_exits_nonzero_and_writes_nothing(tmp_path, override, named):
    out = tmp_path / "never"
    p = run_cli("pipelines.simulate", f"out_dir={out}", override, timeout=600)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and named in lines[0], p.stderr
    assert not out.exists()
