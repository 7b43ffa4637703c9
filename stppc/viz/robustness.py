"""The robustness stage's sensitivity figure: its table in, a matplotlib Figure out.

Presentation only, like :mod:`stppc.viz.figures` (so outside the code fingerprint: restyling it
recomputes no stage); the report draws it from ``sensitivity.parquet``
(:func:`stppc.analysis.robustness.sensitivity`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..analysis.robustness import CONTROLLERS

__all__ = ["sensitivity_figure"]


def _pct(f: float) -> str:
    return f"{100 * f:.0f} %" if f == 0 or 0.01 <= f <= 0.99 or f == 1 else f"{100 * f:.1f} %"


def sensitivity_figure(sens: pd.DataFrame, controllers=CONTROLLERS):
    """Sensitivity of the claims to the unknowns, two panels per controller, one above the
    other. First: the first-order index of the outcome (holds or not), claims by parameters,
    the deciding parameter framed. Second: Spearman's rho between each parameter and the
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
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    sens = sens[sens["kind"] == "main"]
    ctrls = [c for c in controllers if (sens["controller"] == c).any()]
    pnames = list(dict.fromkeys(sens["parameter"]))
    fig = Figure(figsize=(2.6 + 0.5 * len(pnames), 0.8 + 4.2 * len(ctrls)),
                 constrained_layout=True)
    axes = fig.subplots(2 * len(ctrls), 1, squeeze=False)[:, 0].reshape(len(ctrls), 2)
    top = np.nanmax(sens["first_order"].to_numpy(float), initial=0.0)
    vmax = max(0.25, min(1.0, top))
    for row, ctrl in enumerate(ctrls):
        d = sens[sens["controller"] == ctrl]
        claims_ = sorted(d["claim"].unique())
        frac = d.groupby("claim")["fraction"].first()
        for col, (field_, cmap, lo, hi) in enumerate((("first_order", "viridis", 0.0, vmax),
                                                      ("value_rho", "RdBu_r", -1.0, 1.0))):
            ax = axes[row, col]
            mat = np.full((len(claims_), len(pnames)), np.nan)
            for _, r in d.iterrows():
                mat[claims_.index(r["claim"]), pnames.index(r["parameter"])] = r[field_]
            shown = np.clip(mat, 0.0, None) if col == 0 else mat
            im = ax.imshow(shown, vmin=lo, vmax=hi, cmap=cmap, aspect="auto")
            fig.colorbar(im, ax=ax, shrink=0.9, pad=0.01,
                         label="first-order index" if col == 0 else "rho")
            for i, c in enumerate(claims_):
                for j in range(len(pnames)):
                    v = mat[i, j]
                    if np.isfinite(v):
                        dark = (v < 0.5 * vmax) if col == 0 else abs(v) > 0.6
                        ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=6,
                                color="white" if dark else "black")
                dec = d[(d["claim"] == c) & d["decides"]]
                if col == 0 and not dec.empty:
                    j = pnames.index(dec["parameter"].iloc[0])
                    ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=1.8,
                                           edgecolor="red"))
            ax.set_yticks(range(len(claims_)),
                          [f"claim {c} ({_pct(frac[c])} hold)" for c in claims_]
                          if col == 0 else [f"claim {c}" for c in claims_])
            ax.set_xticks(range(len(pnames)), pnames, rotation=60, ha="right", fontsize=7)
            ax.set_title(f"{ctrl}: " + ("first-order index of the outcome (framed: decides)"
                                        if col == 0 else
                                        "Spearman rho with the measured value"), fontsize=9)
    return fig
