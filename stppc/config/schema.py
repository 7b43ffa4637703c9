"""Structured-config schemas (plain dataclasses; ``pipelines`` registers them with Hydra's
ConfigStore) and :func:`check_closed`, which refuses keys a schema does not declare. Field
defaults are the paper scenario's values; the assumptions among them are listed in
``reports/reconstruction.md``."""

from __future__ import annotations

import dataclasses
import difflib
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from ..errors import ConfigError

__all__ = [
    "UNTYPED_STAGE_SCHEMAS",
    "ControllerConfig",
    "DisturbanceConfig",
    "FiguresConfig",
    "LeaderConfig",
    "PlantConfig",
    "ReportConfig",
    "SaturationConfig",
    "ScenarioConfig",
    "SolverConfig",
    "StppcConfig",
    "TopologyConfig",
    "check_closed",
]


@dataclass
class PlantConfig:
    """Follower dynamics. ``kind=pendulum``: Section 4 inverted pendulum (n = 2);
    ``kind=chain``: eq. (1) with ``h_j = k_sin_j sin(x_1) + k_lin_j x_j + k_cub_j x_j^3``."""

    kind: str = "pendulum"
    order: int = 2
    mass: float = 1.0  # m [kg]
    gravity: float = 9.81  # g [m/s^2]
    length: float = 1.0  # l [m]
    inertia: float = 1.0  # J [kg m^2]
    friction: float = 25.0  # tau_f [N m s/rad]
    k_sin: list = field(default_factory=lambda: [0.0, 0.0])
    k_lin: list = field(default_factory=lambda: [0.0, 0.0])
    k_cub: list = field(default_factory=lambda: [0.0, 0.0])
    input_gain: float = 1.0


@dataclass
class TopologyConfig:
    """Graph of the N followers and the leader (Section 2.1). ``kind``:

    * ``edges``: ``edges`` = [receiver i, sender j, a_ij] (1-based integer ids, each pair once,
      no self-loops, a_ij > 0) and ``pins`` = [b_1, ..., b_N].
    * ``ring``: a directed ring: the leader pins follower 1 (b_1 = 1), follower i+1 receives
      follower i (i = 1..N-1) and follower 1 receives follower N (the closing edge N -> 1), unit
      weights: every follower has one neighbour. Plus ``n_chords`` random extra edges.
    * ``chain_chords``: the leader pins follower 1, follower i+1 receives follower i, no
      closing edge, plus ``n_chords`` random extra edges (a scalable test topology).

    For the generated kinds, ``n_agents`` sets N, ``n_chords`` chords (distinct pairs i != j
    that are not yet edges, at most N(N-1) minus the base edges) are drawn with
    ``numpy.random.default_rng(seed)``, and ``edges``/``pins`` are ignored. Every graph needs a
    directed spanning tree rooted at the leader (Lemma 1); see ``stppc.model.graph``."""

    kind: str = "edges"
    n_agents: int = 3
    edges: list = field(default_factory=lambda: [[2, 1, 1.0], [3, 2, 1.0]])
    pins: list = field(default_factory=lambda: [1.0, 0.0, 1.0])
    n_chords: int = 0
    seed: int = 0


@dataclass
class LeaderConfig:
    """The leader y_0 (:mod:`stppc.model.leader`): ``kind=sine`` (default, Section 4),
    ``amplitude sin(omega t + phase) + offset``; ``kind=sines``, the sum over ``terms`` (1 to 4
    of {amplitude, omega, phase}) plus ``offset``; ``kind=smooth_step``, ``offset + height
    (1 + tanh((t - t_step) / tau)) / 2``."""
    kind: str = "sine"
    amplitude: float = 1.5
    omega: float = 0.5
    phase: float = 0.0
    offset: float = 0.0
    terms: list = field(default_factory=list)
    height: float = 1.0
    t_step: float = 5.0
    tau: float = 1.0


@dataclass
class DisturbanceConfig:
    """``components``: list of {agent (int or 'all'), j (1..n), kind (sine|step|pulse),
    amplitude, omega, phase, t_on, t_off}."""

    components: list = field(default_factory=list)


