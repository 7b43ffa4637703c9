import copy
import os
import signal
import threading
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".numba_cache"))

CONF = str(Path(__file__).resolve().parent.parent / "conf")


def compose_plain(overrides=()):
    """Compose the project config like the entry points do and return a plain dict."""
    import pipelines.common  # noqa: F401  (registers the schema)

    with initialize_config_dir(version_base="1.3", config_dir=CONF):
        cfg = compose(config_name="config", overrides=list(overrides))
    d = OmegaConf.to_container(cfg, resolve=False)
    d.pop("hydra", None)
    d["out_dir"] = None
    return d


@pytest.fixture(scope="session")
def paper_cfg():
    return compose_plain()


@pytest.fixture
def cfg(paper_cfg):
    return copy.deepcopy(paper_cfg)


#: Time limit of a test without its own ``time_limit`` mark (s): a hung test fails, CI goes on.
DEFAULT_TIME_LIMIT_S = 900


def pytest_configure(config):
    config.addinivalue_line("markers", "time_limit(seconds): fail the test (TimeoutError) "
                            "when it runs longer, instead of hanging")


@pytest.fixture(autouse=True)
def _time_limit(request):
    """Every test runs under SIGALRM: its ``time_limit`` mark or :data:`DEFAULT_TIME_LIMIT_S`.
    A loop that misbehaves (an integrator whose step collapses) fails naming the limit."""
    mark = request.node.get_closest_marker("time_limit")
    seconds = int(mark.args[0]) if mark else DEFAULT_TIME_LIMIT_S
    if not hasattr(signal, "SIGALRM") or threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum, frame):
        raise TimeoutError(f"{request.node.nodeid} exceeded its {seconds} s time limit")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
