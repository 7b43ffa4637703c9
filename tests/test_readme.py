"""README.md runs as written: every command of its fenced shell blocks, in order, in a scratch
checkout, each checked against what the README says it does (so the docs cannot drift).

The scratch checkout is a temporary directory with links to ``.venv``, ``pipelines/``, ``conf/``,
the Makefile and the report notebook, so that ``results/``, ``outputs/``, ``multirun/`` and
``reports/build/`` of the commands land there and not in the working tree. The package itself is
imported from the working tree (``PYTHONPATH``), so numba's cache, filed by source path, is the
one every other command uses. ``make`` runs with ``-o .venv/.installed`` (never reinstall), in an
environment without the variables of an outer make (``make test ARGS=...`` exports ``ARGS``:
:data:`NOT_INHERITED`), and ``make test`` only as ``make -n test`` (the suite does not run
itself).

How a command runs (:meth:`Sandbox.run`): three as real processes through the shell and
``make`` (the first ``make reproduce``: interpreter start-up, make's recipe and the report's
notebook kernel as a user has them; ``make -n test``; the drifting ``make check``, whose make
report the README quotes). Every other command runs its entry points in forked children of the
test process (:func:`tests.stage_configs.run_cli`: the same ``sys.argv``, working directory,
environment, Hydra parsing, ``cli(main)`` or ``main(argv)`` and exit status, without the
seconds of an interpreter start-up and imports): a ``make`` command as the recipe ``make -n``
prints (so the Makefile's mapping of the command to an entry point and its arguments is still
what is checked; the exit status checked is the recipe's), a ``&&`` chain part by part. The
report stage still starts its notebook kernel, a real process, from the forked child; the
joblib sweep its real worker processes.

The long commands run at a reduced size (:data:`CHECKS`, ``reduce``): ``make reproduce``
commands on the ``results/paper`` set get ``--only ...`` and PNG figures at 150 dpi (the
lowest the figures stage accepts; neither changes which results a set holds, so the
replacement rules the README describes apply unchanged); named sets, sweeps, the ablation,
the robustness design and the compare stage get a shorter horizon or fewer points as extra
overrides. A README command without a check fails :func:`test_every_readme_command_has_a_check`.

The commands run in two scratch checkouts at once (two threads, each forking its children),
each in README order: the sections about the ``results/paper`` set in one
(:data:`PAPER_SET_SECTIONS`), the others in the second. Most of the time is the figures stage
(five renderings, one per ``reproduce`` or ``figures`` command that draws, the 30-follower one
the longest) and the report's kernel (six reports). After an edit of the engine the first
commands compile the kernels (a few minutes).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import re
import shlex
import shutil
import subprocess
import time
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest

from tests.conftest import load_kernels
from tests.stage_configs import run_cli

pytestmark = [pytest.mark.cli]

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
LINKED = (".venv", "Makefile", "pyproject.toml", "pipelines", "conf", "tools",
          "reports/report_notebook.py", "reports/reconstruction.md")
#: The flow on results/paper: stages and figure settings that do not change a set's results.
FLOW = "--only simulate,compare,figures,report figures:formats=[png] figures:dpi=150"
#: The replacement of the paper set: its records are what the README speaks of.
FAST_FLOW = "--only simulate,compare"
#: A named set: its records and its report.
SMALL = "--only simulate,report solver.t_end=3"
#: Files and directories a user-facing text may not cite internal tracker numbers in.
USER_FACING = ("README.md", "Makefile", "reports/report_notebook.py", "reports/reconstruction.md",
               "stppc", "pipelines", "docs", "tests/golden")


# --------------------------------------------------------------------------- the README

@dataclass
class Command:
    line: str      # the command as the README shows it (continuations joined)
    comment: str   # the text after '#' on its line: what the README says it does
    section: str   # the heading above its block


def _split_comment(raw: str) -> tuple[str, str]:
    """A shell line's code and its trailing comment (a '#' at the start or after a blank)."""
    m = re.search(r"(?:^|\s)#\s?(.*)$", raw)
    return (raw[:m.start()], m.group(1)) if m else (raw, "")


def readme_commands(text: str | None = None) -> list[Command]:
    """The commands of the fenced ``bash``/``sh`` blocks of the README, in order."""
    text = README.read_text() if text is None else text
    out, section = [], ""
    for m in re.finditer(r"^(#+ [^\n]*)$|^```(?:bash|sh|shell)\n(.*?)^```", text,
                         re.MULTILINE | re.DOTALL):
        if m.group(1):
            section = m.group(1).lstrip("# ").strip()
            continue
        body = re.sub(r"\\\n\s*", " ", m.group(2))  # join continuation lines
        for raw in body.splitlines():
            code, comment = _split_comment(raw)
            if code.strip():
                out.append(Command(" ".join(code.split()), comment.strip(), section))
    return out


