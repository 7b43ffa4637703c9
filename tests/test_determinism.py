"""The same config gives byte-identical tables: twice in a row, and alone or inside a batch."""

import copy
import hashlib

import numpy as np

from stppc.config.scenario import build_problem, stack
from stppc.engine.simulate import run_rk4, trajectories_table
from stppc.stages import simulate as stages


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_config_twice_is_byte_identical(cfg, tmp_path):
    cfg["solver"]["t_end"] = 6.0
    a = stages.simulate_stage(cfg, tmp_path / "a")
    b = stages.simulate_stage(cfg, tmp_path / "b")
    assert a["config_hash"] == b["config_hash"]
    assert _digest(tmp_path / "a" / "trajectories.parquet") == _digest(
        tmp_path / "b" / "trajectories.parquet")


def test_run_alone_equals_run_inside_batch(cfg, tmp_path):
    cfg["solver"]["t_end"] = 6.0
    others = []
    for u_max in (15.0, 30.0):
        c = copy.deepcopy(cfg)
        c["saturation"]["u_max"] = u_max
        others.append(c)
    alone = run_rk4(build_problem(cfg), parallel=False)[0]
    batch = run_rk4(stack([build_problem(others[0]), build_problem(cfg),
                           build_problem(others[1])]), parallel=True)
    np.testing.assert_array_equal(alone.obs, batch[1].obs)
    ta, tb = trajectories_table(alone), trajectories_table(batch[1])
    assert ta.equals(tb)
