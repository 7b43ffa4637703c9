import copy
import os
import threading
from pathlib import Path

import pytest

os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".numba_cache"))

CONF = str(Path(__file__).resolve().parent.parent / "conf")


def compose_plain(overrides=(), name="config"):
    """``conf/<name>.yaml`` with ``overrides`` as the plain dict a stage gets, ``out_dir``
    None, not validated (tests build bad problems from it):
    :func:`stppc.config.loader.load`, the library's one compose path."""
    from stppc.config import loader

    return loader.load(overrides, name, validate=False)


def pytest_configure(config):
    """The test processes run numba's parallel kernels on its own thread pool (workqueue),
    not on GNU OpenMP: a child forked from a process that has used OpenMP aborts when it uses
    it too, and :func:`tests.stage_configs.start_cli` forks children that simulate. The
    processes the tests start choose their threading layer as the users' do."""
    os.environ["NUMBA_THREADING_LAYER"] = "workqueue"
    try:
        import numba

        numba.get_num_threads()  # starts the pool: the layer is fixed from here on
    finally:
        del os.environ["NUMBA_THREADING_LAYER"]


#: The files that take longest (tens of seconds to minutes each, in ``make test`` or in
#: ``make test-slow``), longest first: they start first, so that with ``--dist loadfile`` the
#: short files fill the gaps at the end instead of one long file running alone on one worker
#: after the other has finished. The Makefile passes ``--no-loadscope-reorder``: else xdist
#: hands out the files with the most tests first, which put these, with few tests each, last
#: (626 s against 530 s for a warm run of the whole suite).
LONGEST_FIRST = ("test_store_faults.py", "test_readme.py", "test_reader_swap.py",
                 "test_interrupt.py", "test_launchers.py", "test_reliability.py",
                 "test_report.py", "test_designs.py", "test_config_key.py", "test_bad_input.py",
                 "test_store_cli.py", "test_tradeoff.py", "test_frontier.py", "test_api.py",
                 "test_ablation.py", "test_reproduce.py", "test_gate.py", "test_guards.py")


def pytest_collection_modifyitems(session, config, items):
    """In a test worker (pytest-xdist), put the files of :data:`LONGEST_FIRST` first (the
    order within a file is kept). A run in one process keeps the order of its command line:
    ``make mutants`` puts the tests of the mutated module first and stops at the first
    failure (``-x``), so the long files must not run before them."""
    if not hasattr(config, "workerinput"):
        return
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def paper_cfg():
    return compose_plain()


@pytest.fixture
def cfg(paper_cfg):
    return copy.deepcopy(paper_cfg)


# --------------------------------------------------------------------------- compile once

#: The compiled kernel variants the suite runs: (name, system order, how it runs: a key of
#: :func:`run_variant`, CPU seconds of its compile measured cold on one core, in one process
#: after the variants before it in a chain of :func:`compile_chains`). numba compiles on one
#: core, and each variant takes tens of seconds cold; compiled here, in one process per core,
#: before the test workers start, no worker waits on another's compile and no two workers
#: compile the same kernel.
KERNEL_VARIANTS = (
    ("rk4_chunk", 2, "parallel", 53),
    ("rk4_chunk_serial", 2, "serial", 27),
    ("rk4_chunk", 3, "parallel", 50),
    ("rk4_chunk_serial", 3, "serial", 23),
    ("rhs_flat", 2, "solve_ivp", 19),
    # the textbook RK4 the fused kernel is checked against (tests/test_engine_kernel.py)
    ("textbook_rk4", 2, "reference", 20),
)


def compile_chains(variants, n_proc: int) -> list[list]:
    """``variants`` (rows of :data:`KERNEL_VARIANTS`) in at most ``n_proc`` chains of about
    equal compile time (the longest first, each to the chain with the least so far), each
    chain cheapest first. One process compiles a chain in order: every variant calls the
    right-hand side ``closed_loop_rhs`` (the initial state, ``solve_ivp``), which the chain's
    first, cheap variant compiles and the rest then load from numba's cache. Six processes,
    one per variant, each compiled it again: 170 s cold on 2 cores, against 111-159 s in chains
    (measured on four fresh clones)."""
    chains = [[] for _ in range(max(1, min(n_proc, len(variants))))]
    for v in sorted(variants, key=lambda v: -v[3]):
        min(chains, key=lambda c: sum(w[3] for w in c)).append(v)
    return [sorted(c, key=lambda v: v[3]) for c in chains if c]


def run_variant(how: str, prob) -> None:
    """Run ``prob`` the way ``how`` (:data:`KERNEL_VARIANTS`) says, in this process: what
    compiles, or loads, that variant."""
    from stppc.engine.simulate import run_rk4, run_solve_ivp

    if how == "solve_ivp":
        run_solve_ivp(prob)
    elif how == "reference":
        from tests.test_engine_kernel import reference_run

        reference_run(prob)
    else:
        run_rk4(prob, parallel=how == "parallel", progress=False)


#: A precompile process: the variants ``how:order`` of ``sys.argv[2:]`` in that order, on the
#: configs of the JSON file ``sys.argv[1]`` (order -> config); prints ``ok <i>`` for each
#: compiled, ``failed <i> <last line of the error>`` for each that failed, and goes on.
_PRECOMPILE = """\
import json, sys, traceback
sys.path.insert(0, {root!r})  # the tests package
from stppc.config.scenario import build_problem
from tests.conftest import run_variant
with open(sys.argv[1]) as fh:
    cfgs = json.load(fh)
for k, what in enumerate(sys.argv[2:]):
    how, order = what.split(":")
    try:
        run_variant(how, build_problem(cfgs[order]))
        print("ok", k, flush=True)
    except Exception:
        print("failed", k, traceback.format_exc().strip().splitlines()[-1], flush=True)
"""


