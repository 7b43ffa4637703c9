"""The robustness stage's sensitivity figure: its table in, a matplotlib Figure out.

Presentation only, like :mod:`stppc.viz.figures` (so outside the code fingerprint: restyling it
recomputes no stage); the report draws it from ``sensitivity.parquet``
(:func:`stppc.analysis.robustness.sensitivity`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..analysis.robustness import CONTROLLERS, deciders

__all__ = ["NEAR_ZERO", "decision_table", "sensitivity_figure", "shown_index"]

#: The text of an index whose interval reaches 0 (or that is negative): not told from 0.
NEAR_ZERO = "≈0"


def _pct(f: float) -> str:
    return f"{100 * f:.0f} %" if f == 0 or 0.01 <= f <= 0.99 or f == 1 else f"{100 * f:.1f} %"


def shown_index(sens: pd.DataFrame) -> pd.Series:
    """The first-order index as the figure colours it: NaN (grey, shown as :data:`NEAR_ZERO`)
    where its interval reaches 0 or the estimate is not positive (RBD-FAST's bias correction
    makes an index near 0 slightly negative), else the estimate."""
    fo = sens["first_order"].astype(float)
    low = (sens["first_order_low"].astype(float) if "first_order_low" in sens
           else pd.Series(np.nan, index=sens.index))
    near0 = (fo <= 0) | (low.notna() & (low <= 0))
    return fo.where(~near0)


def _index_text(r) -> str:
    lo, hi = r.get("first_order_low", np.nan), r.get("first_order_high", np.nan)
    iv = f" [{lo:.2f}, {hi:.2f}]" if np.isfinite(lo) and np.isfinite(hi) else ""
    return f"{r['first_order']:.2f}{iv}"


def decision_table(sens: pd.DataFrame) -> pd.DataFrame:
    """One narrow row per claim and controller for the report: the fraction holding, the
    deciding parameter (name, register entry and config key) or a sentence saying why none
    decides, and the index of rank 1 with its interval and estimator."""
    rows = []
    for r in deciders(sens).to_dict("records"):
        f, mi = r["fraction"], r.get("min_index", np.nan)
        thr = f"{mi:g}" if np.isfinite(mi) else "the threshold"
        est = f" ({r['estimator']})" if isinstance(r.get("estimator"), str) else ""
        if f == 1:
            what, index = "always holds: nothing to explain", ""
        elif f == 0:
            what, index = "never holds: nothing to explain", ""
        elif isinstance(r["decides"], str):
            key = f": {r['key']}" if isinstance(r.get("key"), str) else ""
            what = f"{r['decides']} ({r['register']}{key})"
            index = f"{_index_text(r)}{est}"
        elif np.isfinite(mi) and r.get("first_order_low", np.nan) >= mi:
            what = (f"none: the largest index's interval is above {thr}, the binned "
                    "cross-check is not")
            index = f"largest: {r['top_parameter']} {_index_text(r)}{est}"
        else:
            what = f"none: no parameter's index interval is above {thr}"
            index = ("" if not isinstance(r["top_parameter"], str) else
                     f"largest: {r['top_parameter']} {_index_text(r)}{est}")
        rows.append({"claim": int(r["claim"]), "controller": r["controller"],
                     "fraction holding": _pct(f), "deciding parameter": what,
                     "first-order index [interval]": index})
    return pd.DataFrame(rows)


def sensitivity_figure(sens: pd.DataFrame, controllers=CONTROLLERS):
    """Sensitivity of the claims to the unknowns, two panels per controller, one above the
    other. First: the first-order index of the outcome (holds or not), claims by parameters,
    the deciding parameter framed; an index whose interval reaches 0 (or is not positive) is
    grey and reads :data:`NEAR_ZERO` (:func:`shown_index`), so every number shown lies on the
    colour bar, which runs from 0 to the largest number shown. Second: Spearman's rho between each parameter and the
    claim's measured value (which way and how strongly a parameter moves it, also for claims
    that always or never hold).

    Parameters
    ----------
    sens : pandas.DataFrame
        The sensitivity table (``sensitivity.parquet``); its ``kind == "main"`` rows are drawn.
    controllers : sequence of str
        The controllers to draw, in this order, those without rows left out.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (no file output, no pyplot state).
    """
    # deferred: matplotlib takes ~2 s to load; only drawing needs it
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    sens = sens[sens["kind"] == "main"]
    ctrls = [c for c in controllers if (sens["controller"] == c).any()]
    pnames = list(dict.fromkeys(sens["parameter"]))
    fig = Figure(figsize=(2.6 + 0.5 * len(pnames), 0.8 + 4.2 * len(ctrls)),
                 constrained_layout=True)
    axes = fig.subplots(2 * len(ctrls), 1, squeeze=False)[:, 0].reshape(len(ctrls), 2)
    sens = sens.assign(shown=shown_index(sens))
    top = np.nanmax(sens["shown"].to_numpy(float), initial=0.0)
    vmax = max(0.25, min(1.0, top))
    for row, ctrl in enumerate(ctrls):
        d = sens[sens["controller"] == ctrl]
        claims_ = sorted(d["claim"].unique())
        frac = d.groupby("claim")["fraction"].first()
        for col, (field_, cmap, lo, hi) in enumerate((("shown", "viridis", 0.0, vmax),
                                                      ("value_rho", "RdBu_r", -1.0, 1.0))):
            ax = axes[row, col]
            mat = np.full((len(claims_), len(pnames)), np.nan)
            est = mat.copy()  # the estimate: finite where an index exists, shown or not
            for _, r in d.iterrows():
                mat[claims_.index(r["claim"]), pnames.index(r["parameter"])] = r[field_]
                est[claims_.index(r["claim"]), pnames.index(r["parameter"])] = r["first_order"]
            cm = matplotlib.colormaps[cmap].with_extremes(bad="0.85")
            im = ax.imshow(mat, vmin=lo, vmax=hi, cmap=cm, aspect="auto")
            fig.colorbar(im, ax=ax, shrink=0.9, pad=0.01,
                         label="first-order index" if col == 0 else "rho")
            for i, c in enumerate(claims_):
                for j in range(len(pnames)):
                    v = mat[i, j]
                    if np.isfinite(v):
                        dark = (v < 0.5 * vmax) if col == 0 else abs(v) > 0.6
                        ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=6,
                                color="white" if dark else "black")
                    elif col == 0 and np.isfinite(est[i, j]):
                        ax.text(j, i, NEAR_ZERO, ha="center", va="center", fontsize=6,
                                color="0.35")
                dec = d[(d["claim"] == c) & d["decides"]]
                if col == 0 and not dec.empty:
                    j = pnames.index(dec["parameter"].iloc[0])
                    ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=1.8,
                                           edgecolor="red"))
            ax.set_yticks(range(len(claims_)),
                          [f"claim {c} ({_pct(frac[c])} hold)" for c in claims_]
                          if col == 0 else [f"claim {c}" for c in claims_])
            ax.set_xticks(range(len(pnames)), pnames, rotation=60, ha="right", fontsize=7)
            ax.set_title(f"{ctrl}: " + ("first-order index of the outcome (framed: decides; "
                                        f"grey {NEAR_ZERO}: interval reaches 0)"
                                        if col == 0 else
                                        "Spearman rho with the measured value"), fontsize=9)
    return fig
