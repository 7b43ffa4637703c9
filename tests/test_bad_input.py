"""Bad input at the command line, as a user meets it: every invalid configuration below stops
``python -m pipelines.simulate`` before it simulates, with a non-zero exit status, exactly one
line on stderr naming the key and the value, and nothing written (the process runs in an empty
working directory, which must still be empty afterwards: no run directory, no ``outputs/``).

The library-level checks behind these messages are tested one by one in test_scenario.py; this
table covers the whole path through Hydra, whose own errors (wrong types, unknown keys and
group options, malformed overrides) ``pipelines.common.cli`` turns into one line too.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.stage_configs import start_cli

pytestmark = [pytest.mark.cli]

ROOT = Path(__file__).resolve().parent.parent
X0 = "[[0.9,0.1],[0.8,0.1],[0.95,0.05]]"

#: (case, overrides, text the one error line must contain: key and value)
CASES = [
    # wrong types: rejected by the structured schema (Hydra) or by the builder
    ("type-float-from-text", ["solver.dt=abc"], "solver.dt=abc"),
    ("type-int-from-float", ["topology.n_agents=2.5"], "topology.n_agents=2.5"),
    ("type-list-from-scalar", ["controller.c=5"], "controller.c=5"),
    ("type-bool-from-text", ["controller.observer=maybe"], "controller.observer=maybe"),
    ("type-gain-entry-text", ["controller.gamma=[13,fast]"], "controller.gamma[1]='fast'"),
    # out-of-range gains
    ("gain-zero", ["controller.c=[0,58]"], "controller.c[0]=0"),
    ("gain-negative", ["controller.k_d=[-30,50]"], "controller.k_d[0]=-30"),
    ("baseline-gain-above-one", ["controller.g_pt=1.5"], "controller.g_pt=1.5"),
    # out-of-range limits and performance functions
    ("u_max-negative", ["saturation.u_max=-5"], "saturation.u_max=-5"),
    ("T_a-zero", ["controller.T_a=0"], "controller.T_a=0"),
    ("T_b-negative", ["controller.T_b=-1"], "controller.T_b=-1"),
    ("F_inf-zero", ["controller.F_inf=0"], "controller.F_inf=0"),
    ("F_0-below-F_inf", ["controller.F_0=0.01"], "controller.F_0=0.01"),
    # vector lengths inconsistent with N = 3 followers or order n = 2
    ("gains-length-n", ["controller.sigma=[13,24,5]"], "controller.sigma=[13, 24, 5]"),
    ("limits-length-N", ["saturation.u_max=[20,20]"], "saturation.u_max=[20, 20]"),
    ("initial-states-length-N", ["scenario.initial_states=[[0.9,0.1],[0.8,0.1]]"],
     "scenario.initial_states=[[0.9, 0.1], [0.8, 0.1]]"),
    ("gains-of-another-order", ["plant=chain3"], "controller.c=[52.0, 58.0]"),
    # graphs
    ("no-spanning-tree", ["topology.pins=[0,1,0]"],
     "'pins': [0, 1, 0]}: topology: no directed spanning tree"),
    ("self-loop", ["topology.edges=[[2,1,1.0],[3,3,1.0]]"],
     "topology.edges[1]=[3, 3, 1.0]: self-loop a_33"),
    ("negative-weight", ["topology.edges=[[2,1,-1.0],[3,2,1.0]]"],
     "topology.edges[0]=[2, 1, -1.0]: weight must be finite and > 0, got -1.0"),
    ("negative-pin", ["topology.pins=[1,0,-1]"], "topology.pins[2]=-1"),
    # non-finite initial states
    ("initial-state-nan", [f"scenario.initial_states={X0.replace('0.9', 'nan', 1)}"],
     "scenario.initial_states[0][0]=nan"),
    ("initial-state-inf", [f"scenario.initial_states={X0.replace('0.05', '-inf')}"],
     "scenario.initial_states[2][1]=-inf"),
    # step above the RK4 stability limit 2.785 tau beta of the DSC filter (dt = 1e-3)
    ("step-above-limit-tau", ["controller.tau=0.0003"], "solver.dt=0.001"),
    # horizon shorter than T_a = 0.56 s
    ("horizon-below-T_a", ["solver.t_end=0.5"], "solver.t_end=0.5"),
    # unknown group options and option values
    ("group-option-controller", ["controller=pid"], "controller=pid"),
    ("group-option-launcher", ["hydra/launcher=slurm"], "hydra/launcher=slurm"),
    ("option-ivp-method", ["solver=solve_ivp", "solver.method=Euler"], "solver.method='Euler'"),
    # malformed override syntax, unknown keys, unresolvable values
    ("syntax-unclosed-list", ["solver.dt=[1,2"], "solver.dt=[1,2"),
    ("syntax-no-equals", ["solver.dt"], "solver.dt"),
    ("syntax-no-key", ["=3"], "=3"),
    ("unknown-key", ["controller.nosuch=1"], "controller.nosuch=1"),
    ("unresolvable-interpolation", ["solver.dt=${oops}"], "solver.dt='${oops}'"),
]


def _env():
    """This environment without a full-error mode (the user's, or the one an entry point run
    in this process leaves behind with its mark)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("HYDRA_FULL_ERROR", "STPPC_CLI_FULL_ERROR")}
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _run(case_dir: Path, overrides):
    """``python -m pipelines.simulate overrides`` as a real process in ``case_dir``."""
    case_dir.mkdir(parents=True)
    return subprocess.run([sys.executable, "-m", "pipelines.simulate", *overrides],
                          cwd=case_dir, capture_output=True, text=True, env=_env(),
                          timeout=300, check=False)


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    """Every case through the command line in a forked child, two at a time (one per core)."""
    root = tmp_path_factory.mktemp("bad_input")
    out = {}
    for i in range(0, len(CASES), 2):
        started = []
        for case, ov, _ in CASES[i:i + 2]:
            (root / case).mkdir()
            started.append((case, start_cli("pipelines.simulate", *ov, cwd=root / case,
                                            env=_env())))
        out.update({case: (root / case, p.wait(300)) for case, p in started})
    return out


