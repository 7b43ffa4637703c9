import copy
import os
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
