"""Classical anti-windup auxiliary system, ``controller=awbs`` (benchmark design, not part of
the reproduced paper).

Chen, Ge and Ren, "Robust tracking control of uncertain MIMO nonlinear systems with input
saturation", Automatica 47(3), 2011: an auxiliary state lambda driven by the saturation error
``Delta u = u - v`` compensates the last error coordinate. ``awbs`` keeps the STPPC
backstepping, DSC filters, observer and adaptive laws (eqs. 18-22, 40, 41, 56, 57, 71, 72) with
FIXED bounds ``P_l = P_u = F(t)`` (no auxiliary system of eq. 9) and uses

* the last coordinate ``Q_n = x_n - w_{n,f} - lambda`` (lambda in the place of ``U_n - L_n``
  of eq. 21), in the control law (71) and the adaptive law (72);
* ``lambda' = -c_lambda lambda - (|z_n Delta u| + Delta u^2 / 2) lambda / lambda^2 + Delta u``
  for ``|lambda| >= mu``, ``0`` otherwise (:func:`compensator_rate`, form ``published``), with
  the uncompensated ``z_n = x_n - w_{n,f}``, ``lambda(0) = 0``.

As published, ``lambda lambda' <= -(c_lambda - 1/2) lambda^2 - |z_n Delta u| < 0`` outside the
ball ``|lambda| < mu`` and ``lambda' = 0`` inside it, so from ``lambda(0) = 0`` lambda never
moves and awbs is STPPC with fixed bounds (``aux=off``). The form ``linear``,
``lambda' = -c_lambda lambda + Delta u`` everywhere, is the same system without its
normalising term: the classical linear anti-windup filter, which does act. See
reports/reconstruction.md ("Benchmark design awbs").
"""

from __future__ import annotations

from dataclasses import dataclass

from numba import njit

from ..errors import ConfigError
from . import keys
from .base import Design

__all__ = ["DESIGN", "LAMBDA_FORMS", "AwbsConfig", "build_arrays", "compensator_rate"]

#: Forms of the auxiliary system (``controller.lambda_form``).
LAMBDA_FORMS = {"published": 0, "linear": 1}


@njit(cache=True)
def compensator_rate(lam, z_n, du, c_lam, mu, form):
    """Rate of the auxiliary state lambda (Chen, Ge and Ren 2011, the auxiliary design system).

    Parameters
    ----------
    lam : float
        lambda.
    z_n : float
        Uncompensated last error ``x_n - w_{n,f}``.
    du : float
        Saturation error ``Delta u = u - v``.
    c_lam, mu : float
        c_lambda > 1/2 and the radius mu > 0 of the ball where the published form stops.
    form : int
        0 ``published``: ``-c lambda - (|z_n du| + du^2/2) lambda / lambda^2 + du`` for
        ``|lambda| >= mu``, 0 otherwise; 1 ``linear``: ``-c lambda + du``.
    """
    if form == 1:
        return -c_lam * lam + du
    if abs(lam) < mu:
        return 0.0
    return -c_lam * lam - (abs(z_n * du) + 0.5 * du * du) / (lam * lam) * lam + du


@dataclass
class AwbsConfig:
    """awbs's keys of ``controller`` (defaults = conf/controller/awbs.yaml): the auxiliary
    system of Chen, Ge and Ren (2011) and its form (published | linear)."""

    c_lambda: float = 1.0
    mu: float = 0.01
    lambda_form: str = "published"


def build_arrays(ctl: dict, ctx) -> None:
    """Validate the awbs keys and set its kernel columns: ``c_lambda`` > 1/2 (Chen-Ge-Ren's
    condition, which makes lambda lambda' < 0 outside the ball), ``mu`` > 0 and
    ``lambda_form``; the bounds are fixed (``aux`` false)."""
    keys.require_off(ctl, "awbs", ("aux",),
                     "awbs keeps the bounds fixed (P_l = P_u = F) and compensates the "
                     "saturation with the auxiliary state lambda of Chen-Ge-Ren instead of "
                     "eq. (9)")
    c_lam = keys.number("controller.c_lambda", ctl.get("c_lambda"), positive=True)
    if not c_lam > 0.5:
        raise ConfigError("controller.c_lambda", ctl.get("c_lambda"),
                          "must be > 1/2 (Chen, Ge and Ren 2011: lambda lambda' <= "
                          "-(c_lambda - 1/2) lambda^2 - |z_n Delta u|)")
    ctx.scen("c_lambda", c_lam)
    ctx.scen("mu", keys.number("controller.mu", ctl.get("mu"), positive=True))
    ctx.flag("lambda_form", keys.choice("controller.lambda_form", ctl.get("lambda_form"),
                                        LAMBDA_FORMS))


#: The registry record (:mod:`stppc.designs`).
DESIGN = Design(
    name="awbs",
    code=4,
    summary="STPPC with fixed bounds and the anti-windup auxiliary system of Chen-Ge-Ren",
    switches={"name": "awbs", "aux": False},
    readings=(("lambda_form", "linear"),),
    schema=AwbsConfig,
    scen=("c_lambda", "mu"),
    flags=("lambda_form",),
    build=build_arrays,
    paper_bound=True,
)