def test_table_has_at_least_25_cases_with_distinct_names():
    assert len(CASES) >= 25 and len({c for c, _, _ in CASES}) == len(CASES)


def _stops_with_one_line(case_dir, p, named):
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("error: ") and named in lines[0], lines[0]
    assert "Traceback" not in p.stderr and "simulate:" not in p.stdout
    assert not any(case_dir.iterdir()), sorted(map(str, case_dir.rglob("*")))


@pytest.mark.parametrize("case,overrides,named", CASES, ids=[c for c, _, _ in CASES])
def test_bad_input_stops_with_one_line_and_writes_nothing(outcomes, case, overrides, named):
    _stops_with_one_line(*outcomes[case], named)


#: Cases also run as real processes: an error of Hydra's parsing, one of the schema, one of
#: the problem builder (inside the task, the deepest of the three: make test runs it; the
#: other two, which fail earlier on the same start-up path, run in make test-slow).
END_TO_END = [pytest.param("syntax-unclosed-list", marks=pytest.mark.slow),
              pytest.param("type-float-from-text", marks=pytest.mark.slow), "no-spanning-tree"]


@pytest.mark.parametrize("case", END_TO_END)
def test_bad_input_in_a_real_process_stops_with_one_line(case, tmp_path):
    _, overrides, named = next(c for c in CASES if c[0] == case)
    _stops_with_one_line(tmp_path / "case", _run(tmp_path / "case", overrides), named)


def _forked(case_dir: Path, overrides, env=None):
    """``python -m pipelines.simulate overrides`` in ``case_dir``, forked (:func:`start_cli`)."""
    case_dir.mkdir(parents=True)
    return start_cli("pipelines.simulate", *overrides, cwd=case_dir,
                     env=_env() if env is None else env).wait(300)


def test_bad_input_with_an_explicit_out_dir_leaves_neither_it_nor_hydra_dirs(tmp_path):
    p = _forked(tmp_path / "case", ["out_dir=results/never", "saturation.u_min=1"])
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert not any((tmp_path / "case").iterdir())


def test_hydra_full_error_set_by_the_user_keeps_hydras_report(tmp_path):
    """Forked: the child's uncaught exception is reported as the interpreter does (traceback,
    exit status 1)."""
    p = _forked(tmp_path / "case", ["solver.dt=abc"], env={**_env(), "HYDRA_FULL_ERROR": "1"})
    assert p.returncode == 1 and "Traceback" in p.stderr and "ConfigCompositionException" in p.stderr
