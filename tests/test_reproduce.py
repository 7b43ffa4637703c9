"""The make-reproduce driver: stage order, reuse of unchanged stages (no file rewritten),
recomputation of exactly what depends on a changed parameter, bad input, named result sets,
no silent replacement of a result set built with overrides, and the scenario table of the
report (every stage's overrides and differences from its default config)."""

import hashlib
import os
import re
import subprocess
import time
from pathlib import Path

import pytest

from pipelines import reproduce
from stppc.store import io, tracking

pytestmark = [pytest.mark.cli]

ROOT = Path(__file__).resolve().parent.parent

SHORT = ["solver.t_end=1.0"]
FAST = {"figures": ["formats=[png]", "dpi=150"]}
STAGES = ["simulate", "compare", "figures", "report"]


def snapshot(root):
    """path -> (mtime_ns, sha256) of every file below ``root``."""
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns,
                                       hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(root.rglob("*")) if p.is_file()}


def states(outcomes):
    return {s: o.state for s, o in outcomes.items()}


def _cheap_output(monkeypatch):
    """The figures' encoding (matplotlib's layout and PNG writer: seconds a figure set) and
    the report's notebook (a Jupyter kernel) replaced by stand-ins that give bytes of their
    arguments: the stages still read their inputs through the store, key, lock, stage,
    commit and reuse as they do, which is what the test is about. The real rendering through
    the driver: tests/test_report.py::test_report_embeds_eight_figures_and_the_scorecard."""
    from stppc.stages import report
    from stppc.viz import figures

    monkeypatch.setattr(figures, "render", lambda fig, fmt="png", dpi=200: (
        f"{fmt} {dpi} {fig.get_size_inches().tolist()} {len(fig.axes)}".encode()))
    monkeypatch.setattr(report, "build_html", lambda cfg: (
        f"<html>{io.read_json(report.scenario_path(cfg))}</html>"))


@pytest.mark.slow
def test_reuse_and_selective_recompute(tmp_path, monkeypatch):
    """Through the driver, in-process, the figures' encoding and the notebook stand-ins
    (:func:`_cheap_output`)."""
    # the code version is held fixed: this test is about the keys of the stages, and an edit
    # elsewhere in the tree while it runs must not count as a change
    monkeypatch.setattr(tracking, "code_fingerprint", lambda: "fixed-for-test")
    _cheap_output(monkeypatch)
    ctx = reproduce.Context(tmp_path / "results", tmp_path / "build", SHORT,
                            stage_overrides=FAST)
    assert states(reproduce.reproduce(ctx, only=STAGES)) == dict.fromkeys(STAGES, "computed")
    assert (tmp_path / "build/report.html").is_file()
    before = snapshot(tmp_path)

    t0 = time.perf_counter()
    again = reproduce.reproduce(ctx, only=STAGES)
    assert time.perf_counter() - t0 < 5.0
    assert states(again) == dict.fromkeys(STAGES, "reused")
    assert snapshot(tmp_path) == before  # byte-identical and mtimes untouched

    ctx.stage_overrides = {"figures": ["formats=[png]", "dpi=160"]}  # a figures parameter
    assert states(reproduce.reproduce(ctx, only=STAGES)) == {
        "simulate": "reused", "compare": "reused", "figures": "computed", "report": "computed"}
    sim = {k: v for k, v in snapshot(tmp_path).items() if k.startswith("results/")}
    assert sim == {k: v for k, v in before.items() if k.startswith("results/")}

    ctx.stage_overrides["compare"] = ["baseline.T_p=2.5"]  # a baseline-only parameter
    assert states(reproduce.reproduce(ctx, only=STAGES)) == {
        "simulate": "reused", "compare": "computed", "figures": "computed",
        "report": "computed"}


def test_bad_override_exits_2_and_writes_nothing(tmp_path, capsys):
    rc = reproduce.main(["--results", str(tmp_path / "r"), "--build", str(tmp_path / "b"),
                         "--only", "simulate", "controller.c=[-1.0,58.0]"])
    assert rc == 2
    assert "controller.c" in capsys.readouterr().err
    assert not any(tmp_path.rglob("*.parquet")) and not any(tmp_path.rglob("run.json"))
    assert reproduce.main(["--results", str(tmp_path / "r"), "--only", "simulate",
                           "no_such_key=1"]) == 2