def variant_config(order: int) -> dict:
    """The short paper-scenario config (0.6 s) of system order ``order`` the variants of
    :data:`KERNEL_VARIANTS` are compiled and loaded with."""
    import json

    from stppc.analysis.gate_scenarios import CHAIN3  # gains and states for n = 3

    third = [f"{k}={json.dumps(v).replace(' ', '')}" for k, v in CHAIN3.items() if k != "plant"]
    return compose_plain({2: ["solver.t_end=0.6"],
                          3: ["plant=chain3", "solver.t_end=0.6", *third]}[order])


_LOADED: set = set()
_LOADING = threading.Lock()  # a thread that forks waits for the loading: no fork inside it


def load_kernels() -> None:
    """Load every variant of :data:`KERNEL_VARIANTS` into this process once (from numba's
    cache; a second or so each): the children this process forks inherit the loaded machine
    code, instead of each loading the variants it uses again."""
    with _LOADING:
        if os.getpid() in _LOADED:
            return
        from stppc.config.scenario import build_problem

        for _name, order, how, _cost in KERNEL_VARIANTS:
            if how != "reference":  # run in the test process only, never in a child
                run_variant(how, build_problem(variant_config(order)))
        _LOADED.add(os.getpid())


def _variant_cached(cache_dir: Path, name: str, order: int) -> bool:
    where = cache_dir / f"order{order}" if name.startswith("rk4") else cache_dir
    return any(where.glob(f"*/*.{name}-*.nbi"))


def precompile_kernels(tmp_dir: Path) -> list[str]:
    """Compile every kernel variant of :data:`KERNEL_VARIANTS` not yet in numba's cache, in
    one process per core (:func:`compile_chains`); returns the variants compiled (the errors
    of the others, if any, are left to the tests that use them)."""
    import json
    import subprocess
    import sys

    import numba

    import stppc  # noqa: F401  (points numba at the keyed cache directory)

    cache = Path(numba.config.CACHE_DIR or "")
    if not numba.config.CACHE_DIR:
        return []
    missing = [v for v in KERNEL_VARIANTS if not _variant_cached(cache, v[0], v[1])]
    if not missing:
        return []
    script = tmp_dir / "precompile.py"
    script.write_text(_PRECOMPILE.format(root=str(Path(__file__).resolve().parent.parent)))
    cfg_file = tmp_dir / "precompile-configs.json"
    cfg_file.write_text(json.dumps({str(n): variant_config(n) for n in {v[1] for v in missing}}))
    procs, done = [], []
    for chain in compile_chains(missing, os.cpu_count() or 1):
        procs.append((chain, subprocess.Popen(
            [sys.executable, str(script), str(cfg_file), *(f"{v[2]}:{v[1]}" for v in chain)],
            env={**os.environ, "STPPC_PROGRESS": "0"}, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, text=True)))
    for chain, p in procs:
        said = {}  # variant index -> "ok" or the error's last line
        for ln in p.communicate()[0].splitlines():
            verb, _, rest = ln.partition(" ")
            if verb in ("ok", "failed"):
                k, _, why = rest.partition(" ")
                said[int(k)] = "ok" if verb == "ok" else why
        for k, (name, order, *_) in enumerate(chain):
            if said.get(k) == "ok":
                done.append(f"{name}(n={order})")
            else:  # the tests that use it compile it (and show the error)
                print(f"\nprecompile of {name}(n={order}) failed (exit {p.returncode}): "
                      f"{said.get(k, 'the process ended before it')}")
    return done


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    """Before the workers start (xdist starts them in its own ``pytest_sessionstart``, which
    runs after this one): compile the kernels once. Skipped in a worker, when only collecting,
    and with ``STPPC_PRECOMPILE=0``."""
    config = session.config
    if hasattr(config, "workerinput") or config.option.collectonly \
            or os.environ.get("STPPC_PRECOMPILE") == "0":
        return
    import tempfile
    import time

    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="stppc-precompile-") as tmp:
        done = precompile_kernels(Path(tmp))
    if done:
        print(f"\ncompiled {', '.join(done)} in {time.monotonic() - t0:.0f} s")


# --------------------------------------------------------------------------- where the CPU goes

@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With ``STPPC_TEST_CPU=<file>``: append one line per test to the file, the CPU seconds
    it took in this process and in the children it waited for (forked stages, notebook
    kernels, sweep workers) and its wall time, to see what a faster suite must change
    (``--durations`` gives wall time only, which on two shared cores hides the children)."""
    path = os.environ.get("STPPC_TEST_CPU")
    if not path:
        yield
        return
    import resource
    import time

    def cpu():
        s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
            resource.RUSAGE_CHILDREN)
        return s.ru_utime + s.ru_stime, c.ru_utime + c.ru_stime

    (s0, c0), t0 = cpu(), time.perf_counter()
    yield
    (s1, c1), t1 = cpu(), time.perf_counter()
    with open(path, "a") as fh:
        fh.write(f"{item.nodeid}\t{s1 - s0:.3f}\t{c1 - c0:.3f}\t{t1 - t0:.3f}\n")
