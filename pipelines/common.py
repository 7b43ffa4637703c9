"""Shared plumbing of the Hydra entry points: config registration, conversion to plain
dicts, uniform handling of bad input (one message, non-zero exit, nothing written), the run
record's job context (:func:`run_stage`) and the sweep callback (:class:`SweepTracking`)."""

from __future__ import annotations

import functools
import os
import shutil
import sys
import warnings
from datetime import datetime
from pathlib import Path

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from stppc import tracking
from stppc.errors import ConfigError
from stppc.schema import StppcConfig

ROOT = Path(__file__).resolve().parent.parent
CONF_DIR = str(ROOT / "conf")
EXIT_BAD_INPUT = 2

# conf/hydra/launcher/{joblib,submitit_local,submitit_slurm}.yaml carry the plugins' names, so
# that `hydra/launcher=joblib` selects them; Hydra then also checks them against the plugin's
# schema of that name (they spell out every field, so they hold without it) and warns.
warnings.filterwarnings("ignore", category=UserWarning,
                        message=r"\s*'hydra/launcher/\w+' is validated against ConfigStore")


def register_configs() -> None:
    ConfigStore.instance().store(name="stppc_schema", node=StppcConfig)
    # ${stppc_root:} = the repository root (the launcher configs put numba's cache there)
    OmegaConf.register_new_resolver("stppc_root", lambda: str(ROOT), replace=True)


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


def job_info() -> dict:
    """The Hydra job of this process for the run record: name, mode, launcher and, in a
    multirun, the job number, job id and sweep directory."""
    try:
        hc = HydraConfig.get()
    except ValueError:
        return {}
    target = OmegaConf.select(hc, "launcher._target_", default="") or ""
    info = {"name": OmegaConf.select(hc, "job.name", default=None),
            "mode": "multirun" if hc.mode == RunMode.MULTIRUN else "run",
            "launcher": target.rsplit(".", 1)[-1] or None}
    if hc.mode == RunMode.MULTIRUN:
        info.update(num=OmegaConf.select(hc, "job.num", default=None),
                    id=OmegaConf.select(hc, "job.id", default=None),
                    sweep_dir=os.path.abspath(str(hc.sweep.dir)))
    return info


def run_stage(stage: str, fn, cfg: DictConfig) -> dict:
    """Run a stage function ``fn(cfg_dict, out_dir, overrides=...)`` as a tracked job: stale
    temporary files of a killed earlier attempt are removed, the run record gets the Hydra
    job, an unexpected error leaves a ``failed`` record, and one line says what happened
    (``(reused)`` when a finished run was found and nothing was recomputed)."""
    out = cfg.out_dir
    tracking.remove_partial(out)
    args = plain(cfg)
    ov = overrides()
    with tracking.job_context(job_info()), tracking.failure_recorded(out, args, stage, ov):
        rec = fn(args, out, overrides=ov)
    print(f"{stage}: {rec['status']}{' (reused)' if rec.get('reused') else ''} -> {out}")
    return rec


def sweep_size(config: DictConfig) -> int | None:
    """Number of jobs of a basic-sweeper multirun (None for other sweepers or when the
    overrides cannot be expanded here)."""
    if not str(OmegaConf.select(config, "hydra.sweeper._target_", default="")).endswith(
            "BasicSweeper"):
        return None
    try:
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
        from hydra.core.override_parser.overrides_parser import OverridesParser

        params = OmegaConf.select(config, "hydra.sweeper.params", default=None) or {}
        args = [f"{k}={v}" for k, v in params.items()] + list(config.hydra.overrides.task)
        parsed = OverridesParser.create().parse_overrides(args)
        return sum(len(b) for b in BasicSweeper.split_arguments(parsed, None))
    except Exception:  # noqa: BLE001 - the count only feeds a progress bar
        return None


class SweepTracking(Callback):
    """Hydra callback of every multirun (``hydra.callbacks.tracking`` in ``conf/config.yaml``).

    At the start it exports ``hydra.job.env_set`` (the launcher configs' thread caps and
    numba cache) into the environment, so that worker processes spawned by the launcher
    inherit them before they import numpy or numba, and starts a progress bar fed by the run
    records appearing in the sweep directory. At the end it writes the sweep's catalog
    (``<sweep dir>/<catalog>``) and prints one line: jobs, statuses, computed and reused.

    Parameters
    ----------
    catalog : str or None
        File name of the sweep catalog inside the sweep directory; None: none.
    """

    def __init__(self, catalog: str | None = "catalog.parquet", poll_s: float = 0.5):
        self.catalog = catalog
        self.poll_s = poll_s
        self._started = None
        self._poller = None

    def __getstate__(self):  # the callback travels to the jobs; the bar stays here
        return {**self.__dict__, "_poller": None}

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        from stppc import catalog, progress

        env = OmegaConf.to_container(config.hydra.job.env_set, resolve=True) or {}
        os.environ.update({str(k): str(v) for k, v in env.items()})
        self._started = datetime.now().astimezone()
        sweep_dir = Path(str(config.hydra.sweep.dir))
        self._poller = progress.Poller(lambda: catalog.count_records(sweep_dir),
                                       total=sweep_size(config), desc=config.hydra.job.name,
                                       interval=self.poll_s)

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        from stppc import catalog

        if self._poller is not None:
            self._poller.close()
        if not self.catalog:
            return
        sweep_dir = Path(str(config.hydra.sweep.dir))
        df = catalog.build([sweep_dir], sweep_dir / self.catalog)
        starts = [datetime.fromisoformat(s) for s in df["start"].dropna()]
        computed = sum(s >= self._started.replace(microsecond=0) for s in starts)
        statuses = ", ".join(f"{n} {k}" for k, n in df["status"].value_counts().items())
        print(f"sweep {sweep_dir}: {len(df)} runs ({statuses}); {computed} computed, "
              f"{len(df) - computed} reused; catalog {sweep_dir / self.catalog}")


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
