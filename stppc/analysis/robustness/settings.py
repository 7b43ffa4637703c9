"""Settings of the robustness stage: constants, its config schema and the settings and thresholds read from a config.

Part of :mod:`stppc.analysis.robustness`."""

from __future__ import annotations

from dataclasses import dataclass, field

from ...config.schema import ControllerConfig, StppcConfig
from .. import claims as claimsmod
from ..comparison import (
    DESIGN_MAIN_RUNS,
)

__all__ = [
    "CALIBRATED",
    "CI_METHODS",
    "CLAIM_IDS",
    "CONTROLLERS",
    "DEFAULT",
    "DESIGN_OF_ROLE",
    "DESIGN_OUTCOMES",
    "EXTRA_KEYS",
    "KINDS",
    "ROLES",
    "SCALES",
    "SOBOL",
    "CalibrationSettings",
    "RobustnessConfig",
    "RobustnessSettings",
]


CONTROLLERS = ("stppc", "ptftc")
CLAIM_IDS = (1, 2, 3, 4, 5, 6, 7)
KINDS = ("uniform", "loguniform", "choice")
SCALES = ("torque_demand",)
CI_METHODS = {"wilson": "wilson", "exact": "exact", "clopper-pearson": "exact"}
#: Config nodes that are not part of a simulation config.
EXTRA_KEYS = ("baseline", "claims", "robustness")
#: Design labels in ``samples``.
SOBOL, DEFAULT, CALIBRATED = "sobol", "default", "calibrated"
#: The three runs of a design point.
ROLES = ("stppc", "baseline", "baseline_unsat")
#: The benchmark designs and the run of a point that is each one's (the other designs' runs
#: are :attr:`Point.designs`, by label).
DESIGN_OF_ROLE = {DESIGN_MAIN_RUNS["stppc"]: "stppc", "baseline": "ptftc"}
#: Outcomes of ``robustness_designs.parquet`` (fractions of the Sobol points).
DESIGN_OUTCOMES = ("completes", "inside_bounds", "converged")


# ----------------------------------------------------------------------------- config schema
@dataclass
class CalibrationSettings:
    """Settings of the calibration against the paper's figures (``robustness.calibration``)."""
    top: int = 16
    maxiter: int = 20
    good_fit: float = 1.0
    time_scale_s: float = 1.0
    entry_scale_s: float = 0.56
    failure_penalty: float = 100.0


@dataclass
class RobustnessSettings:
    """The ``robustness`` node (``conf/robustness.yaml`` documents every field)."""

    samples: int = 512
    seed: int = 20250816
    chunk: int = 32
    sample_dt: float = 0.01
    refine_dt: float | None = 0.001
    check_sample_dts: list = field(default_factory=lambda: [0.001, 0.01])
    check_samples: int = 32
    confidence: float = 0.95
    ci_method: str = "wilson"
    bins: int = 8
    min_index: float = 0.05
    resamples: int = 200
    harmonics: int = 10
    point_mass_inertia: bool = True
    calibration: CalibrationSettings = field(default_factory=CalibrationSettings)
    parameters: dict = field(default_factory=dict)
    not_sampled: dict = field(default_factory=dict)


@dataclass
class RobustnessConfig(StppcConfig):
    """Schema of the robustness stage: the simulation config (its ``controller`` is STPPC),
    the baseline's controller, the claim thresholds and the sweep settings."""

    baseline: ControllerConfig = field(default_factory=ControllerConfig)  # conf: ptftc
    claims: claimsmod.Thresholds = field(default_factory=claimsmod.Thresholds)
    robustness: RobustnessSettings = field(default_factory=RobustnessSettings)


