"""The make-reproduce driver: stage order, reuse of unchanged stages (no file rewritten),
recomputation of exactly what depends on a changed parameter, bad input."""

import hashlib
import time

import pytest

from pipelines import reproduce
from stppc import tracking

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


@pytest.mark.slow
def test_reuse_and_selective_recompute(tmp_path, monkeypatch):
    # the code version is held fixed: this test is about the keys of the stages, and an edit
    # elsewhere in the tree while it runs must not count as a change
    monkeypatch.setattr(tracking, "code_fingerprint", lambda: "fixed-for-test")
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