@dataclass
class SaturationConfig:
    """Asymmetric limits of eq. (2); a scalar or one value per agent."""

    u_min: Any = -20.0
    u_max: Any = 17.5


def _controller_config() -> type:
    """The ``controller`` schema: the fields of every design's schema
    (:attr:`stppc.designs.base.Design.schema`), in registry order; a key two designs declare
    is an error (a key means one thing)."""
    # deferred: the designs load numba, which composing a figures or report config does not need
    from ..designs import REGISTRY

    fields, owner = [], {}
    for design in REGISTRY:
        if design.schema is None:
            continue
        hints = typing.get_type_hints(design.schema)
        for f in dataclasses.fields(design.schema):
            if f.name in owner:
                raise TypeError(f"controller.{f.name} is declared by both {owner[f.name]} and "
                                f"{design.name}")
            owner[f.name] = design.name
            fields.append((f.name, hints[f.name],
                           field(default=f.default, default_factory=f.default_factory)))
    doc = ("Gains, bounds and switches of a controller design (``conf/controller``): the "
           "shared keys (:class:`stppc.designs.stppc.StppcConfig`) and each design's own ("
           + ", ".join(f"{d.name}: :class:`{d.schema.__module__}.{d.schema.__qualname__}`"
                       for d in REGISTRY[1:] if d.schema is not None) + ").")
    return dataclasses.make_dataclass("ControllerConfig", fields,
                                      namespace={"__doc__": doc, "__module__": __name__})


@dataclass
class SolverConfig:
    """The integrator, its step and the sampling of the outputs."""
    name: str = "rk4"
    dt: float = 1.0e-3
    sample_dt: float = 1.0e-3
    t_end: float = 20.0
    method: str = "LSODA"
    rtol: float = 1.0e-8
    atol: float = 1.0e-10
    max_step: float = 0.01


@dataclass
class ScenarioConfig:
    """``initial_states``: x_i(0), one list of n states per follower (Section 4 gives the
    three below), or a rule for any N and n: ``spread`` or ``spread:<seed>``
    (``stppc.config.scenario.spread_initial_states``: the paper's states in turn, jittered after the
    third follower). Typed ``Any`` so that it takes a list or a rule's name."""

    name: str = "paper"
    initial_states: Any = field(default_factory=lambda: [[0.9, 0.1], [0.8, 0.1], [0.95, 0.05]])


def _stppc_config() -> type:
    """The simulation config schema, built once :data:`ControllerConfig` is."""
    controller_config = globals().get("ControllerConfig") or __getattr__("ControllerConfig")

    @dataclass
    class StppcConfig:
        """The simulation config of one closed loop (``conf/config.yaml``)."""
        plant: PlantConfig = field(default_factory=PlantConfig)
        topology: TopologyConfig = field(default_factory=TopologyConfig)
        leader: LeaderConfig = field(default_factory=LeaderConfig)
        disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
        saturation: SaturationConfig = field(default_factory=SaturationConfig)
        controller: ControllerConfig = field(  # noqa: F821  (a module global once built)
            default_factory=controller_config)
        solver: SolverConfig = field(default_factory=SolverConfig)
        scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
        out_dir: Optional[str] = None  # noqa: UP045 (OmegaConf reads typing.Optional, not X | None)
        force: bool = False
        #: run even when the preflight estimate (memory, disk, steps, time) exceeds the machine
        force_size: bool = False
        #: refuse work estimated to take longer than this many hours (stppc.engine.preflight)
        max_hours: float = 6.0

    StppcConfig.__qualname__ = "StppcConfig"
    return StppcConfig


#: The ``controller`` schema and the simulation config's, built on first use
#: (:func:`_controller_config`, module ``__getattr__``): they come from the design registry,
#: whose modules load numba, which the figures and report stages do not need.
ControllerConfig: type
StppcConfig: type
_BUILDERS = {"ControllerConfig": _controller_config, "StppcConfig": _stppc_config}


def __getattr__(name: str):
    if name in _BUILDERS:
        value = globals()[name] = _BUILDERS[name]()
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass
class FiguresConfig:
    """Keys of ``conf/figures.yaml`` (the figures stage). Its config is not structured (the
    root is a plain mapping), so only :func:`check_closed` reads this schema."""

    results: str = "results/paper"
    out_dir: str = "reports/build/figures"
    dpi: int = 200
    formats: list = field(default_factory=lambda: ["png", "pdf"])
    force: bool = False