def test_readme_parser():
    cmds = readme_commands("## A\n```bash\nmake x   # does x\n# only a comment\n"
                           "python -m a \\\n    b=1   # two lines\n```\n## B\n```python\nno\n```\n")
    assert [(c.line, c.comment, c.section) for c in cmds] == [
        ("make x", "does x", "A"), ("python -m a b=1", "two lines", "A")]


# --------------------------------------------------------------------------- the scratch checkout

def make_variables(text: str | None = None) -> set[str]:
    """The variables a user may set on ``make``'s command line: those the Makefile reads
    (``$(NAME)``) or defaults (``NAME ?= ...``) and does not set itself (``:=``/``=``) nor
    export to its recipes (``export NAME ?= ...``: meant to come from the environment)."""
    text = (ROOT / "Makefile").read_text() if text is None else text
    read = set(re.findall(r"\$[({]([A-Za-z_][A-Za-z0-9_]*)[)}]", text))
    read |= set(re.findall(r"^([A-Za-z_][A-Za-z0-9_]*)\s*\?=", text, re.MULTILINE))
    own = set(re.findall(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:?=", text, re.MULTILINE))
    exported = set(re.findall(r"^export\s+([A-Za-z_][A-Za-z0-9_]*)", text, re.MULTILINE))
    builtin = {"CURDIR", "MAKE", "MAKEFLAGS", "MAKECMDGOALS", "SHELL"}
    return read - own - exported - builtin


#: What a make of the outer command line (``make test ARGS=...``: make exports its command-line
#: variables to the recipe, so to pytest) must not hand on to the sandbox's own make.
NOT_INHERITED = ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "HYDRA_FULL_ERROR", *sorted(make_variables()))


@dataclass
class Ran:
    """One README command's result, as :class:`subprocess.CompletedProcess` has it; for a
    ``make`` command run through ``make -n``, ``returncode`` is the recipe's exit status."""
    args: str
    returncode: int
    stdout: str
    stderr: str
    wall: float = 0.0
    stable: bool = True


class Sandbox:
    """A scratch checkout: links to the sources, its own output directories."""

    def __init__(self, path: Path):
        self.path = path
        path.mkdir(parents=True, exist_ok=True)
        for rel in LINKED:
            (path / rel).parent.mkdir(parents=True, exist_ok=True)
            (path / rel).symlink_to(ROOT / rel)
        self.env = {k: v for k, v in os.environ.items() if k not in NOT_INHERITED}
        # stppc is imported from the working tree itself (not through a link): numba's cache
        # is filed under the source file's path, so a linked copy would compile every kernel.
        self.env.update(NUMBA_CACHE_DIR=str(ROOT / ".numba_cache"), STPPC_PROGRESS="0",
                        PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT),
                                                                 os.environ.get("PYTHONPATH")])))

    def shell(self, line: str, timeout=900) -> subprocess.CompletedProcess:
        """``line`` through the shell, in the scratch checkout, ``make`` never reinstalling."""
        if line.startswith("make "):
            line = "make -o .venv/.installed " + line[len("make "):]
        return subprocess.run(line, shell=True, cwd=self.path, env=self.env,
                              capture_output=True, text=True, timeout=timeout, check=False)

    def argvs(self, line: str) -> list[list[str]]:
        """The ``python -m`` command lines that ``line`` runs, in order: the parts of a ``&&``
        chain, split as the shell splits them; a ``make`` command's recipe as ``make -n``
        prints it (so the Makefile's mapping of the command is the one checked)."""
        out = []
        for part in line.split(" && "):
            if part.startswith("make "):
                dry = self.shell(part.replace("make ", "make -n ", 1), timeout=60)
                assert dry.returncode == 0, f"{part}: make -n failed\n{dry.stderr}"
                lines = [ln for ln in dry.stdout.splitlines() if ln.strip()]
            else:
                lines = [part]
            for ln in lines:
                argv = shlex.split(ln)
                assert argv[:2] == [".venv/bin/python", "-m"], f"not an entry point: {ln}"
                out.append(argv[2:])
        return out

    def run(self, line: str, real=False, timeout=900) -> Ran:
        """Run ``line`` in the scratch checkout: as a real process through the shell (and
        ``make``) if ``real``, else each of its entry points (:meth:`argvs`) in a forked child of
        the test process (:func:`tests.stage_configs.run_cli`: the same ``sys.argv``, working
        directory, environment, parsing and exit status, without an interpreter start-up),
        stopping at the first that fails, as ``&&`` and make do. ``stable`` on the result: the
        sources were the same from the start of the previous command to the end of this one
        (in a checkout others edit while the test runs, a stage may rightly recompute)."""
        before = sources_digest()
        t0 = time.perf_counter()
        if real:
            p = self.shell(line, timeout)
            ran = Ran(line, p.returncode, p.stdout, p.stderr)
        else:
            ran = Ran(line, 0, "", "")
            for argv in self.argvs(line):
                p = run_cli(*argv, cwd=self.path, env=self.env, timeout=timeout)
                ran.returncode, ran.stdout, ran.stderr = (
                    p.returncode, ran.stdout + p.stdout, ran.stderr + p.stderr)
                if p.returncode:
                    break
        ran.wall = time.perf_counter() - t0
        after = sources_digest()
        previous = getattr(self, "_previous", (before, before))
        ran.stable = len({*previous, before, after}) == 1
        self._previous = (before, after)
        return ran

    def __truediv__(self, rel) -> Path:
        return self.path / rel

    def newest(self, pattern: str) -> Path:
        found = sorted(self.path.glob(pattern), key=lambda p: p.stat().st_mtime)
        assert found, f"nothing matches {pattern}"
        return found[-1]

    def record(self, rel) -> dict:
        return json.loads((self.path / rel / "run.json").read_text())

    def snapshot(self, *rels) -> dict:
        out = {}
        for rel in rels:
            for p in sorted((self.path / rel).rglob("*")):
                if p.is_file() and ".stppc" not in p.parts[-2]:
                    out[str(p)] = (p.stat().st_mtime_ns, p.stat().st_size)
        return out


