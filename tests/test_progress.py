"""Progress bars: shown on a terminal, quiet in CI and in pipes, forced by STPPC_PROGRESS."""

import io
import time

import pytest

from stppc.engine import progress

pytestmark = [pytest.mark.unit]


class _Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture
def clean_env(monkeypatch):
    monkeypatch.delenv("STPPC_PROGRESS", raising=False)
    monkeypatch.delenv("CI", raising=False)
    return monkeypatch


def test_enabled_on_a_terminal_only_and_never_in_ci(clean_env):
    assert progress.enabled(_Tty()) is True
    assert progress.enabled(io.StringIO()) is False
    clean_env.setenv("CI", "true")
    assert progress.enabled(_Tty()) is False
    clean_env.setenv("STPPC_PROGRESS", "1")
    assert progress.enabled(io.StringIO()) is True
    clean_env.setenv("STPPC_PROGRESS", "0")
    clean_env.delenv("CI")
    assert progress.enabled(_Tty()) is False


def test_track_writes_a_bar_only_when_enabled(clean_env):
    quiet, loud = io.StringIO(), _Tty()
    assert list(progress.track(range(5), desc="runs", file=quiet)) == list(range(5))
    assert list(progress.track(range(5), desc="runs", file=loud)) == list(range(5))
    assert quiet.getvalue() == "" and "5/5" in loud.getvalue()


def test_poller_follows_a_count_from_elsewhere(clean_env):
    done = []
    out = _Tty()
    poll = progress.Poller(lambda: len(done), total=3, desc="sweep", interval=0.01, file=out)
    for _ in range(3):
        done.append(1)
        time.sleep(0.03)
    poll.close()
    assert "3/3" in out.getvalue()
    silent = io.StringIO()
    progress.Poller(lambda: 1, total=1, interval=0.01, file=silent).close()
    assert silent.getvalue() == ""


def test_rk4_run_shows_a_bar_only_when_long_and_on_a_terminal(clean_env, monkeypatch, cfg):
    import sys

    import numpy as np

    from stppc.config.scenario import build_problem
    from stppc.engine import preflight, simulate

    cfg["solver"]["t_end"] = 2.0
    p = build_problem(cfg)
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    plain = simulate.run_rk4(p)[0]  # estimated in milliseconds: no bar, even on a terminal
    assert tty.getvalue() == ""
    monkeypatch.setattr(preflight, "PROGRESS_AFTER_S", 0.0)  # every run counts as long
    monkeypatch.setattr(simulate, "CHUNK_SECONDS", 1e-4)  # and advances in several chunks
    barred = simulate.run_rk4(p)[0]
    assert "RK4 3 agents" in tty.getvalue() and "100%" in tty.getvalue()
    np.testing.assert_array_equal(barred.obs, plain.obs)
    pipe = io.StringIO()
    monkeypatch.setattr(sys, "stderr", pipe)
    simulate.run_rk4(p)  # not a terminal: quiet
    assert pipe.getvalue() == ""
