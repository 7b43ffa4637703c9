"""Bad input to the builder: each case stops before simulating with one message naming the key
and the value (item 7 of the simulator issue)."""

import math

import pytest

from stppc.config.scenario import build_problem
from stppc.errors import ConfigError

pytestmark = [pytest.mark.unit]


def _set(cfg, dotted, value):
    node = cfg
    *path, last = dotted.split(".")
    for k in path:
        node = node[k]
    node[last] = value


BAD = [
    ("controller.c", [52.0, -1.0], "controller.c[1]"),
    ("controller.c", [0.0, 58.0], "controller.c[0]"),
    ("controller.gamma", [13.0, 0.0], "controller.gamma[1]"),
    ("controller.k_d", [-30.0, 50.0], "controller.k_d[0]"),
    ("controller.tau", 0.0, "controller.tau"),
    ("saturation.u_min", 0.0, "saturation.u_min"),
    ("saturation.u_min", 3.0, "saturation.u_min"),
    ("saturation.u_max", 0.0, "saturation.u_max"),
    ("saturation.u_max", -5.0, "saturation.u_max"),
    ("controller.T_a", 0.0, "controller.T_a"),
    ("controller.T_a", -0.5, "controller.T_a"),
    ("controller.T_b", 0.0, "controller.T_b"),
    ("controller.F_inf", 0.0, "controller.F_inf"),
    ("controller.F_inf", -0.05, "controller.F_inf"),
    ("controller.F_0", 0.05, "controller.F_0"),
    ("controller.F_0", 0.01, "controller.F_0"),
    ("solver.dt", 0.01, "solver.dt"),
    ("topology.pins", [0.0, 1.0, 0.0], "no directed spanning tree"),
    ("topology.edges", [[2, 1, 1.0], [3, 3, 1.0]], "topology"),
    ("topology.pins", [1.0, 0.0], "topology.pins"),
    ("controller.c", [52.0, 58.0, 60.0], "controller.c"),
    ("controller.sigma", [[13.0, 24.0]] * 2, "controller.sigma"),
    ("scenario.initial_states", [[0.9, 0.1], [0.8, 0.1]], "scenario.initial_states"),
    ("scenario.initial_states", [[0.9, 0.1], [0.8], [0.95, 0.05]], "scenario.initial_states"),
    ("scenario.initial_states", [[math.nan, 0.1], [0.8, 0.1], [0.95, 0.05]],
     "scenario.initial_states[0][0]"),
    ("scenario.initial_states", [[0.9, math.inf], [0.8, 0.1], [0.95, 0.05]],
     "scenario.initial_states[0][1]"),
    ("controller.name", "pid", "controller.name"),
    ("solver.name", "euler", "solver.name"),
]


@pytest.mark.parametrize("key,value,named", BAD, ids=[f"{k}={v}" for k, v, _ in BAD])
def test_bad_input_names_key_and_value(cfg, key, value, named):
    _set(cfg, key, value)
    with pytest.raises(ConfigError) as info:
        build_problem(cfg)
    msg = str(info.value)
    assert named in msg
    assert "\n" not in msg
    shown = info.value.value
    assert repr(shown) in msg


def test_good_config_builds(cfg):
    p = build_problem(cfg)
    assert (p.batch, p.n_agents, p.order) == (1, 3, 2)


def test_solve_ivp_max_step_is_checked(cfg):
    cfg["solver"].update(name="solve_ivp", max_step=-1.0)
    with pytest.raises(ConfigError, match=r"solver\.max_step=-1\.0"):
        build_problem(cfg)


def test_config_error_survives_pickling():
    import pickle

    e = pickle.loads(pickle.dumps(ConfigError("controller.c", [1, -1], "must be > 0")))
    assert (e.key, e.value, e.reason) == ("controller.c", [1, -1], "must be > 0")
    assert str(e) == "invalid config controller.c=[1, -1]: must be > 0"