def _record(path):
    return io.read_json(path)


def test_named_set_and_no_silent_replacement_of_overrides(tmp_path, monkeypatch, capsys):
    """NAME keeps a run apart; a result set built with overrides is replaced only with
    --replace, and the refusal is one line that says how to keep or replace it."""
    monkeypatch.setattr(reproduce, "RESULTS_ROOT", tmp_path / "results")
    monkeypatch.setattr(reproduce, "BUILD_ROOT", tmp_path / "build")
    monkeypatch.setattr(tracking, "code_fingerprint", lambda: "fixed-for-test")
    only = ["--only", "simulate"]
    paper = tmp_path / "results" / "paper"

    assert reproduce.main(["--name", "umax25", *only, "saturation.u_max=25"]) == 0
    named = _record(tmp_path / "results/umax25/simulate/run.json")
    assert named["config"]["saturation"]["u_max"] == 25
    assert not paper.exists()

    assert reproduce.main([*only, "saturation.u_max=25"]) == 0  # a paper set may get overrides
    before = snapshot(tmp_path)
    capsys.readouterr()
    for args in ([], ["saturation.u_max=30"], ["compare:baseline.T_p=2.5"]):
        assert reproduce.main([*only, *args]) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
        assert f"{paper} holds results built with overrides saturation.u_max=25" in err
        assert "NAME=<name>" in err and "FORCE=1 (--replace)" in err
        assert snapshot(tmp_path) == before  # nothing written
    # the same overrides again are no replacement (reused), only the named set's own
    assert reproduce.main([*only, "saturation.u_max=25"]) == 0
    assert reproduce.main(["--name", "umax25", *only, "saturation.u_max=25"]) == 0
    assert snapshot(tmp_path) == before

    assert reproduce.main(["--replace", *only]) == 0
    rec = _record(paper / "simulate/run.json")
    assert rec["overrides"] == [] and rec["config"]["saturation"]["u_max"] != 25
    assert reproduce.main(only) == 0  # and the paper scenario is then rebuilt as usual


def test_result_set_names(tmp_path, capsys):
    for bad in (["--name", "paper"], ["--name", "figures"], ["--name", "../x"],
                ["--name", "x", "--results", str(tmp_path)]):
        with pytest.raises(SystemExit) as exc:
            reproduce.parse_args(bad)
        assert exc.value.code == 2
    a = reproduce.parse_args(["--name", "umax25"])
    assert (a.results, a.build) == ("results/umax25", "reports/build/umax25")
    a = reproduce.parse_args([])
    assert (a.results, a.build) == ("results/paper", "reports/build")
    a = reproduce.parse_args(["a=1", "--only", "simulate,report", "b:c=2", "--name", "x"])
    assert a.overrides == ["a=1", "b:c=2"] and a.only == ["simulate", "report"]  # intermixed


#: What an outer make hands the commands it runs in their environment: its command-line
#: variables (``make test ARGS=...`` puts ``ARGS=...`` into MAKEFLAGS), its level, extra
#: makefiles. A make started with them would take the outer command line's ARGS, NAME, ...
MAKE_STATE = ("MAKEFLAGS", "MFLAGS", "GNUMAKEFLAGS", "MAKEOVERRIDES", "MAKELEVEL", "MAKEFILES")


def makefile_variables() -> set[str]:
    """Every variable the Makefile reads or sets (``$(NAME)``, ``TEST_WORKERS ?= 2``): a
    user may pass any of them on make's command line or in the environment."""
    text = (ROOT / "Makefile").read_text()
    return set(re.findall(r"\$\((\w+)\)", text)) | set(
        re.findall(r"^(?:export\s+)?(\w+)\s*[:?+!]?=", text, flags=re.MULTILINE))


def make_env() -> dict:
    """This environment without :data:`MAKE_STATE` and the Makefile's variables: the
    ``make -n`` of the test sees only the variables it is given."""
    drop = {*MAKE_STATE, *makefile_variables()}
    return {k: v for k, v in os.environ.items() if k not in drop}


