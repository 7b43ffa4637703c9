"""The figures stage (``python -m pipelines.figures``): the paper's eight figures from the tables.

Reads the parquet tables (and run records) of the simulate and compare stages under
``results`` and never simulates; draws the paper's eight figures with :mod:`stppc.viz.figures`
and writes each as PNG (``dpi`` from 150 to 1200, :data:`MAX_DPI`; each figure at most
16384 pixels a side, :data:`stppc.viz.figures.MAX_SIDE_PX`) and PDF into ``out_dir`` (default
``reports/build/figures``), plus extras (claim ledger, ablation metrics, the benchmark of
saturation-handling designs: ``extra_designs_tracking`` from the compare stage's
``designs.parquet`` and ``design_trajectories.parquet``, ``extra_designs_rms`` from the
robustness stage's ``robustness_design_points.parquet``, of the run
:func:`stppc.store.commit.robustness_run` picks: ``robustness_full/`` when anything is there,
else ``robustness/``; ``extra_tradeoff`` from the tradeoff stage's ``tradeoff.parquet``, of
``tradeoff_full/`` or ``tradeoff/`` by the same rule; ``extra_frontier`` from the frontier stage's ``frontier_curves.parquet``
and ``frontier_margins.parquet``, of :func:`stppc.store.commit.frontier_run`: ``frontier_full/``
when anything is there, else ``frontier/``) when those tables exist. A figure whose input table is missing is not drawn and is listed under ``missing`` in
``out_dir/run.json``. Every input is read through the store's verified-read path
(:func:`stppc.store.commit.read_table`): an input run that is there but does not verify stops the
stage with one line naming the file and why (exit 1), and nothing is drawn.

The stage is keyed by :func:`stppc.store.derived.stage_key`: the sha256 of its input files, its own code (and
style file), its parameters and the plotting packages' versions. With an unchanged key and
intact files it returns the previous record and writes nothing.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .. import ROOT
from ..errors import ConfigError
from ..store import commit as store
from ..store import tracking
from ..store.derived import cached_record, file_digest, stage_key

__all__ = ["CODE", "FORMATS", "INPUTS", "MAX_DPI", "MIN_DPI", "NEEDS", "PAPER_FIGURES",
           "available", "baseline_singularity", "damage_error", "damaged_inputs", "draw",
           "figures_stage", "input_paths", "input_problems", "run_states", "validate"]

CODE = ("stppc/viz/figures.py", "stppc/viz/style/stppc.mplstyle", "stppc/stages/figures.py",
        "stppc/store/derived.py")
PLOT_PACKAGES = ("matplotlib", "networkx")
PAPER_FIGURES = tuple(f"fig{k}" for k in range(1, 9))
FORMATS = ("png", "pdf", "svg")
MIN_DPI = 150
#: Largest accepted ``dpi`` (a paper figure of 10 x 7.4 inches is then 12000 x 8880 pixels).
MAX_DPI = 1200
#: Run-record keys that do not change any figure (when, where and by which code version a run
#: was computed; the figures depend on the tables and the config only).
VOLATILE_KEYS = ("start", "end", "wall_time_s", "pid", "host", "job", "env", "code",
                 "packages", "overrides", "reused", "metrics")

#: Input files of the stage, relative to ``results``, by the stage that writes them.
INPUTS = {
    "simulate": ("simulate/trajectories.parquet", "simulate/run.json"),
    "compare": ("compare/trajectories.parquet", "compare/run.json"),
    "metrics": ("compare/metrics.parquet",),
    "claims": ("compare/claims.parquet",),
    "ablate": ("ablate/ablation_summary.parquet",),
    "demand": ("compare/demand.parquet", "compare/demand_intervals.parquet"),
    "designs": ("compare/trajectories.parquet", "compare/designs.parquet",
                "compare/design_trajectories.parquet"),
    "robustness_designs": ("robustness/robustness_design_points.parquet",),
    "robustness_full_designs": ("robustness_full/robustness_design_points.parquet",),
    "tradeoff": ("tradeoff/tradeoff.parquet",),
    "tradeoff_full": ("tradeoff_full/tradeoff.parquet",),
    "frontier_curves": ("frontier/frontier_curves.parquet", "frontier/frontier_margins.parquet"),
    "frontier_full_curves": ("frontier_full/frontier_curves.parquet",
                             "frontier_full/frontier_margins.parquet"),
}
#: Which figures need which inputs.
NEEDS = {"fig1": "simulate", "fig2": "simulate", "fig3": "simulate", "fig4": "simulate",
         "fig5": "simulate", "fig6": "compare", "fig7": "simulate", "fig8": "simulate",
         "extra_claims": "claims", "extra_ablation": "ablate", "extra_demand": "demand",
         "extra_designs_tracking": "designs", "extra_designs_rms": "robustness_designs",
         "extra_tradeoff": "tradeoff",
        "extra_frontier": "frontier_curves"}
#: Metrics of the ablation summary drawn as extra figures (when present).
ABLATION_METRICS = ("max_abs_zeta_after_T_b", "rms_tracking_error_after_T_b",
                    "singularity_time", "obs_nrmse_2", "peak_abs_U_1", "growth_ratio_aux")
#: ``variant`` label of the main runs in the compare stage's tables
#: (``stppc.analysis.comparison.DEFAULT_VARIANT``; not imported here, it would load numba).
MAIN_VARIANTS = ("default",)



# --------------------------------------------------------------------------- the stage

def validate(cfg: dict) -> None:
    """Refuse a bad ``dpi`` or ``formats`` (:class:`~stppc.errors.ConfigError` naming the key)."""
    dpi = cfg.get("dpi")
    if isinstance(dpi, bool) or not isinstance(dpi, int) or not MIN_DPI <= dpi <= MAX_DPI:
        raise ConfigError("dpi", dpi, f"must be an integer from {MIN_DPI} to {MAX_DPI}")
    formats = cfg.get("formats")
    if not formats or any(f not in FORMATS for f in formats):
        raise ConfigError("formats", formats, f"must be a non-empty list from {list(FORMATS)}")


def input_paths(results) -> dict:
    """Relative name -> path under ``results`` of every table and record the stage may read."""
    r = Path(results)
    return {rel: r / rel for files in INPUTS.values() for rel in files}


#: The run directory (under ``results``) each input group belongs to.
RUN_OF = {"simulate": "simulate", "compare": "compare", "metrics": "compare",
          "claims": "compare", "ablate": "ablate", "designs": "compare", "demand": "compare",
          "robustness_designs": "robustness", "robustness_full_designs": "robustness_full",
          "tradeoff": "tradeoff", "tradeoff_full": "tradeoff_full",
          "frontier_curves": "frontier", "frontier_full_curves": "frontier_full"}
#: The input group of ``robustness_design_points.parquet`` of each robustness run.
DESIGN_POINTS_OF = {"robustness": "robustness_designs",
                    "robustness_full": "robustness_full_designs"}
#: The input group of the frontier tables of each frontier run.
FRONTIER_OF = {"frontier": "frontier_curves", "frontier_full": "frontier_full_curves"}
#: Order of the benchmark designs in the designs figures (``stppc.engine.layout.DESIGNS``; not
#: imported here, it would load numba); labels not listed follow in table order.
DESIGN_ORDER = ("stppc", "ptftc", "lcppc", "awbs")


#: The stage each run directory under ``results`` must have been written by.
STAGE_OF = {"simulate": "simulate", "compare": "compare", "ablate": "ablate",
            "robustness": "robustness", "robustness_full": "robustness",
            "tradeoff": "tradeoff", "tradeoff_full": "tradeoff",
            "frontier": "frontier", "frontier_full": "frontier"}


def run_states(results) -> dict:
    """Run directory (under ``results``) -> (state, record, why) of every run the stage may
    read, through the store's verified-read path (:func:`stppc.store.commit.run_state`): absent, ok
    or damaged. A run whose record names another stage counts as damaged."""
    r = Path(results)
    out = {}
    for run, stage in STAGE_OF.items():
        state, rec, why = store.run_state(r / run)
        if state == "ok" and rec.get("stage") not in (None, stage):
            why = (f"{r / run / tracking.RECORD_NAME}: a run of the {rec.get('stage')} "
                   f"stage, not of {stage}")
            state, rec = "damaged", None
        out[run] = (state, rec, why)
    return out


def damaged_inputs(results, states=None) -> list[str]:
    """``"<file>: <why>"`` of every input run under ``results`` that is there but does not
    verify (the figures would be drawn from data no stage wrote): damaged, or without the
    seal and checksums to verify it against (a record of an older version, a seal taken off,
    tables without a record)."""
    states = run_states(results) if states is None else states
    return [f"{why} (cannot be verified)" if state == "legacy" else why
            for state, _, why in states.values() if state in ("damaged", "legacy")]


def damage_error(results, problems) -> Exception:
    """The error of a reader that found damaged inputs: the first problem, and what to do."""
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return store.RunDamaged(f"{problems[0]}{more}; an input under {results} does not verify: "
                            "recompute its stage (make reproduce runs it again)")


def input_problems(results, states=None) -> dict:
    """Input group -> why it cannot be used (absent, not written by its run, or its run does
    not verify: :func:`stppc.store.commit.verify`), for the groups that cannot."""
    states = run_states(results) if states is None else states
    out = {}
    for g, files in INPUTS.items():
        run = RUN_OF[g]
        state, rec, why = states[run]
        if state in ("damaged", "legacy"):  # legacy: nothing to verify it against
            out[g] = f"the {run} run does not verify: {why}"
            continue
        listed = set((rec or {}).get("files") or {}) | {tracking.RECORD_NAME}
        if state == "absent" or any(Path(f).name not in listed for f in files):
            out[g] = f"needs {', '.join(files)} (stage {run} not run)"
    return out


def available(results) -> dict:
    """Input group -> True when all its files exist and their run verifies."""
    bad = input_problems(results)
    return {g: g not in bad for g in INPUTS}


def _runs(record):
    """The per-run entries of a compare run record (a dict by run name or a list)."""
    runs = (record or {}).get("runs") or []
    return list(runs.values()) if isinstance(runs, dict) else list(runs)


def baseline_singularity(metrics=None, record=None):
    """(time, agent) of the baseline's barrier singularity, or None when it ran to the end.

    From the compare stage's metrics (``singularity_time`` and ``singularity_agent`` of the
    ``ptftc`` run) when they hold it, else from its run record (``runs`` with ``controller``,
    ``status``, ``event_time``, ``event_agent``). The agent may be None when not recorded."""
    t = agent = None
    if metrics is not None and {"controller", "metric", "value"} <= set(metrics.columns):
        m = metrics[metrics["controller"] == "ptftc"]
        if "variant" in m.columns:  # the main baseline run, not its diagnostic variants
            m = m[m["variant"].isin(MAIN_VARIANTS)]
        st = m[(m["metric"] == "singularity_time") & np.isfinite(m["value"])]
        if len(st):
            t = float(st["value"].min())
            sa = m.loc[m["metric"] == "singularity_agent", "value"].dropna()
            agent = int(sa.iloc[0]) if len(sa) else None
    for run in _runs(record):
        if (run.get("controller") == "ptftc" and run.get("status") == "singular"
                and run.get("variant", "default") in MAIN_VARIANTS):
            t = float(run["event_time"]) if t is None else t
            agent = run.get("event_agent") if agent is None else agent
    return None if t is None else (t, agent)


def _units(sim_cfg: dict):
    # deferred: matplotlib takes ~2 s to load; only drawing needs it
    from ..viz import figures

    if sim_cfg.get("plant", {}).get("kind") == "pendulum":
        return figures.PENDULUM_UNITS
    return {"t": "s"}


def design_order(labels) -> list:
    """Design labels in the order of :data:`DESIGN_ORDER`, each reading after its design."""
    labels = list(dict.fromkeys(labels))
    rank = {d: k for k, d in enumerate(DESIGN_ORDER)}
    return sorted(labels, key=lambda lab: (rank.get(lab.split("[")[0], len(rank)),
                                           labels.index(lab)))


def design_tracks(traj, design_traj, designs) -> tuple[dict, dict]:
    """(label -> trajectory table, label -> singularity time or None) of every design row of
    ``designs.parquet``, its trajectory taken from the compare stage's trajectory tables by the
    row's ``run`` (the main runs in ``trajectories.parquet``, the others in
    ``design_trajectories.parquet``). A label without trajectory rows is left out."""
    # deferred: pandas takes ~1.2 s to load
    import pandas as pd

    both = pd.concat([traj, design_traj], ignore_index=True)
    runs = designs.drop_duplicates("label").set_index("label")["run"]
    st = designs[designs["metric"] == "singularity_time"].set_index("label")["value"]
    tracks, sing = {}, {}
    for label in design_order(runs.index):
        tab = both[both["run"] == runs[label]]
        if tab.empty:
            continue
        tracks[label] = tab
        t = st.get(label)
        sing[label] = float(t) if t is not None and np.isfinite(t) else None
    return tracks, sing


def draw(results) -> tuple[dict, dict]:
    """Draw every figure whose inputs exist; returns (name -> Figure, name -> missing reason)."""
    # deferred: the problem builder loads numba; only the topology figure needs it
    from ..config.scenario import build_graph
    from ..viz import figures

    r = Path(results)
    states = run_states(r)
    if damage := damaged_inputs(r, states):  # never draw from what does not verify
        raise damage_error(r, damage)
    bad = input_problems(r, states)
    have = {g: g not in bad for g in INPUTS}
    recs = {run: rec for run, (_, rec, _) in states.items()}

    def table(run, name):  # the bytes read are the bytes the record lists
        return store.read_table(r / run, name, recs[run])

    figs, missing = {}, {}
    for name, group in NEEDS.items():
        if not have[group]:
            missing[name] = bad[group]
    if have["simulate"]:
        sim = table("simulate", "trajectories.parquet")
        sim_cfg = recs["simulate"]["config"]
        units = _units(sim_cfg)
        sat = sim_cfg["saturation"]
        g = build_graph(sim_cfg["topology"])
        figs["fig1"] = figures.fig1_topology(g.adjacency, g.pins)
        figs["fig2"] = figures.fig2_tracking(sim, units=units)
        agents = figures.agents_of(sim)
        for k, a in zip(range(3, 6), agents[:3]):
            figs[f"fig{k}"] = figures.fig_agent(sim, a, sat["u_min"], sat["u_max"],
                                                title=f"Follower {a} under STPPC", units=units)
        for k in range(len(agents) + 3, 6):
            missing[f"fig{k}"] = f"the scenario has {len(agents)} followers"
        figs["fig7"] = figures.fig7_observer(sim, units=units)
        figs["fig8"] = figures.fig8_auxiliary(sim, units=units)
    if have["compare"]:
        cmp_ = table("compare", "trajectories.parquet")
        rec = recs["compare"]
        cmp_cfg = rec.get("config", {})
        sat = cmp_cfg.get("saturation") or (recs["simulate"]["config"]["saturation"]
                                             if have["simulate"] else None)
        metrics = table("compare", "metrics.parquet") if have["metrics"] else None
        sing = baseline_singularity(metrics, rec)
        st = cmp_[cmp_["controller"] == "stppc"]
        base = cmp_[cmp_["controller"] == "ptftc"]
        if st.empty or base.empty or sat is None:
            missing["fig6"] = "compare/trajectories.parquet lacks an stppc or a ptftc run"
        else:
            agent = sing[1] if sing and sing[1] else 1
            figs["fig6"] = figures.fig6_baseline(st, base, agent, sat["u_min"], sat["u_max"],
                                                 singularity=sing and (sing[0], agent),
                                                 units=_units(cmp_cfg or {"plant": {}}))
    if have["designs"]:
        designs = table("compare", "designs.parquet")
        tracks, sing = design_tracks(table("compare", "trajectories.parquet"),
                                     table("compare", "design_trajectories.parquet"), designs)
        if tracks:
            cfg_ = recs["compare"].get("config") or {"plant": {}}
            t_end = (cfg_.get("solver") or {}).get("t_end")
            figs["extra_designs_tracking"] = figures.fig_designs_tracking(
                tracks, sing, units=_units(cfg_), t_end=t_end)
        else:
            missing["extra_designs_tracking"] = "no design run has trajectory rows"
    rb = store.robustness_run(r)  # the run the report shows; its damage stopped us above
    if rb is not None and have[DESIGN_POINTS_OF[rb.name]]:
        pts = table(rb.name, "robustness_design_points.parquet")
        figs["extra_designs_rms"] = figures.fig_designs_rms(
            pts, order=design_order(pts["controller"]))
        missing.pop("extra_designs_rms", None)
    elif rb is not None:
        missing["extra_designs_rms"] = bad[DESIGN_POINTS_OF[rb.name]]
    tr = store.tradeoff_run(r)  # as robustness_run: tradeoff_full/ when present
    if tr is not None and have[tr.name]:
        tab = table(tr.name, "tradeoff.parquet")
        figs["extra_tradeoff"] = figures.fig_tradeoff(
            tab, unit=_units(recs[tr.name].get("config") or {"plant": {}}).get("y", "rad"))
        missing.pop("extra_tradeoff", None)
    elif tr is not None:
        missing["extra_tradeoff"] = bad[tr.name]
    fr = store.frontier_run(r)  # the run the report shows (make frontier's when present)
    if fr is not None and have[FRONTIER_OF[fr.name]]:
        curves = table(fr.name, "frontier_curves.parquet")
        figs["extra_frontier"] = figures.fig_frontier(
            curves, table(fr.name, "frontier_margins.parquet"),
            order=design_order(curves["controller"]))
        missing.pop("extra_frontier", None)
    elif fr is not None:
        missing["extra_frontier"] = bad[FRONTIER_OF[fr.name]]
    if have["demand"]:
        cfg_ = recs["compare"].get("config") or {"plant": {}}
        figs["extra_demand"] = figures.fig_demand(table("compare", "demand.parquet"),
                                                  table("compare", "demand_intervals.parquet"),
                                                  units=_units(cfg_))
    if have["claims"]:
        figs["extra_claims"] = figures.fig_claims(table("compare", "claims.parquet"))
    if have["ablate"]:
        summ = table("ablate", "ablation_summary.parquet")
        label = "variant" if "variant" in summ.columns else "job"
        if {"metric", "value", label} <= set(summ.columns):
            for m in ABLATION_METRICS:
                if (summ["metric"] == m).any():
                    figs[f"extra_ablation_{m}"] = figures.fig_ablation(summ, m, label_col=label)
        missing.pop("extra_ablation", None)
    return figs, missing


def figures_stage(cfg: dict) -> dict:
    """Run the figures stage for the plain config ``cfg`` (keys of ``conf/figures.yaml``):
    the figure files and ``run.json`` are written into a staging directory and committed as
    the run ``out_dir`` in one step (:mod:`stppc.store.commit`); reused when the stage key is
    unchanged and the run verifies."""
    validate(cfg)
    results = Path(cfg["results"])
    states = run_states(results)
    why = input_problems(results, states)
    if "simulate" in why and "compare" in why:
        raise ConfigError("results", str(results),
                          "holds no usable simulate/ or compare/ tables: "
                          f"{why.get('simulate') or why.get('compare')}; run those stages")
    if damage := damaged_inputs(results, states):  # stop: nothing is drawn from it
        raise damage_error(results, damage)
    out = store.check_target(cfg["out_dir"], stage="figures")
    params = {"dpi": cfg["dpi"], "formats": list(cfg["formats"])}
    key = stage_key(input_paths(results), [ROOT / c for c in CODE], params, PLOT_PACKAGES,
                    drop=VOLATILE_KEYS)
    force = bool(cfg.get("force"))
    cached = cached_record(out / tracking.RECORD_NAME, key, force=force)
    if cached is not None:
        return {**cached, "reused": True}
    with store.lock(out, key, "figures"):
        store.recover(out)
        cached = cached_record(out / tracking.RECORD_NAME, key, force=force)
        if cached is not None:
            return {**cached, "reused": True}
        timer = tracking.Timer()
        logging.getLogger("fontTools").setLevel(logging.WARNING)  # PDF font subsetting chatter
        staging = store.Staging(out, None)
        try:
            figs, missing = draw(results)
            # deferred: matplotlib takes ~2 s to load; only drawing needs it
            from ..viz.figures import MAX_SIDE_PX, pixel_size, render

            for name, fig in figs.items():  # before any is rendered: nothing half written
                w, h = pixel_size(fig, cfg["dpi"])
                if max(w, h) > MAX_SIDE_PX:
                    raise ConfigError("dpi", cfg["dpi"], f"figure {name} would be {w} x {h} "
                                      f"pixels, more than {MAX_SIDE_PX} a side (its size "
                                      "grows with the followers, claims or designs it "
                                      "shows); lower dpi")
            for name, fig in figs.items():
                for fmt in cfg["formats"]:
                    staging.write_bytes(render(fig, fmt, dpi=cfg["dpi"]), f"{name}.{fmt}")
            rec = staging.commit({
                "stage": "figures", "key": key, "status": "partial" if set(PAPER_FIGURES) &
                set(missing) else "ok", "results": str(results), "params": params,
                "figures": sorted(figs), "missing": missing,
                "inputs": {rel: file_digest(p) for rel, p in input_paths(results).items()
                           if p.is_file()},
                "code": {**tracking.code_version(), "fingerprint": tracking.code_fingerprint()},
                "packages": tracking.package_versions(), **timer.stop()})
        except BaseException:
            staging.discard()
            raise
    return {**rec, "reused": False}
