"""Provenance of a result set: what each stage ran with and how it differs from the stage's
default config (the scenario table of the report, :func:`provenance`), and the overrides a
run record carries. Shared by the driver (:mod:`pipelines.reproduce`) and the report stage
(:mod:`stppc.stages.report`), which uses it without the driver. Default configs are composed
through the library's one compose path (:func:`stppc.config.loader.load`), inside a running
Hydra app or not."""

from __future__ import annotations

import copy
import json
from pathlib import Path

from ..config import loader
from ..store.commit import frontier_run, robustness_run, tradeoff_run
from ..store.tracking import NON_SEMANTIC_KEYS, semantic_overrides

__all__ = ["CONFIG_NAME", "DRIVER_DEFAULTS", "PATH_KEYS", "REDUCED_FRONTIER",
           "REDUCED_ROBUSTNESS", "REDUCED_TRADEOFF", "SIM_STAGES",
           "STAGES", "args_text", "differences", "flatten", "provenance", "read_record",
           "recorded_overrides", "reference_config"]

CONF_DIR = loader.CONF_DIR
STAGES = ("simulate", "compare", "ablate", "robustness", "tradeoff", "frontier", "figures",
          "report")
SIM_STAGES = ("simulate", "compare", "ablate", "robustness", "tradeoff", "frontier")
#: the reduced robustness design that make reproduce runs (make robustness runs the full one)
REDUCED_ROBUSTNESS = ["robustness.samples=64", "robustness.check_samples=8",
                      "robustness.calibration.maxiter=8"]
#: the reduced sweep of STPPC's auxiliary-system rates that make reproduce runs (make tradeoff
#: runs the full grid): 3 x 3 tunings at the 64 points of the reduced robustness design
REDUCED_TRADEOFF = ["tradeoff.b_l=[0.5,2.0,10.0]", "tradeoff.b_u=[0.5,2.0,10.0]",
                    "robustness.samples=64"]
#: the reduced frontier study that make reproduce runs (make frontier runs the full one): 128
#: points, output every 0.02 s
REDUCED_FRONTIER = ["frontier.samples=128", "frontier.sample_dt=0.02"]
#: Overrides the driver itself gives a stage (part of its default, not the user's): a user
#: override of the same key replaces them.
DRIVER_DEFAULTS = {"robustness": REDUCED_ROBUSTNESS, "tradeoff": REDUCED_TRADEOFF,
                   "frontier": REDUCED_FRONTIER}
#: The Hydra config each stage composes.
CONFIG_NAME = {"simulate": "config", "compare": "compare", "ablate": "ablate",
               "robustness": "robustness", "tradeoff": "tradeoff", "frontier": "frontier",
               "figures": "figures", "report": "report"}
#: Keys of the figures and report configs that only say where files are or how long to wait:
#: not a difference from the paper scenario worth reporting.
PATH_KEYS = ("results", "figures", "out", "out_dir", "notebook", "reconstruction", "bench",
             "timeout")


def recorded_overrides(stage: str, record: dict | None, driver_defaults=None) -> list[str]:
    """The user's overrides a run record says its stage was run with."""
    if not record:
        return []
    defaults = DRIVER_DEFAULTS.get(stage, ()) if driver_defaults is None else driver_defaults
    return semantic_overrides(record.get("overrides"), defaults)


