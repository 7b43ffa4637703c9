"""The paper's design, ``controller=stppc``: the saturation-tolerant prescribed performance
controller of Section 3 (its equations are the model's: :mod:`stppc.model.performance`,
:mod:`~stppc.model.auxiliary`, :mod:`~stppc.model.observer`, :mod:`~stppc.model.controller`).

Its keys are the ones every design shares (the backstepping, DSC filter, observer, adaptive law
and bound of the level 1), so its schema is the base of
:class:`stppc.config.schema.ControllerConfig`; the switches select the alternative readings of
the garbled equations listed in reports/reconstruction.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .base import Design

__all__ = ["DESIGN", "StppcConfig"]


@dataclass
class StppcConfig:
    """Gains, bounds and switches of ``controller`` shared by every design (defaults =
    conf/controller/stppc.yaml, the paper's Section 4)."""

    name: str = "stppc"
    c: list = field(default_factory=lambda: [52.0, 58.0])
    gamma: list = field(default_factory=lambda: [13.0, 17.0])
    sigma: list = field(default_factory=lambda: [13.0, 24.0])
    r: list = field(default_factory=lambda: [1.0, 1.0])
    k_d: list = field(default_factory=lambda: [30.0, 50.0])
    b_l: list = field(default_factory=lambda: [0.5, 0.5])
    b_u: list = field(default_factory=lambda: [0.5, 0.5])
    theta0: list = field(default_factory=lambda: [0.0, 0.0])
    tau: float = 0.002
    beta: float = 1.0
    F_0: float = 5.0
    F_inf: float = 0.05
    T_a: float = 0.56
    T_b: float = 3.0
    a_F: float = 5.0
    T_t: float = 5.0
    F_form: str = "paper"
    observer: bool = True
    aux: bool = True
    shift: bool = True
    aux_top: str = "algebraic"
    observer_base: str = "state"
    theta_placement: str = "divided"
    adaptive_form: str = "sigma_outside"


#: The registry record (:mod:`stppc.designs`): the compare stage's main run.
DESIGN = Design(
    name="stppc",
    code=0,
    summary="the paper's saturation-tolerant prescribed performance control",
    main_run="stppc",
    schema=StppcConfig,
    paper_bound=True,
)