@dataclass
class ReportConfig:
    """Keys of ``conf/report.yaml`` (the report stage); as :class:`FiguresConfig`."""

    results: str = "results/paper"
    figures: str = "reports/build/figures"
    # the repository's files wherever the command is started (resolver registered by
    # pipelines.common: the repository root)
    notebook: str = "${stppc_root:}/reports/report_notebook.py"
    reconstruction: str = "${stppc_root:}/reports/reconstruction.md"
    bench: str = "${stppc_root:}/results/bench.parquet"
    out: str = "reports/build/report.html"
    timeout: int = 600
    force: bool = False


#: Schemas of the stage configs whose root is a plain mapping, by Hydra config name.
UNTYPED_STAGE_SCHEMAS = {"figures": FiguresConfig, "report": ReportConfig}


def check_closed(cfg, schema=None) -> None:
    """Refuse a key that the config's schema does not declare.

    Hydra applies ``+key=value`` and ``++key=value`` with OmegaConf's ``force_add``, which
    lifts struct mode on the parent node for the assignment, and a structured (dataclass)
    node accepts any key while struct is off. So ``+controller.gama=3`` composes: the typo
    would be ignored by every stage and still change the config hash. The schema cannot
    refuse it during composition; this check, run on the composed config, does. Fields whose
    type is not a dataclass (``dict``, ``list``, ``Any``, such as ``robustness.parameters``)
    are free-form and not looked into; the ``hydra`` node is Hydra's own.

    Parameters
    ----------
    cfg : omegaconf.DictConfig or dict
        A composed config.
    schema : type, optional
        Its schema (a dataclass). Default: the structured config's own type; for a plain root,
        the schema of its Hydra config name (``hydra.job.config_name``) in
        :data:`UNTYPED_STAGE_SCHEMAS`; none found: nothing is checked.

    Raises
    ------
    ConfigError
        Naming the first unknown key (``controller.gama``) and its value.
    """
    # deferred: OmegaConf only for configs that come from Hydra
    from omegaconf import DictConfig, OmegaConf

    data = cfg
    if isinstance(cfg, DictConfig):
        data = OmegaConf.to_container(cfg, resolve=False)
        if schema is None:
            own = OmegaConf.get_type(cfg)
            schema = own if dataclasses.is_dataclass(own) else _untyped_schema(cfg, data)
    if schema is not None:
        _check_fields(data, schema, "")


def _untyped_schema(cfg, data: dict):
    """The :data:`UNTYPED_STAGE_SCHEMAS` entry of a plain root: by its Hydra config name (the
    ``hydra`` node, or in a task, where Hydra has removed it, the job's), used only if the
    config has every field of that schema (so a name left from another job never applies)."""
    # deferred: OmegaConf only for configs that come from Hydra
    from omegaconf import OmegaConf

    name = OmegaConf.select(cfg, "hydra.job.config_name", default=None)
    if name is None:
        try:
            # deferred: Hydra only inside a running Hydra app
            from hydra.core.hydra_config import HydraConfig

            name = HydraConfig.get().job.config_name
        except (ImportError, ValueError):
            return None
    schema = UNTYPED_STAGE_SCHEMAS.get(name)
    if schema is None or not {f.name for f in dataclasses.fields(schema)} <= set(data):
        return None
    return schema


def _check_fields(data: dict, schema: type, prefix: str) -> None:
    names = [f.name for f in dataclasses.fields(schema)]
    types = typing.get_type_hints(schema)
    for key, value in data.items():
        if not prefix and key == "hydra":
            continue
        dotted = f"{prefix}{key}"
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f"; did you mean {prefix}{close[0]}?" if close else ""
            raise ConfigError(dotted, value, f"unknown key {dotted}: not a field of "
                              f"{schema.__module__}.{schema.__qualname__}{hint}")
        sub = types.get(key)
        if dataclasses.is_dataclass(sub) and isinstance(value, dict):
            _check_fields(value, sub, f"{dotted}.")
