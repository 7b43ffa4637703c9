"""The configs of the stages as plain, validated dicts, from Python: :func:`load`.

    >>> from stppc.config.loader import load
    >>> cfg = load(["saturation.u_max=25", "aux=off"])     # conf/config.yaml + overrides
    >>> cfg["controller"]["aux"], cfg["out_dir"]
    (False, None)

:func:`load` composes ``conf/<name>.yaml`` with Hydra exactly as the entry points
(``python -m pipelines.<stage>``) do, from any working directory, registers the
structured-config schemas the config needs itself, gives ``out_dir`` a value instead of
Hydra's run directory, converts the config to a plain dict (:func:`plain`) and validates it by
building the problem (:func:`stppc.config.scenario.build_problem`), so bad input raises
:class:`~stppc.errors.ConfigError` here, as it stops a stage before it writes anything.

Why here and importing Hydra lazily: the library (``stppc/``) does not import Hydra at module
level, so that the simulation code, the run store and the tests of the equations stay usable
without it; a function in ``pipelines/`` would, on the other hand, not be part of the
library's API and would need the repository root on ``sys.path``. So this module imports only
the standard library at import time and Hydra inside :func:`load` (``import stppc.config.loader``
costs nothing; Hydra is a dependency of the package anyway).
"""

from __future__ import annotations

import copy
import importlib
import re
from pathlib import Path

import yaml

from .. import ROOT
from ..errors import ConfigError
from .schema import UNTYPED_STAGE_SCHEMAS, check_closed

__all__ = [
    "CONF_DIR",
    "RUN_PLANS",
    "SCHEMAS",
    "UNTYPED",
    "check",
    "compose",
    "group_options",
    "load",
    "plain",
    "register",
    "schemas_of",
]

#: The Hydra config directory of the checkout (``conf/``).
CONF_DIR = ROOT / "conf"
#: Structured-config schemas named in the configs' defaults lists: (module, class).
SCHEMAS = {
    "stppc_schema": ("stppc.config.schema", "StppcConfig"),
    "compare_schema": ("stppc.analysis.comparison", "CompareConfig"),
    "robustness_schema": ("stppc.analysis.robustness", "RobustnessConfig"),
    "tradeoff_schema": ("stppc.analysis.tradeoff", "TradeoffConfig"),
    "frontier_schema": ("stppc.analysis.frontier", "FrontierConfig"),
}
#: Config names whose root is a plain mapping: checked against these schemas (by name).
UNTYPED = ("figures", "report")


def schemas_of(name: str, conf_dir: Path = CONF_DIR, _seen=None) -> list[str]:
    """Names of the schemas (:data:`SCHEMAS`) that ``conf/<name>.yaml`` needs, following the
    primary configs its defaults list includes (``check`` -> ``compare``)."""
    seen = set() if _seen is None else _seen
    if name in seen:
        return []
    seen.add(name)
    path = Path(conf_dir) / f"{name}.yaml"
    if not path.is_file():
        return []
    doc = yaml.safe_load(path.read_text()) or {}
    out = []
    for entry in doc.get("defaults") or []:
        if not isinstance(entry, str):
            continue  # a group choice (plant: pendulum), not a config of its own
        if entry in SCHEMAS:
            out.append(entry)
        else:
            out += schemas_of(entry, conf_dir, seen)
    return out


def register(names=tuple(SCHEMAS)) -> None:
    """Register the schemas ``names`` with Hydra's ConfigStore and the ``${stppc_root:}``
    resolver (the repository root; the launcher configs put numba's cache there). Idempotent.
    The compare and robustness schemas live in modules that load numba; they are imported
    only when asked for."""
    # deferred: Hydra only inside a running Hydra app
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    store = ConfigStore.instance()
    for name in names:
        module, cls = SCHEMAS[name]
        store.store(name=name, node=getattr(importlib.import_module(module), cls))
    if not OmegaConf.has_resolver("stppc_root"):
        OmegaConf.register_new_resolver("stppc_root", lambda: str(ROOT))


def plain(cfg, schema=None) -> dict:
    """A composed config (``DictConfig``) as a resolved plain dict without the ``hydra`` node.

    Keys the schema does not declare (``+controller.gama=3``) and values that do not resolve
    (``solver.dt='${oops}'``, a missing ``???``) are bad input.

    Parameters
    ----------
    cfg : omegaconf.DictConfig
        A composed config.
    schema : type, optional
        Dataclass to check the keys against when the root is not structured
        (:func:`stppc.config.schema.check_closed`).

    Raises
    ------
    ConfigError
        Naming the key and its value.
    """
    # deferred: OmegaConf only for configs that come from Hydra
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    check_closed(cfg, schema)
    try:
        d = OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None) or "?"
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
        raise ConfigError(key, _raw(cfg, key), first) from None
    d.pop("hydra", None)
    return d


def _raw(cfg, key: str):
    """The unresolved value at a dotted key such as ``controller.c[1]`` (None if absent)."""
    # deferred: OmegaConf only for configs that come from Hydra
    from omegaconf import OmegaConf

    node = OmegaConf.to_container(cfg, resolve=False)
    for part in re.findall(r"[^.\[\]]+", key):
        try:
            node = node[int(part)] if isinstance(node, list) else node[part]
        except (KeyError, IndexError, ValueError, TypeError):
            return None
    return node