def read_record(path) -> dict | None:
    """A JSON record, or None when it is absent or unreadable (the stage then counts as not
    run)."""
    p = Path(path)
    try:
        rec = json.loads(p.read_text()) if p.is_file() else None
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def flatten(d: dict, prefix: str = "") -> dict:
    """Nested dicts as ``{"a.b": value}``; lists stay whole values (``controller.c``)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


_ABSENT = "(absent)"


def differences(cfg: dict, reference: dict, ignore=()) -> list[dict]:
    """Every key whose value in ``cfg`` differs from ``reference`` (dotted keys, in the order
    of ``cfg``; numbers compare by value, so 52 == 52.0), without the top-level keys
    ``ignore``: rows ``{"key", "value", "default"}``."""
    a = flatten({k: v for k, v in cfg.items() if k not in ignore})
    b = flatten({k: v for k, v in reference.items() if k not in ignore})
    return [{"key": k, "value": a.get(k, _ABSENT), "default": b.get(k, _ABSENT)}
            for k in [*a, *(k for k in b if k not in a)]
            if a.get(k, _ABSENT) != b.get(k, _ABSENT)]


def reference_config(stage: str, driver_defaults=None) -> dict:
    """The default config of ``stage``: composed with no overrides but the driver's own
    (:data:`DRIVER_DEFAULTS`; ``driver_defaults=()`` for the stand-alone stage, e.g. the full
    robustness design of ``make robustness``), not validated."""
    defaults = DRIVER_DEFAULTS.get(stage, ()) if driver_defaults is None else driver_defaults
    extra = ["out_dir=reference"] if stage in SIM_STAGES else []
    key = (stage, tuple(defaults))
    if key not in _REFERENCE:  # the same in every call of one process: composed once
        _REFERENCE[key] = loader.load([*defaults, *extra], CONFIG_NAME[stage], validate=False)
    return copy.deepcopy(_REFERENCE[key])


#: Default configs composed so far (:func:`reference_config`).
_REFERENCE: dict[tuple, dict] = {}


def _code_columns(rec: dict) -> dict:
    code = rec.get("code") or {}
    return {"git_commit": code.get("git_commit"), "git_dirty": code.get("git_dirty"),
            "fingerprint": code.get("fingerprint"), "start": rec.get("start"),
            "wall_time_s": rec.get("wall_time_s")}


def _run_row(stage: str, where: Path, rec: dict | None, driver_defaults=None) -> dict:
    """Provenance row of a computing stage: status, hash, overrides and differences."""
    row = {"stage": stage, "path": str(where), "status": "not run", "overrides": [],
           "differences": []}
    if rec is None:
        return row
    row.update(status=rec.get("status"), config_hash=rec.get("config_hash"),
               overrides=recorded_overrides(stage, rec, driver_defaults), **_code_columns(rec))

    if isinstance(rec.get("config"), dict) and (CONF_DIR / f"{CONFIG_NAME[stage]}.yaml"
                                                ).is_file():
        row["differences"] = differences(rec["config"],
                                         reference_config(stage, driver_defaults),
                                         ignore=NON_SEMANTIC_KEYS)
    return row


def provenance(results, figures, report_cfg: dict | None = None) -> dict:
    """What every stage of a result set was run with, against the defaults.

    Reads the run records under ``results`` (simulate, compare, ablate, and robustness: the
    run :func:`stppc.store.commit.robustness_run` picks, as the report shows it: the full
    design in ``robustness_full/`` when anything is there, else the reduced one of ``make
    reproduce``; frontier likewise, :func:`stppc.store.commit.frontier_run`) and ``figures/run.json``, and compares each stage's resolved config with
    :func:`reference_config`. Reads files only and composes configs; a robustness run that
    does not verify raises :class:`stppc.store.commit.RunDamaged`.

    Returns
    -------
    dict
        ``paper``: True when no computing stage differs from its default; ``args``: the
        recorded overrides as ``make reproduce ARGS`` (``STAGE:key=value`` for a single
        stage); ``stages``: one row per stage (simulate, compare, ablate, robustness,
        tradeoff, frontier, figures, report) with ``status``, ``overrides``, ``differences`` (``key``,
        ``value``, ``default``), config hash and code version.
    """
    r, fig = Path(results), Path(figures)
    rows = []
    for stage in ("simulate", "compare", "ablate"):
        rows.append(_run_row(stage, r / stage, read_record(r / stage / "run.json")))
    rb = robustness_run(r) or r / "robustness"
    full = rb.name == "robustness_full"  # make robustness: no reduced-design defaults
    rows.append(_run_row("robustness", rb, read_record(rb / "run.json"),
                         () if full else None))
    tr = tradeoff_run(r) or r / "tradeoff"
    rows.append(_run_row("tradeoff", tr, read_record(tr / "run.json"),
                         () if tr.name == "tradeoff_full" else None))
    fr = frontier_run(r) or r / "frontier"
    rows.append(_run_row("frontier", fr, read_record(fr / "run.json"),
                         () if fr.name == "frontier_full" else None))
    rows.append(_figures_row(fig, read_record(fig / "run.json")))
    rows.append(_report_row(report_cfg))
    scenario = [x for x in rows if x["stage"] in SIM_STAGES]
    return {"paper": not any(x["differences"] for x in scenario),
            "args": args_text({x["stage"]: x["overrides"] for x in scenario
                               if x["status"] != "not run"}),
            "stages": rows}


def _figures_row(fig: Path, rec: dict | None) -> dict:
    row = {"stage": "figures", "path": str(fig), "status": "not run", "overrides": [],
           "differences": []}
    if rec is None:
        return row
    ref = reference_config("figures")
    params = rec.get("params") or {}
    diff = differences(params, {k: ref.get(k) for k in params})
    row.update(status=rec.get("status"), config_hash=rec.get("key"), differences=diff,
               overrides=[f"{d['key']}={_value_text(d['value'])}" for d in diff],
               **_code_columns(rec))
    return row


def _report_row(cfg: dict | None) -> dict:
    row = {"stage": "report", "path": str(cfg["out"]) if cfg else "", "status": "this report",
           "overrides": [], "differences": []}
    if cfg:
        diff = differences(cfg, reference_config("report"),
                           ignore=(*PATH_KEYS, "force", "hydra"))
        row.update(differences=diff,
                   overrides=[f"{d['key']}={_value_text(d['value'])}" for d in diff])
    return row


def _value_text(v) -> str:
    """A config value as an override would write it (``[60.0,58.0]``, ``ring``)."""
    if isinstance(v, str):
        return v
    return json.dumps(v, separators=(",", ":"))


def args_text(by_stage: dict) -> str:
    """Per-stage override lists as one ``make reproduce ARGS`` string: an override every
    computing stage of ``by_stage`` has is written once (it applies to them all), the others
    as ``STAGE:override``."""
    sim = [v for s, v in by_stage.items() if s in SIM_STAGES]
    shared = [o for o in sim[0] if all(o in v for v in sim[1:])] if sim else []
    items = list(shared)
    for stage, ovs in by_stage.items():
        items += [f"{stage}:{o}" for o in ovs if stage not in SIM_STAGES or o not in shared]
    return " ".join(items)