def test_sandbox_env_drops_the_outer_make_variables(tmp_path, monkeypatch):
    """``make test ARGS=--durations=120`` exports ARGS (make hands its command-line variables
    to the recipe's environment): the sandbox's own make must not read it as the README
    command's ARGS (nor NAME, FORCE, ...)."""
    assert make_variables("X := 1\nexport Y ?= 2\nZ ?= 3\nall:\n\t$(X) $(Y) $(Z) ${W} "
                          "$(CURDIR)\n") == {"Z", "W"}
    assert {"ARGS", "NAME", "FORCE", "TEST_WORKERS"} <= make_variables()
    for name in NOT_INHERITED:
        monkeypatch.setenv(name, "--durations=120" if name == "ARGS" else "1")
    sb = Sandbox(tmp_path / "sb")
    assert not set(NOT_INHERITED) & set(sb.env)
    assert sb.argvs("make reproduce") == [["pipelines.reproduce"]]
    assert sb.argvs('make check ARGS="a=[1,2]"') == [["pipelines.check", "a=[1,2]"]]
    assert sb.argvs(".venv/bin/python -m a x='[1]','[2]' && .venv/bin/python -m b") == [
        ["a", "x=[1],[2]"], ["b"]]
    # the leak this guards against: the inherited variables reach the recipe
    sb.env.update(ARGS="--durations=120", FORCE="1", NAME="x")
    assert sb.argvs("make reproduce") == [
        ["pipelines.reproduce", "--name", "x", "--replace", "--durations=120"]]