def compose(overrides=(), name: str = "config"):
    """``conf/<name>.yaml`` composed with ``overrides`` (a ``DictConfig`` without the
    ``hydra`` node), from any working directory and inside a running Hydra app as well (the
    app's global Hydra state is put back afterwards)."""
    # deferred: Hydra only inside a running Hydra app
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.initialize import get_gh_backup, restore_gh_from_backup

    register(schemas_of(name))
    backup = get_gh_backup()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR),
                                   job_name=name):
            return hydra_compose(config_name=name, overrides=list(overrides))
    finally:
        restore_gh_from_backup(backup)


def load(overrides=(), name: str = "config", out_dir=None, validate: bool = True) -> dict:
    """The validated plain config a stage runs with: ``conf/<name>.yaml`` plus ``overrides``.

    Parameters
    ----------
    overrides : sequence of str
        Hydra overrides as on the command line: ``["saturation.u_max=25", "aux=off"]``
        (``aux=off`` selects ``conf/aux/off.yaml``, which sets ``controller.aux``).
    name : str
        The config: ``config`` (simulate, ablate jobs), ``compare``, ``check``,
        ``robustness``, ``figures``, ``report``.
    out_dir : str or path, optional
        The value of ``out_dir``. Default: an ``out_dir=`` override if given, else None
        where the config takes Hydra's run directory (``${hydra:runtime.output_dir}``, which
        exists only inside a Hydra app) and the config's own value otherwise.
    validate : bool
        Build the problem(s) the config describes (:func:`stppc.config.scenario.build_problem`; for
        the compare configs every run of :func:`stppc.analysis.comparison.plan`).

    Returns
    -------
    dict
        The resolved config, as ``pipelines.<stage>`` passes it to its stage function.

    Raises
    ------
    stppc.errors.ConfigError
        Bad input: an unknown key, a value that does not resolve or that the problem refuses.
    """
    # deferred: OmegaConf only for configs that come from Hydra
    from omegaconf import OmegaConf, open_dict

    cfg = compose(overrides, name)
    with open_dict(cfg):
        if out_dir is not None:
            cfg.out_dir = str(out_dir)
        elif "out_dir" in cfg and "${hydra:" in str(
                OmegaConf.to_container(cfg, resolve=False).get("out_dir")):
            cfg.out_dir = None
    schema = None
    if name in UNTYPED:
        schema = UNTYPED_STAGE_SCHEMAS.get(name)
    d = plain(cfg, schema)
    if validate:
        check(d)
    return d


#: The runs a config of several runs describes: ``"variants"`` (the compare and check configs)
#: -> ``plan(cfg)`` returning the plain config of each run. Registered by the module that
#: plans them (:mod:`stppc.analysis.comparison`, which the compare schema's registration
#: imports), so that this layer does not import the analysis layer above it.
RUN_PLANS: dict = {}


def check(cfg: dict) -> None:
    """Build every problem a plain config describes (nothing for the figures and report
    configs, which simulate nothing); raises :class:`~stppc.errors.ConfigError`."""
    if "plant" not in cfg:
        return
    # deferred: the problem builder loads the engine (scipy.integrate, the kernels); only
    # validating a simulation config needs it
    from .scenario import build_problem

    if "baseline" not in cfg:
        build_problem(cfg)
        return
    if "variants" in cfg and "variants" in RUN_PLANS:  # compare, check: every run, as the
        for run_cfg in RUN_PLANS["variants"](cfg):     # stage runs them
            build_problem(run_cfg)
        return
    sim = {k: copy.deepcopy(v) for k, v in cfg.items()
           if k not in ("baseline", "claims", "robustness", "tradeoff")}
    build_problem(sim)
    build_problem({**sim, "controller": copy.deepcopy(cfg["baseline"])})


def group_options(group: str, conf_dir: Path = CONF_DIR) -> dict[str, dict]:
    """What each option of the config group ``group`` sets, as flat ``{dotted key: value}``
    mappings: ``group_options("aux") == {"off": {"controller.aux": False}, "on": {...}}``.

    A group file sets keys below its package: the group's name unless its header says
    otherwise (``# @package _global_``: the root). Its defaults list and values that
    interpolate (``${...}``) are left out. Reads the YAML files only (no Hydra)."""
    # deferred: OmegaConf only for configs that come from Hydra
    from omegaconf import OmegaConf

    out = {}
    folder = Path(conf_dir) / group
    if not folder.is_dir():
        return out
    for path in sorted(folder.glob("*.yaml")):
        text = path.read_text()
        m = re.search(r"^#\s*@package\s+(\S+)", text, flags=re.MULTILINE)
        package = m.group(1) if m else group.replace("/", ".")
        prefix = "" if package == "_global_" else package.removeprefix("_global_.") + "."
        doc = OmegaConf.to_container(OmegaConf.load(path), resolve=False) or {}
        doc.pop("defaults", None)
        values = {}
        _flat(doc, prefix, values)
        out[path.stem] = values
    return out


def _flat(node: dict, prefix: str, out: dict) -> None:
    for key, value in node.items():
        if isinstance(value, dict) and value:
            _flat(value, f"{prefix}{key}.", out)
        elif not (isinstance(value, str) and "${" in value):
            out[f"{prefix}{key}"] = value
