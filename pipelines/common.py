"""Shared plumbing of the Hydra entry points: config registration, conversion to plain
dicts, uniform handling of bad input (one message, non-zero exit, nothing written)."""

from __future__ import annotations

import functools
import shutil
import sys
from pathlib import Path

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from stppc.errors import ConfigError
from stppc.schema import StppcConfig

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
EXIT_BAD_INPUT = 2


def register_configs() -> None:
    ConfigStore.instance().store(name="stppc_schema", node=StppcConfig)


register_configs()


def plain(cfg: DictConfig) -> dict:
    """Resolved config as a plain dict, without the ``hydra`` node."""
    d = OmegaConf.to_container(cfg, resolve=True)
    d.pop("hydra", None)
    return d


def overrides() -> list[str]:
    try:
        return list(HydraConfig.get().overrides.task)
    except ValueError:
        return []


def _remove_if_empty(path) -> None:
    p = Path(path)
    if p.is_dir() and not any(p.iterdir()):
        shutil.rmtree(p, ignore_errors=True)


def guarded(fn):
    """Turn a :class:`ConfigError` into one line on stderr and exit status 2, leaving the
    output directory as it was (Hydra creates it empty before the task runs)."""

    @functools.wraps(fn)
    def wrapper(cfg: DictConfig):
        try:
            return fn(cfg)
        except ConfigError as exc:
            out = OmegaConf.select(cfg, "out_dir", default=None)
            if out:
                _remove_if_empty(out)
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(EXIT_BAD_INPUT)

    return wrapper