def test_makefile_passes_name_force_and_args(monkeypatch):
    """Also under ``make test ARGS=... NAME=...`` (the outer make's variables are in the
    environment here: set below, so that the test does not depend on how it is started)."""
    assert {"ARGS", "NAME", "FORCE", "TEST_WORKERS", "PYTHON"} <= makefile_variables()
    monkeypatch.setenv("MAKEFLAGS", "s -- NAME=outer FORCE=1 ARGS=--durations=120")
    monkeypatch.setenv("MAKELEVEL", "1")
    for name, value in {"ARGS": "--durations=120", "NAME": "outer", "FORCE": "1"}.items():
        monkeypatch.setenv(name, value)

    def dry(*args):
        p = subprocess.run(["make", "-s", "-n", "-o", ".venv/.installed", *args], cwd=ROOT,
                           capture_output=True, text=True, check=True, env=make_env())
        return p.stdout.strip().splitlines()[-1].split()

    assert dry("reproduce", "NAME=umax25", "FORCE=1", "ARGS=saturation.u_max=25")[-4:] == [
        "--name", "umax25", "--replace", "saturation.u_max=25"]
    assert dry("reproduce")[-2:] == ["-m", "pipelines.reproduce"]  # nothing of the outer
    assert dry("check", "ARGS=controller.c=[57.2,63.8]")[-2:] == [
        "pipelines.check", "controller.c=[57.2,63.8]"]
    assert dry("golden", "ARGS=saturation.u_max=25")[-2:] == [
        "gate.mode=golden", "saturation.u_max=25"]  # passed on, so that it is refused


def test_provenance_lists_every_stage_and_each_difference(tmp_path):
    """The scenario table: one row per stage, each value that differs from the stage's
    default config, the recorded overrides as make reproduce ARGS."""
    res, fig = tmp_path / "results", tmp_path / "figures"
    with reproduce.hydra_session():
        sim = reproduce.reference_config("simulate")
        full = reproduce.reference_config("robustness", ())
        rob = reproduce.reference_config("robustness")
        assert rob["robustness"]["samples"] == 64 and full["robustness"]["samples"] == 512
        io.write_json({"status": "ok", "config": sim, "overrides": []},
                      res / "simulate/run.json")
        io.write_json({"status": "ok", "config": rob, "overrides":
                       [*reproduce.REDUCED_ROBUSTNESS, "out_dir=x"]}, res / "robustness/run.json")
        trade = reproduce.reference_config("tradeoff")  # the reduced sweep: no difference
        assert len(trade["tradeoff"]["b_l"]) < len(
            reproduce.reference_config("tradeoff", ())["tradeoff"]["b_l"])
        io.write_json({"status": "ok", "config": trade, "overrides":
                       [*reproduce.REDUCED_TRADEOFF, "out_dir=x"]}, res / "tradeoff/run.json")
        io.write_json({"status": "ok", "params": {"dpi": 200, "formats": ["png", "pdf"]}},
                      fig / "run.json")
        table = reproduce.provenance(res, fig)
        assert [r["stage"] for r in table["stages"]] == list(reproduce.STAGES)
        assert table["paper"] and table["args"] == ""
        assert all(not r["differences"] for r in table["stages"])
        assert [r["status"] for r in table["stages"]][1:3] == ["not run", "not run"]

        changed = {**sim, "controller": {**sim["controller"], "c": [60.0, 58.0]}}
        io.write_json({"status": "ok", "config": changed,
                       "overrides": ["controller.c=[60.0,58.0]", "force=true"]},
                      res / "simulate/run.json")
        io.write_json({"status": "ok", "params": {"dpi": 300, "formats": ["png", "pdf"]}},
                      fig / "run.json")
        table = reproduce.provenance(res, fig)
    rows = {r["stage"]: r for r in table["stages"]}
    assert not table["paper"] and table["args"] == "simulate:controller.c=[60.0,58.0]"
    assert rows["simulate"]["differences"] == [
        {"key": "controller.c", "value": [60.0, 58.0], "default": [52.0, 58.0]}]
    assert rows["simulate"]["overrides"] == ["controller.c=[60.0,58.0]"]
    assert rows["robustness"]["overrides"] == [] and not rows["robustness"]["differences"]
    assert rows["tradeoff"]["overrides"] == [] and not rows["tradeoff"]["differences"]
    assert rows["figures"]["overrides"] == ["dpi=300"]