def sources_digest() -> str:
    """sha256 over the files that decide whether a stage is reused."""
    h = hashlib.sha256()
    for sub in ("stppc", "pipelines", "conf", "reports/report_notebook.py"):
        base = ROOT / sub
        for f in [base] if base.is_file() else sorted(base.rglob("*")):
            if f.is_file() and "__pycache__" not in f.parts:
                h.update(str(f.relative_to(ROOT)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def claim_reuse(p, condition: bool, what: str) -> None:
    """Assert a reuse claim of the README, unless the sources changed meanwhile."""
    if p.stable:
        assert condition, f"{what}\n{p.stdout[-3000:]}"
    elif not condition:
        warnings.warn(f"not checked, the sources changed while the command ran: {what}",
                      stacklevel=2)


def with_args(line: str, extra: str) -> str:
    """``line`` (a make command) with ``extra`` put in front of its ARGS."""
    m = re.search(r'ARGS="([^"]*)"', line)
    if m:
        return line[:m.start()] + f'ARGS="{extra} {m.group(1)}"' + line[m.end():]
    return f'{line} ARGS="{extra}"'


def stage_states(stdout: str) -> dict:
    """stage -> reused/computed/... from the driver's progress lines."""
    return dict(re.findall(r"^\[\d/\d\] (\w+)\s+(reused|computed|failed|missing)\s", stdout,
                           re.MULTILINE))


def scenario(sb: Sandbox, build="reports/build") -> dict:
    return json.loads((sb / build / "report.json").read_text())["scenario"]


def ok(p, code=0):
    assert p.returncode == code, f"exit {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"


# --------------------------------------------------------------------------- checks, one per command

def check_reproduce_paper(sb, cmd, p):
    ok(p)
    assert set(stage_states(p.stdout).values()) <= {"computed", "reused"}
    for stage in ("simulate", "compare"):
        assert sb.record(f"results/paper/{stage}")["status"] in ("ok", "singular")
    assert len(list((sb / "reports/build/figures").glob("fig[1-8].png"))) == 8
    assert (sb / "reports/build/report.html").is_file() and scenario(sb)["paper"]
    # "a second make reproduce with nothing changed reuses everything (a few seconds)"
    before = sb.snapshot("results", "reports/build")
    again = sb.run(with_args(cmd.line, FLOW))
    ok(again)
    claim_reuse(again, set(stage_states(again.stdout).values()) == {"reused"}
                and sb.snapshot("results", "reports/build") == before
                and again.wall < 30, "a second make reproduce reuses everything")


def check_make_test(sb, cmd, p):
    ok(p)
    assert re.search(r"python -m pytest", p.stdout)


def check_one_stage_override(sb, cmd, p):
    ok(p)
    states = stage_states(p.stdout)
    assert {states[s] for s in ("compare", "figures", "report")} == {"computed"}, p.stdout
    claim_reuse(p, states["simulate"] == "reused", "simulate is reused")
    assert sb.record("results/paper/compare")["config"]["baseline"]["T_p"] == 2.5
    rows = {r["stage"]: r for r in scenario(sb)["stages"]}
    assert [d["key"] for d in rows["compare"]["differences"]] == ["baseline.T_p"]
    assert not rows["simulate"]["differences"]


def check_refused(sb, cmd, p):
    ok(p, 2)
    own = [ln for ln in p.stderr.splitlines() if not ln.startswith("make: ***")]
    assert len(own) == 1 and own[0].startswith("error: "), p.stderr  # one line
    assert "results/paper holds results built with overrides compare:baseline.T_p=2.5" in p.stderr
    assert "NAME=<name>" in p.stderr and "FORCE=1" in p.stderr
    assert not stage_states(p.stdout)  # no stage started


def check_force(sb, cmd, p):
    ok(p)
    assert stage_states(p.stdout)["compare"] == "computed"
    for stage in ("simulate", "compare"):
        assert sb.record(f"results/paper/{stage}")["overrides"] == []


def check_named_umax25(sb, cmd, p):
    ok(p)
    assert sb.record("results/umax25/simulate")["config"]["saturation"]["u_max"] == 25
    assert (sb / "reports/build/umax25/report.html").is_file()
    scen = scenario(sb, "reports/build/umax25")
    assert not scen["paper"] and "saturation.u_max=25" in scen["args"]
    assert sb.record("results/paper/simulate")["overrides"] == []  # the paper set is untouched


def check_ring(sb, cmd, p):
    ok(p)
    n = int(re.search(r"topology.n_agents=(\d+)", cmd.line)[1])
    name = re.search(r"NAME=(\S+)", cmd.line)[1]
    sim = sb.record(f"results/{name}/simulate")
    assert sim["status"] == "ok" and sim["config"]["topology"]["kind"] == "ring"
    traj = pd.read_parquet(sb / f"results/{name}/simulate/trajectories.parquet",
                           columns=["agent"])
    assert sorted(traj["agent"].unique()) == list(range(1, n + 1))
    cmp_ = sb.record(f"results/{name}/compare")
    assert cmp_["stppc_status"] == "ok"
    assert set(stage_states(p.stdout)) == {"simulate", "compare", "figures", "report"}
    keys = {d["key"] for r in scenario(sb, f"reports/build/{name}")["stages"]
            for d in r["differences"]}
    assert {"topology.n_agents", "scenario.initial_states"} <= keys
    # the numbers the README gives, from runs long enough to reach them
    said = re.search(rf"with {n} followers STPPC ends `ok`,? (?:and )?the baseline (?:meets its "
                     r"barrier )?at\s+t = ([\d.]+) s \(follower (\d+)\)",
                     " ".join(README.read_text().split()))
    assert said, f"the README no longer gives the {n}-follower numbers"
    if cmp_["config"]["solver"]["t_end"] > float(said[1]):
        assert cmp_["baseline_status"] == "singular"
        assert f"{cmp_['singularity_time']:.2f}" == said[1]
        assert cmp_["singularity_agent"] == int(said[2])


def check_simulate(sb, cmd, p):
    ok(p)
    out = re.search(r"out_dir=(\S+)", cmd.line)
    run = sb / out[1] if out else sb.newest("outputs/simulate/*/run.json").parent
    rec = sb.record(run)
    want = re.search(r"ends '(\w+)'", cmd.comment)
    assert rec["status"] == (want[1] if want else "ok"), rec["status"]
    for key, value in re.findall(r"(?<!\S)([a-z_]+(?:\.[A-Za-z_]+)+)=(\S+)", cmd.line):
        if key not in ("out_dir",):
            node = rec["config"]
            for part in key.split("."):
                node = node[part]
            assert str(node) == value or float(node) == float(value), (key, node, value)
    if "controller=ptftc" in cmd.line:
        assert rec["config"]["controller"]["name"] == "ptftc"


def check_compare(sb, cmd, p):
    ok(p)
    run = sb / re.search(r"out_dir=(\S+)", cmd.line)[1]
    assert {"trajectories.parquet", "metrics.parquet", "claims.parquet", "run.json"} <= {
        f.name for f in run.iterdir()}
    assert len(pd.read_parquet(run / "claims.parquet")) == 7
    rec = sb.record(run)
    assert (rec["stppc_status"], rec["baseline_status"]) == ("ok", "singular")


def check_ablate_sweep(sb, cmd, p):
    ok(p)
    sweep = sb.newest("multirun/ablate/*/ablation_summary.parquet").parent
    n = int(re.search(r"(\d+) jobs", cmd.comment)[1])
    assert len(pd.read_parquet(sweep / "ablation_summary.parquet")["job"].unique()) == n
    sb.last_ablation = sweep


def check_aggregate(sb, cmd, p):
    ok(p)
    assert (sb.last_ablation / "ablation_summary.parquet").is_file()


def check_robustness(sb, cmd, p):
    ok(p)
    run = sb.newest("outputs/robustness/*/robustness.parquet").parent
    n = int(re.search(r"robustness.samples=(\d+)", cmd.line)[1])
    assert int(pd.read_parquet(run / "robustness.parquet")["n"].max()) == n


def check_figures_report(sb, cmd, p):
    ok(p)
    assert len(list((sb / "reports/build/figures").glob("fig[1-8].png"))) == 8
    assert (sb / "reports/build/report.html").is_file()
    assert scenario(sb)["paper"]  # drawn from results/paper, the paper scenario again


def check_sweep(sb, cmd, p):
    ok(p)
    sweep = sb.newest("multirun/simulate/*/catalog.parquet").parent
    n = int(re.search(r"(\d+) jobs", cmd.comment)[1])
    assert len(pd.read_parquet(sweep / "catalog.parquet")) == n
    assert all((sweep / str(k) / "run.json").is_file() for k in range(n))


def check_resumable_sweep(sb, cmd, p):
    ok(p)
    sweep = sb / re.search(r"hydra.sweep.dir=(\S+)", cmd.line)[1]
    n = len(pd.read_parquet(sweep / "catalog.parquet"))
    assert n == 8 and re.search(rf"{n} computed, 0 reused", p.stdout)
    # "killed half-way? the same command computes only the missing jobs"
    shutil.rmtree(sweep / "3")
    again = sb.run(reduced(cmd))
    ok(again)
    assert (sweep / "3/run.json").is_file()
    claim_reuse(again, bool(re.search(rf"1 computed, {n - 1} reused", again.stdout)),
                "the rerun computes only the missing job")


def check_runs_list(sb, cmd, p):
    ok(p)
    n = int(re.search(r"(\d+) run\(s\)", p.stdout)[1])
    rows = [ln for ln in p.stdout.splitlines() if re.search(r"\bsingular\b", ln)]
    assert n >= 1 and len(rows) == n, p.stdout  # the aux=off job at u_max = 25, at least
    assert all(re.search(r"\b25\b", r) for r in rows), p.stdout


def check_runs_show(sb, cmd, p):
    ok(p)
    assert "saturation" in p.stdout and "u_max" in p.stdout


def check_runs_compare(sb, cmd, p):
    ok(p)
    metric = re.search(r"--metric (\S+)", cmd.line)
    assert (metric[1] if metric else "max_abs_zeta_after_T_b") in p.stdout
    if not metric:  # jobs 0 and 1 differ in the aux switch: the config diff says so
        assert "aux" in p.stdout


def check_runs_export(sb, cmd, p):
    """``runs export --mlflow DIR``: every run the catalog of the default roots lists (none
    damaged) is logged, MLflow's own search reads them back, and a second export adds
    nothing."""
    import mlflow

    from stppc.store import catalog

    ok(p)
    target = sb / re.search(r"--mlflow (\S+)", cmd.line)[1]
    df = catalog.build([sb / r for r in catalog.DEFAULT_ROOTS], out=None)
    n = int((df["status"] != catalog.DAMAGED).sum())
    assert n >= 1 and re.search(rf"^export: {n} logged, 0 already there, 0 skipped",
                                p.stdout, re.MULTILINE), p.stdout
    saved = {k: os.environ.get(k) for k in ("MLFLOW_TRACKING_URI", "MLFLOW_ALLOW_FILE_STORE")}
    os.environ.update(MLFLOW_TRACKING_URI=target.as_uri(), MLFLOW_ALLOW_FILE_STORE="true")
    try:
        assert len(mlflow.search_runs(experiment_names=["stppc"])) == n
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    again = sb.run(cmd.line)
    ok(again)
    assert f"export: 0 logged, {n} already there" in again.stdout, again.stdout


def check_gate(sb, cmd, p):
    """``make check``: every gated quantity within tolerance (the count, which grows with the
    designs gated, as printed); the gain 10 % up: DRIFT in about a third of them (between a
    quarter and a half), and the exit status the comment names."""
    if "within tolerance" in cmd.comment:
        ok(p)
        n = re.search(r"check: (\d+) quantities within tolerance", p.stdout)
        assert n and int(n[1]) >= 100, p.stdout
    else:
        assert "DRIFT in about a third of the quantities" in cmd.comment, cmd.comment
        code = re.search(r"exits (\d) \(make: Error \1\)", cmd.comment)[1]
        assert p.returncode != 0 and f"Error {code}" in p.stderr, p.stderr
        drift = re.search(r"check: DRIFT in (\d+) of (\d+) quantities", p.stdout)
        assert drift and 0.25 <= int(drift[1]) / int(drift[2]) <= 0.5, p.stdout


def check_notebook(sb, cmd, p):
    """``make notebook``: the report notebook's cells, the parameters cell tagged, no outputs."""
    import jupytext
    import nbformat

    ok(p)
    nb = nbformat.read(sb / "reports/build/report_notebook.ipynb", as_version=4)
    src = jupytext.read(ROOT / "reports/report_notebook.py")
    assert [c.source for c in nb.cells] == [c.source for c in src.cells]
    assert any("parameters" in c.metadata.get("tags", []) for c in nb.cells)
    assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code")


def check_report_screenshot(sb, cmd, p):
    """``tools/report_screenshot.py``: headless Chromium renders the report the walk built
    (every stage it ran verifies, the stages it left out are grey notes): no red box, the page
    cut into PNG tiles; on a machine without a browser, one line and exit 2."""
    from PIL import Image

    if shutil.which("chromium") is None and not os.environ.get("CHROMIUM"):
        assert p.returncode == 2 and "no headless browser found" in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
        return
    ok(p)
    assert re.search(r"\b[1-9]\d* figures, 0 red boxes", p.stdout), p.stdout
    assert "not part of this report" in p.stdout.lower(), p.stdout  # the stages left out
    shots = sorted((sb / "reports/build/report-screenshots").glob("report-*.png"))
    assert len(shots) >= 5, p.stdout
    assert all(Image.open(f).size[0] == 1280 for f in shots)
    first = Image.open(shots[0]).convert("L")
    assert first.getextrema()[0] < 100  # text was drawn, not a blank page


@dataclass
class Check:
    pattern: str                       # re.fullmatch on the command
    verify: Callable
    reduce: Callable[[str], str] = lambda line: line
    real: bool = False                 # a real process through the shell, else forked children


def _append(extra):
    return lambda line: f"{line} {extra}"


CHECKS = [
    # real: the interpreter's start-up, make's own recipe and the report's kernel as a user has
    # them (every other make command is checked through make -n and forked children)
    Check(r"make reproduce", check_reproduce_paper, lambda s: with_args(s, FLOW), real=True),
    Check(r"make test", check_make_test, lambda s: "make -n test", real=True),
    Check(r"\.venv/bin/python tools/report_screenshot\.py", check_report_screenshot, real=True),
    Check(r'make reproduce ARGS="compare:baseline.T_p=2.5"', check_one_stage_override,
          lambda s: with_args(s, FLOW)),
    Check(r"make reproduce FORCE=1", check_force, lambda s: with_args(s, FAST_FLOW)),
    Check(r'make reproduce NAME=umax25 ARGS="saturation.u_max=25"', check_named_umax25,
          lambda s: with_args(s, SMALL)),
    # 5 followers past the baseline's barrier (the README's numbers are checked), 30 short
    Check(r'make reproduce NAME=ring5 ARGS=".*"', check_ring,
          lambda s: with_args(s, "solver.t_end=7.5 figures:formats=[png] figures:dpi=150")),
    Check(r'make reproduce NAME=ring30 ARGS=".*"', check_ring,
          lambda s: with_args(s, "solver.t_end=2 figures:formats=[png] figures:dpi=150")),
    Check(r"\.venv/bin/python -m pipelines\.simulate(?! -m).*", check_simulate),
    # past the baseline's barrier (6.9 s), where it ends 'singular'
    Check(r"\.venv/bin/python -m pipelines\.compare out_dir=\S+", check_compare,
          _append("solver.t_end=8")),
    Check(r"\.venv/bin/python -m pipelines\.ablate -m .*", check_ablate_sweep,
          _append("solver.t_end=1")),
    Check(r"\.venv/bin/python -m stppc\.analysis\.ablation aggregate multirun/ablate/<time>",
          check_aggregate, lambda s: s.replace("multirun/ablate/<time>", "$LAST_ABLATION")),
    Check(r"\.venv/bin/python -m pipelines\.robustness robustness\.samples=\d+", check_robustness,
          _append("robustness.check_samples=2 robustness.calibration.maxiter=1 solver.t_end=1")),
    Check(r"\.venv/bin/python -m pipelines\.figures && \.venv/bin/python -m pipelines\.report",
          check_figures_report,
          lambda s: s.replace("pipelines.figures", "pipelines.figures formats=[png] dpi=150")),
    Check(r"\.venv/bin/python -m pipelines\.simulate -m controller\.c=.*", check_sweep,
          _append("solver.t_end=2")),
    Check(r"\.venv/bin/python -m pipelines\.simulate -m hydra/launcher=joblib .*",
          check_resumable_sweep),
    Check(r"\.venv/bin/python -m stppc\.store\.runs list .*", check_runs_list),
    Check(r"\.venv/bin/python -m stppc\.store\.runs show .*", check_runs_show),
    Check(r"\.venv/bin/python -m stppc\.store\.runs compare .*", check_runs_compare),
    Check(r"\.venv/bin/python -m stppc\.store\.runs export --mlflow \S+", check_runs_export),
    Check(r"make notebook", check_notebook, real=True),
    Check(r"make check", check_gate),
    # real: the README quotes make's own report of the gate's exit status
    Check(r'make check ARGS=".*"', check_gate, real=True),
]
#: The plain `make reproduce` is checked as the paper set's first build, then as the refused
#: replacement once the set holds overrides.
REFUSED = Check(r"make reproduce", check_refused, lambda s: with_args(s, FLOW))


def check_of(cmd: Command) -> Check:
    hits = [c for c in CHECKS if re.fullmatch(c.pattern, cmd.line)]
    assert len(hits) == 1, f"README command {cmd.line!r}: {len(hits)} checks (need one)"
    return hits[0]


def reduced(cmd: Command) -> str:
    return check_of(cmd).reduce(cmd.line)


def test_every_readme_command_has_a_check():
    cmds = readme_commands()
    assert len(cmds) >= 20
    for cmd in cmds:
        check_of(cmd)


def run_lane(sb: Sandbox, cmds: list[Command]) -> list[str]:
    """Run ``cmds`` in order in ``sb``; the failures, one message each (a lane stops at its
    first failure: the later commands build on the earlier ones)."""
    sb.last_ablation = None
    built_overrides = False
    for cmd in cmds:
        check = check_of(cmd)
        if check.verify is check_reproduce_paper and built_overrides:
            check = REFUSED
        line = check.reduce(cmd.line)
        if "$LAST_ABLATION" in line:
            line = line.replace("$LAST_ABLATION", str(sb.last_ablation))
        p = sb.run(line, real=check.real)
        print(f"{p.wall:6.1f} s  {'real' if check.real else 'fork'}  {line}")  # with -s
        try:
            check.verify(sb, cmd, p)
        except AssertionError as exc:
            return [f"README ({cmd.section}): {cmd.line}\n  ran: {line}\n{exc}"]
        if check.verify is check_one_stage_override:
            built_overrides = True
        elif check.verify is check_force:
            built_overrides = False
    return []


#: Imported by the test before the walk, so that the forked children inherit them: the stages
#: the commands run and what the report stage imports when it runs (about a second each time).
INHERITED = ("pipelines.reproduce", "pipelines.simulate", "pipelines.compare", "pipelines.ablate",
             "pipelines.robustness", "pipelines.check", "stppc.viz.figures",
             "stppc.analysis.ablation", "stppc.store.runs", "jupytext", "nbformat", "nbclient",
             "nbconvert", "matplotlib.figure", "matplotlib.backends.backend_agg")


#: Sections run in the first scratch checkout (the results/paper set and what builds on it);
#: the others run in a second one, at the same time (two processes at most).
PAPER_SET_SECTIONS = ("On a fresh machine", "Overrides and named result sets",
                      "One stage at a time")


@pytest.mark.slow
def test_readme_commands_do_what_they_say(tmp_path):
    cmds = readme_commands()
    for name in INHERITED:  # imported once here, not in every forked child
        importlib.import_module(name)
    load_kernels()  # here, before the threads fork
    lanes = [[c for c in cmds if c.section in PAPER_SET_SECTIONS],
             [c for c in cmds if c.section not in PAPER_SET_SECTIONS]]
    boxes = [Sandbox(tmp_path / f"lane{k}") for k in range(len(lanes))]
    with ThreadPoolExecutor(max_workers=len(lanes)) as pool:
        failures = [f for fut in [pool.submit(run_lane, b, c) for b, c in zip(boxes, lanes)]
                    for f in fut.result()]
    assert not failures, "\n\n".join(failures)


def test_no_internal_tracker_numbers_in_user_facing_text():
    """Targets, stages and sections are named by what they are, not by tracker numbers."""
    hits = []
    for rel in USER_FACING:
        base = ROOT / rel
        for f in [base] if base.is_file() else sorted(base.rglob("*")):
            if f.is_file() and f.suffix in ("", ".md", ".py", ".yaml", ".txt") and \
                    "__pycache__" not in f.parts:
                for k, ln in enumerate(f.read_text(errors="replace").splitlines(), 1):
                    if re.search(r"\bissues? \d", ln, re.IGNORECASE):
                        hits.append(f"{f.relative_to(ROOT)}:{k}: {ln.strip()}")
    assert not hits, "\n".join(hits)


def test_controller_T_p_changes_no_number():
    """The README's warning: compare:controller.T_p=2.5 changes no metric or verdict of the
    compare stage (baseline.T_p is the baseline's settling time)."""
    import copy

    from stppc.analysis import comparison
    from tests.stage_configs import compose_stage

    assert "`compare:controller.T_p=2.5` recomputes three stages and changes no number" in \
        " ".join(README.read_text().split())
    cfg = compose_stage("compare")
    cfg["solver"]["t_end"] = 8.0  # past the baseline's barrier (6.9 s)
    moved = copy.deepcopy(cfg)
    moved["controller"]["T_p"] = 2.5
    a, b = comparison.compute(cfg), comparison.compute(moved)
    pd.testing.assert_frame_equal(a.metrics, b.metrics)
    assert list(a.claims["verdict"]) == list(b.claims["verdict"])
    other = copy.deepcopy(cfg)
    other["baseline"]["T_p"] = 2.5
    assert not comparison.compute(other).metrics["value"].equals(a.metrics["value"])


def test_product_text_cites_only_what_a_reader_can_open():
    """The README, the docs, the reconstruction notes and the report cite the paper, the
    literature and files of the repository: no path outside it, no text only the project's
    authors had, and every relative link resolves."""
    hits = []
    for rel in ("README.md", "docs", "reports/reconstruction.md", "reports/report_notebook.py",
                "tests/golden/README.md"):
        base = ROOT / rel
        for f in [base] if base.is_file() else sorted(base.rglob("*.md")):
            text = f.read_text()
            for k, ln in enumerate(text.splitlines(), 1):
                if re.search(r"(?<![\w.])\.\./|task statement|reading guide", ln,
                             re.IGNORECASE):
                    hits.append(f"{f.relative_to(ROOT)}:{k}: {ln.strip()}")
            for target in re.findall(r"\]\(([^)#\s]+)", text):
                if not re.match(r"[a-z]+:", target) and not (f.parent / target).exists():
                    hits.append(f"{f.relative_to(ROOT)}: link to a missing file {target}")
    assert not hits, "\n".join(hits)


def test_readme_lists_every_config_group_and_choice():
    """The README's list of config groups is the one in ``conf/`` (choices in any order)."""
    text = " ".join(README.read_text().split())
    para = re.search(r"Config groups \(`conf/`\): (.*?)\. Every reading", text)[1]
    listed = {}
    for m in re.finditer(r"`(\w+)`(?: \(([^)]*)\))?", para):
        listed[m[1]] = set(re.findall(r"\b[a-z][a-z0-9_]*\b", m[2] or "")) if m[2] else None
    # "`observer`, `aux`, `shift` (on, off)": the choices after the last name are all three's
    for g in ("observer", "aux"):
        listed[g] = listed[g] or listed["shift"]
    groups = {d.name: {f.stem for f in d.glob("*.yaml")}
              for d in (ROOT / "conf").iterdir() if d.is_dir() and d.name != "hydra"}
    assert set(listed) == set(groups), (set(listed) ^ set(groups))
    for g, choices in groups.items():
        assert choices <= (listed[g] or set()), (g, choices - (listed[g] or set()))
