"""Look at runs: ``python -m stppc.store.runs list | show RUN | compare RUN... | export``.

``RUN`` is a run directory or a prefix of a config hash. The commands build the catalog
(:mod:`stppc.store.catalog`; columns in ``docs/CATALOG.md``) from the run records under ``results/``,
``multirun/`` and ``outputs/``, or under ``--root DIR`` (repeatable), and write nothing:
``--save`` also writes it, to ``--catalog PATH`` (default ``results/catalog.parquet``, only
for the default roots). Options go anywhere on the command line, before or after the command.

A *key* (``--where``, ``--columns``, ``--sort``) is, tried in this order: a catalog column
(``status``, ``singularity_time``, ``job_num`` or ``job.num``, ...), a config key
(``saturation.u_max``), a headline metric (``sat_fraction``), or an override name as given
on the command line of the run; a config group (``aux``, ``controller``, ``saturation``) is
its choice: ``aux=off`` matches the runs launched with ``aux=off`` and, among runs that did not
choose the group, those whose config holds what ``conf/aux/off.yaml`` sets
(``controller.aux=false``).

``list [--where COND ...] [--columns KEY,...] [--sort KEY] [--status S] [--controller C]
[--stage S] [--md | --csv | --json]``
    One line per run, in job order (a sweep's jobs by job number). For the runs of one sweep:
    job, the swept keys as typed on the command line, status, singularity time and agent and
    the headline metrics; for other listings: directory, short hash, stage, status,
    singularity time, controller, start, wall time and the keys that differ. ``COND`` is
    ``KEY=VALUE``, ``KEY!=VALUE`` or a comparison ``KEY>VALUE`` (also ``>=``, ``<``, ``<=``;
    quote it in the shell). ``--columns`` replaces the columns (``+KEY,...`` adds to them).
``show RUN [--config]``
    The run record: status, provenance, job, thread settings, headline metrics, files.
``compare RUN... [--changed] [--metric M ...] [--rtol X] [--atol Y] [--md | --json]``
    Metrics side by side in the shape of ``dvc metrics diff``: one row per metric, one column
    per run and the change from the first run; a change beyond ``atol + rtol * |first|`` is
    marked ``!``. Then the config keys that differ. ``--changed``: only the rows that differ
    beyond the tolerance, one column per run (a value marked ``!`` where it differs).
``export --mlflow URI [--experiment NAME]``
    Log every run to MLflow (:mod:`stppc.store.mlflow_export`; the optional extra
    ``stppc[mlflow]``): params from the config, metrics, tags, the record and figures as
    artifacts; runs already there are skipped, runs that do not verify are not exported.
    ``URI`` is a tracking URI or a directory (a ``file:`` store). Exit 1 when a run was
    skipped because it does not verify; bad input (no mlflow package, an unusable store):
    one line, exit 2.

Every run is read through the store's verified-read path (:mod:`stppc.store.commit`): a run whose
record or files do not verify is listed with status ``damaged`` and the reason (and none of
its numbers); ``show`` and ``compare`` of such a run, or of a record that cannot be read,
print one line naming the file and exit 1. A ``--catalog`` file that is damaged or not a
catalog: one line, exit 2.
"""

from __future__ import annotations

import argparse
import json
import math
import numbers
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import yaml

from . import catalog, io, mlflow_export, tracking
from . import commit as store

__all__ = [
    "COMMON",
    "CONDITION",
    "EXIT_DAMAGED",
    "EXIT_NOT_FOUND",
    "HEADLINE",
    "LABELS",
    "MAX_KEYS",
    "OPTIONS",
    "OUTCOME",
    "POSITIONALS",
    "SINGULARITY",
    "Key",
    "RunNotFound",
    "RunUnverified",
    "beyond",
    "cmd_compare",
    "cmd_export",
    "cmd_list",
    "cmd_show",
    "column_for",
    "compare_rows",
    "default_columns",
    "group_choice",
    "key_of",
    "load_catalog",
    "main",
    "parse",
    "parser",
    "resolve",
    "row_of",
    "sweep_overrides",
    "swept_keys",
    "table",
    "values_of",
    "varying_config",
    "where",
    "with_singularity",
]

EXIT_NOT_FOUND = 2
#: Exit status of ``show`` and ``compare`` on a run that does not verify.
EXIT_DAMAGED = 1
#: Record fields compared next to the headline metrics.
OUTCOME = ("status", "singularity_time", "singularity_agent")
#: The headline metrics of a run record (:func:`stppc.store.tracking.headline_metrics`), in the
#: order the sweep listing shows them.
HEADLINE = ("max_abs_zeta_after_T_b", "max_tracking_error_after_T_b", "min_margin_after_T_a",
            "sat_fraction", "peak_abs_u", "t_last")
#: At most this many differing keys in the general listing (``--columns`` shows any).
MAX_KEYS = 6
#: Headers of the ``list`` table that name a column (accepted as keys too).
LABELS = {"run": "run_dir", "job": "job_num", "hash": "config_hash", "wall_s": "wall_time_s"}
#: A ``--where`` condition: key, operator, value.
CONDITION = re.compile(r"^\s*(?P<key>[^=!<>]+?)\s*(?P<op>==|!=|>=|<=|=|>|<)\s*(?P<value>.*?)\s*$")


class RunNotFound(LookupError):
    """No run, or more than one, matches what the user named."""


class RunUnverified(RuntimeError):
    """A run asked for by ``show`` or ``compare`` that does not verify (message: the file and
    why)."""


# ------------------------------------------------------------------------------ catalog access

def load_catalog(roots=None, path=None, save: bool = False) -> pd.DataFrame:
    """The catalog of ``roots`` (default: :data:`stppc.store.catalog.DEFAULT_ROOTS`), built from
    the run records. Written to ``path`` only with ``save`` (default path: the shared
    ``results/catalog.parquet``, only for the default roots: a catalog of some directories
    must not replace it). An existing catalog at that path still saves rereading the
    trajectories of old records."""
    if msg := catalog.missing_root(roots):
        raise RunNotFound(msg)
    default = catalog.CATALOG_PATH if not roots else None
    target = Path(path) if path else default
    if save and target is None:
        raise RunNotFound("--save with --root needs --catalog PATH (the shared "
                          f"{catalog.CATALOG_PATH} holds the default roots)")
    cache = target if target is not None and Path(target).is_file() else None
    if path and cache is not None:  # a catalog the user named must be one
        try:
            catalog.load(cache)
        except catalog.NotACatalog as exc:
            raise RunNotFound(f"--catalog {exc}") from None
    return catalog.build(roots or catalog.DEFAULT_ROOTS, out=target if save else None,
                         cache=cache)


def resolve(df: pd.DataFrame, run: str) -> pd.Series:
    """The catalog row of ``run``: a run directory (also outside the scanned roots) or a
    config-hash prefix. A prefix shared by several configs is an error; several runs of the
    same config resolve to the latest one."""
    p = Path(run)
    if (p / tracking.RECORD_NAME).is_file():
        key = str(p.resolve())
        hit = df[df["run_dir"] == key]
        if len(hit):
            return hit.iloc[0]
        return pd.Series(row_of(p))
    if p.is_dir():
        raise RunNotFound(f"{run} has no {tracking.RECORD_NAME} (not finished, or not a run)")
    hit = df[df["config_hash"].fillna("").str.startswith(run.lower())] if run else df.iloc[:0]
    if hit.empty:
        raise RunNotFound(f"no run directory or config hash matches {run!r}")
    hashes = hit["config_hash"].unique()
    if len(hashes) > 1:
        shown = ", ".join(h[:12] for h in hashes[:8])
        raise RunNotFound(f"config hash prefix {run!r} is ambiguous: {len(hashes)} configs "
                          f"({shown}{', ...' if len(hashes) > 8 else ''})")
    hit = hit.sort_values("end", na_position="first")
    if len(hit) > 1:
        print(f"note: {len(hit)} runs have config {hashes[0][:12]}; using the latest, "
              f"{_rel(hit.iloc[-1]['run_dir'])}", file=sys.stderr)
    return hit.iloc[-1]


def row_of(run_dir) -> dict:
    """The catalog row of one run directory, read through the store's verified-read path: a
    run that does not verify gets a ``damaged`` row (:func:`stppc.store.catalog.damaged_row`); a
    record that cannot be read at all raises :class:`RunUnverified` naming it."""
    d = Path(run_dir).resolve()
    rp = d / tracking.RECORD_NAME
    try:
        st = rp.stat()
        rec = io.read_json(rp)
    except (OSError, io.CorruptFileError) as exc:
        raise RunUnverified(f"{rp}: unreadable ({getattr(exc, 'reason', None) or exc})") \
            from None
    if not isinstance(rec, dict):
        kind = "null" if rec is None else f"a JSON {type(rec).__name__}"
        raise RunUnverified(f"{rp}: not a run record ({kind})")
    if why := catalog.damage_of(d, rp, rec):
        return catalog.damaged_row(rec, d, why, st)
    return catalog.row(rec, d, st)


def _damaged(r) -> bool:
    return r.get("status") == catalog.DAMAGED


def _rel(path, start=None) -> str:
    try:
        rel = os.path.relpath(path, start)
    except ValueError:
        return str(path)
    return str(path) if rel.startswith("..") else rel


def _missing(v) -> bool:
    return v is None or v is pd.NA or (isinstance(v, float) and math.isnan(v))


def _is_num(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and not _missing(v) \
        and type(v).__name__ != "bool_"


def _fmt(v, digits: int = 6) -> str:
    """A cell's text: numbers to ``digits`` significant digits, and a list of numbers (a
    config list, JSON text in the catalog, or an override as typed) the same way whichever
    form it came in: ``[52.0, 58.0]`` and ``[52,58]`` both print as ``[52, 58]``."""
    if _missing(v):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    if isinstance(v, str) and v.startswith("[") and v.endswith("]"):
        try:
            items = json.loads(v)
        except ValueError:
            return v
        if isinstance(items, list) and all(_is_num(x) for x in items):
            return "[" + ", ".join(_fmt(float(x), digits) for x in items) + "]"
    if isinstance(v, list | tuple) and all(_is_num(x) for x in v):
        return "[" + ", ".join(_fmt(float(x), digits) for x in v) + "]"
    return str(v)


def table(rows: list[list], header: list[str], md: bool = False) -> str:
    """Plain aligned text table (or a markdown table)."""
    cells = [[str(c) for c in header]] + [[str(c) for c in r] for r in rows]
    if md:
        out = ["| " + " | ".join(cells[0]) + " |", "|" + "|".join("---" for _ in header) + "|"]
        out += ["| " + " | ".join(r) + " |" for r in cells[1:]]
        return "\n".join(out)
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells)


# ------------------------------------------------------------------------------------- keys

def _parse_value(text):
    if not isinstance(text, str):
        return text
    try:
        return json.loads(text)
    except (json.JSONDecodeError, ValueError):
        low = text.strip().lower()
        return {"true": True, "false": False, "null": None}.get(low, text)


def _same(a, b) -> bool:
    a, b = _parse_value(a), _parse_value(b)
    if isinstance(b, bool) or isinstance(a, bool) or type(a).__name__ == "bool_":
        return str(a).lower() == str(b).lower()
    if _is_num(a) and _is_num(b):
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


@dataclass
class Key:
    """A key as the user named it and where its values come from: a catalog ``column``,
    or the choice of a config ``group`` (its override, else the option the config holds)."""

    label: str
    column: str | None = None
    group: str | None = None


def key_of(df: pd.DataFrame, name: str) -> Key:
    """Resolve a user key (module doc): a column, an alias (``job.num``), ``cfg.<key>``,
    ``metric.<key>``, ``override.<key>``, or a config group."""
    # deferred: config.loader loads numba and OmegaConf; only config keys need them
    from ..config.loader import CONF_DIR

    name = name.strip()
    for c in (name, catalog.ALIASES.get(name), LABELS.get(name), f"cfg.{name}",
              f"metric.{name}"):
        if c and c in df.columns:
            return Key(name, c)
    if re.fullmatch(r"[A-Za-z_][\w/]*", name) and (CONF_DIR / name).is_dir():
        return Key(name, f"override.{name}", group=name)
    if f"override.{name}" in df.columns:
        return Key(name, f"override.{name}")
    raise RunNotFound(f"unknown key {name!r} (not a catalog column, config key, metric, "
                      "override or config group; columns: docs/CATALOG.md)")


def column_for(df: pd.DataFrame, key: str) -> str:
    """Catalog column of a user key (see :func:`key_of`)."""
    k = key_of(df, key)
    return k.column


def group_choice(df: pd.DataFrame, group: str) -> pd.Series:
    """The option of config group ``group`` of each row: the override the run was launched
    with, else the one option whose values (:func:`stppc.config.loader.group_options`) the run's
    config holds (None if none or several do)."""
    # deferred: config.loader loads numba and OmegaConf; only config keys need them
    from ..config.loader import group_options

    col = f"override.{group}"
    given = df[col] if col in df.columns else pd.Series([None] * len(df), index=df.index)
    options = group_options(group)

    def holds(r, values) -> bool:
        return bool(values) and all(f"cfg.{k}" in r.index and not _missing(r[f"cfg.{k}"])
                                    and _same(r[f"cfg.{k}"], v) for k, v in values.items())

    out = []
    for (_, r), g in zip(df.iterrows(), given):
        if not _missing(g):
            out.append(g)
            continue
        hits = [name for name, values in options.items() if holds(r, values)]
        out.append(hits[0] if len(hits) == 1 else None)
    return pd.Series(out, index=df.index, dtype=object)


def values_of(df: pd.DataFrame, key: Key) -> pd.Series:
    """The values of ``key`` in every row (missing: None)."""
    if key.group is not None:
        return group_choice(df, key.group)
    return df[key.column]


# ------------------------------------------------------------------------------------- filters

def _compare(v, op: str, want) -> bool:
    if op in ("=", "=="):
        return not _missing(v) and _same(v, want)
    if op == "!=":
        return _missing(v) or not _same(v, want)
    if _missing(v) or _missing(want):
        return False
    a, b = _parse_value(v), _parse_value(want)
    if not (_is_num(a) and _is_num(b)):
        a, b = str(v), str(want)  # text, e.g. ISO times: start>2026-01-01
    return {">": a > b, ">=": a >= b, "<": a < b, "<=": a <= b}[op]


def where(df: pd.DataFrame, conditions) -> pd.DataFrame:
    """Rows that meet every condition ``KEY=VALUE``, ``KEY!=VALUE``, ``KEY>VALUE``,
    ``KEY>=VALUE``, ``KEY<VALUE`` or ``KEY<=VALUE`` (numbers compare as numbers, lists as
    lists: ``controller.c=[52,58]`` matches ``[52.0, 58.0]``; ``true``/``false`` as
    booleans)."""
    for cond in conditions or []:
        m = CONDITION.match(cond)
        if not m:
            raise RunNotFound(f"--where needs KEY=VALUE, KEY!=VALUE or KEY>VALUE (>=, <, <=), "
                              f"got {cond!r}")
        key = key_of(df, m["key"])
        vals = values_of(df, key)
        want = m["value"]
        mask = [_compare(v, m["op"], want) for v in vals]
        df = df[pd.Series(mask, index=df.index, dtype=bool)]
    return df


def _split_top(text: str) -> list[str]:
    """``a,[b,c],d`` -> ``["a", "[b,c]", "d"]``: commas outside brackets and quotes."""
    parts, depth, quote, cur = [], 0, None, ""
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[({":
            depth += 1
        elif ch in "])}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        cur += ch
    return parts + [cur]


def sweep_overrides(sweep_dir) -> list[str]:
    """Keys swept in ``<sweep_dir>/multirun.yaml`` (Hydra's record of the multirun): task
    overrides with several values (``a,b``), ``range(...)``, ``choice(...)``, ``glob(...)``,
    in the order they were typed."""
    path = Path(str(sweep_dir)) / "multirun.yaml"
    if not path.is_file():
        return []
    try:
        task = ((yaml.safe_load(path.read_text()) or {}).get("hydra") or {}).get(
            "overrides", {}).get("task") or []
    except (OSError, ValueError, AttributeError, ImportError):
        return []
    keys = []
    for key, value in catalog.override_items(task):
        if value is not None and (re.match(r"^\s*(range|choice|glob|interval)\(", value)
                                  or len(_split_top(value)) > 1):
            keys.append(key)
    return keys


def _override_keys(df: pd.DataFrame) -> list[str]:
    """Override keys of the rows, in the order typed (first row that has each)."""
    keys = []
    for text in df["overrides"].dropna():
        for k, _ in catalog.override_items(str(text).split()):
            if k not in keys and f"override.{k}" in df.columns:
                keys.append(k)
    keys += sorted(c[len("override."):] for c in df.columns
                   if c.startswith("override.") and c[len("override."):] not in keys)
    return keys


def _varies(series: pd.Series, present_only: bool = False) -> bool:
    """Whether the values differ between the rows; ``present_only``: between the rows that
    have one (a key only some stages have does not count)."""
    vals = series.map(lambda v: None if _missing(v) else json.dumps(v, default=str))
    return (vals.dropna() if present_only else vals).nunique(dropna=False) > 1


def swept_keys(df: pd.DataFrame, present_only: bool = False) -> list[str]:
    """The keys a listing of runs differs in, as typed on the command line: the overrides
    whose value differs between the rows (``present_only``: :func:`_varies`) and those the
    rows' sweep (``multirun.yaml``) swept."""
    keys = []
    for sweep in df["sweep_dir"].dropna().unique():
        keys += [k for k in sweep_overrides(sweep) if k not in keys]
    for k in _override_keys(df):
        if k not in keys and _varies(df[f"override.{k}"], present_only):
            keys.append(k)
    return keys


def varying_config(df: pd.DataFrame, limit: int = 6, covered=()) -> list[str]:
    """Config columns whose value differs between the rows that have the key, but those
    ``covered`` (keys an override or group choice already shows)."""
    # deferred: config.loader loads numba and OmegaConf; only config keys need them
    from ..config.loader import CONF_DIR, group_options

    skip = {f"cfg.{k}" for k in covered}
    for k in covered:
        if (CONF_DIR / k).is_dir():
            skip |= {f"cfg.{c}" for vals in group_options(k).values() for c in vals}
    cols = [c for c in df.columns if c.startswith("cfg.") and c != "cfg.out_dir"
            and c not in skip]
    return [c for c in cols if _varies(df[c], present_only=True)][:limit]


# ------------------------------------------------------------------------------------ commands

def _one_sweep(df: pd.DataFrame) -> str | None:
    sweeps = df["sweep_dir"].dropna().unique() if len(df) else []
    return sweeps[0] if len(sweeps) == 1 and df["sweep_dir"].notna().all() else None


def default_columns(df: pd.DataFrame) -> list[Key]:
    """The columns of ``list`` (module doc): the sweep view for the runs of one sweep, else
    the general one."""
    sweep = _one_sweep(df)
    swept = swept_keys(df, present_only=sweep is None)
    if sweep is None:
        swept = swept[:MAX_KEYS]
    keys = [key_of(df, k) for k in swept]
    metrics = [Key(m, f"metric.{m}") for m in HEADLINE if f"metric.{m}" in df.columns]
    metrics += [Key(c[len("metric."):], c) for c in df.columns
                if c.startswith("metric.") and c[len("metric."):] not in HEADLINE]
    if sweep is not None:
        names = [Path(d).name for d in df["run_dir"]]
        jobs = [str(j) for j in df["job_num"]]
        run = [] if names == jobs else [Key("run", "run_dir")]
        return ([Key("job", "job_num")] + run + keys
                + [Key(c, c) for c in OUTCOME] + metrics)
    extra = [Key(c[len("cfg."):], c) for c in varying_config(
        df, limit=max(0, MAX_KEYS - len(swept)), covered=swept)]
    job = [Key("job", "job_num")] if df["job_num"].notna().any() else []
    return ([Key("run", "run_dir")] + job
            + [Key("hash", "config_hash"), Key("stage", "stage"), Key("status", "status"),
               Key("singularity", SINGULARITY), Key("controller", "controller"),
               Key("start", "start"), Key("wall_s", "wall_time_s")] + keys + extra)


#: The column ``list`` shows a singularity in: its time and, when it is not the row's own
#: controller's (a compare run records its baseline's), whose it is: ``6.909 (ptftc)``.
SINGULARITY = "singularity"


def with_singularity(df: pd.DataFrame, digits: int | None = 4) -> pd.DataFrame:
    """``df`` with the :data:`SINGULARITY` text column (module doc); the time to ``digits``
    significant digits (None: in full)."""
    df = df.copy()
    t = df["singularity_time"] if "singularity_time" in df.columns else pd.Series(
        None, index=df.index, dtype=float)
    who = df["singularity_controller"] if "singularity_controller" in df.columns else None
    own = df["controller"] if "controller" in df.columns else None
    text = []
    for i in df.index:
        cell = ("-" if _missing(t[i]) else repr(float(t[i]))) if digits is None \
            else _fmt(t[i], digits)
        if cell != "-" and who is not None and not _missing(who[i]) and (
                own is None or who[i] != own[i]):
            cell += f" ({who[i]})"
        text.append(cell)
    df[SINGULARITY] = text
    return df


def _cell(key: Key, value, sweep, digits: int) -> str:
    if key.column == "run_dir":
        return _rel(value, sweep) if sweep else _rel(value)
    if key.column == "config_hash":
        return (value or "")[:8]
    if key.column in ("start", "end") and isinstance(value, str):
        return value[:19]  # to the second (UTC); --csv and --json give it whole
    if key.column == "singularity_agent" or key.column == "job_num":
        return "-" if _missing(value) else str(int(float(value)))
    return _fmt(value, digits)


def cmd_list(args, df: pd.DataFrame) -> int:
    """``runs list``: one line per run, filtered; the exit status."""
    if args.status:
        df = df[df["status"] == args.status]
    if args.controller:
        df = df[df["controller"] == args.controller]
    if args.stage:
        df = df[df["stage"] == args.stage]
    df = with_singularity(where(df, args.where), None if args.json or args.csv else 4)
    keys = default_columns(df)
    wanted = [k for spec in args.columns or [] for k in spec.split(",") if k.strip()]
    if wanted:
        chosen = [key_of(df, k.lstrip("+")) for k in wanted]
        if all(w.startswith("+") for w in wanted):
            keys = keys + chosen
        elif any(k.column in ("run_dir", "job_num") for k in chosen):
            keys = chosen
        else:  # each row keeps a name
            keys = [keys[0]] + chosen
    if args.sort:
        key = key_of(df, args.sort.lstrip("-"))
        vals = values_of(df, key).map(_parse_value)
        num = pd.to_numeric(vals, errors="coerce")
        order = num if num.notna().any() else vals.astype(str)
        df = df.loc[order.sort_values(ascending=not args.sort.startswith("-"), kind="stable",
                                      na_position="last").index]
    cols = {k.label: values_of(df, k) for k in keys}
    for r in df[df["status"] == catalog.DAMAGED].itertuples():  # listed, marked, not as fact
        print(f"damaged: {r.error}", file=sys.stderr)
    if args.json or args.csv:
        out = pd.DataFrame({label: v.reset_index(drop=True) for label, v in cols.items()})
        print(out.to_json(orient="records", indent=2) if args.json
              else out.to_csv(index=False).rstrip())
        return 0
    sweep = _one_sweep(df)
    rows = [[_cell(k, cols[k.label].iloc[i], sweep, 4) for k in keys] for i in range(len(df))]
    if sweep is not None:
        print(f"sweep {_rel(sweep)}")
    print(table(rows, [k.label for k in keys], md=args.md))
    print(f"{len(df)} run(s)")
    return 0


def cmd_show(args, df: pd.DataFrame) -> int:
    """``runs show``: one run's record, verified; the exit status."""
    r = resolve(df, args.run)
    if _damaged(r):
        raise RunUnverified(r["error"])
    rp = Path(r["run_dir"]) / tracking.RECORD_NAME
    if not rp.is_file():  # every attempt failed: the latest failed attempt's (sealed) record
        rec = io.read_json(store.attempts(r["run_dir"])[-1])
        verified = "the record of the latest failed attempt (sealed)"
    else:
        rec = io.read_json(rp)
        if catalog.legacy(rec):
            verified = "no: written by an older version, without checksums"
        else:
            try:  # verified again as it is read (the catalog's digests are reused)
                rec = store.verified_run(r["run_dir"])
            except store.RunDamaged as exc:
                raise RunUnverified(str(exc)) from None
            verified = f"yes (sealed record, sha256 of {len(rec.get('files') or {})} files)"
    code = rec.get("code") or {}
    job = rec.get("job") or {}
    status = str(rec.get("status"))
    t_s, agent = catalog._singularity(rec)
    if status in ("singular", "diverged"):  # where it stopped
        if t_s is None or status == "diverged":
            t_s, agent = rec.get("event_time"), rec.get("event_agent")
        if t_s is not None:
            status += f" at t={t_s:.6g} s, agent {agent}"
    elif t_s is not None:  # the compare stage: its baseline run's singularity
        who = catalog._singular_controller(rec, t_s)
        status += (f" (singularity_time {t_s:.6g} s, agent {agent}"
                   + (f", of {who}" if who else "") + ")")
    lines = [
        ("run", _rel(r["run_dir"])),
        ("stage", rec.get("stage")),
        ("status", status),
        ("verified", verified),
        ("config hash", rec.get("config_hash")),
        ("code", (f"{code.get('git_commit')}{' (dirty)' if code.get('git_dirty') else ''}, "
                  f"stppc {code.get('package_version')}, fingerprint {code.get('fingerprint')}")),
        ("host", f"{rec.get('host')} pid {rec.get('pid', '-')}"),
        ("time", f"{rec.get('start')} -> {rec.get('end')} ({_fmt(rec.get('wall_time_s'))} s)"),
        ("job", " ".join(f"{k}={v}" for k, v in sorted(job.items())) or "-"),
        ("overrides", " ".join(rec.get("overrides") or []) or "-"),
        ("env", " ".join(f"{k}={v}" for k, v in sorted((rec.get("env") or {}).items())) or "-"),
        ("packages", " ".join(f"{k}={v}" for k, v in sorted((rec.get("packages") or {}).items()))),
        ("files", " ".join(rec.get("files") or []) or "-"),
    ]
    if rec.get("error"):
        lines.append(("error", rec["error"]))
    width = max(len(k) for k, _ in lines)
    print("\n".join(f"{k.ljust(width)}  {v}" for k, v in lines))
    metrics = rec.get("metrics") or {
        c[len("metric."):]: r[c] for c in r.index if c.startswith("metric.")}
    if metrics:
        print("\nmetrics")
        print(table([[k, _fmt(v)] for k, v in sorted(metrics.items())], ["Metric", "Value"]))
    if rec.get("traceback"):
        print("\n" + rec["traceback"].rstrip())
    if args.config:
        print("\nconfig")
        flat = catalog.flatten(rec.get("config") or {})
        print(table([[k, _fmt(v)] for k, v in flat.items()], ["Key", "Value"]))
    return 0


def _labels(rows) -> list[str]:
    """Short, distinct column labels: the last path parts of each run directory."""
    parts = [Path(r["run_dir"]).parts for r in rows]
    for k in range(min(2, min(len(p) for p in parts)), max(len(p) for p in parts) + 1):
        labels = ["/".join(p[-k:]) for p in parts]
        if len(set(labels)) == len(labels):
            return labels
    return [f"{lab}#{i + 1}" for i, lab in enumerate(labels)]


def beyond(a, b, rtol: float, atol: float) -> bool:
    """Whether ``b`` differs from ``a`` by more than ``atol + rtol * |a|`` (non-numbers: by
    inequality; missing vs present counts as a difference)."""
    miss_a, miss_b = _missing(a), _missing(b)
    if miss_a or miss_b:
        return miss_a != miss_b
    if _is_num(a) and _is_num(b):
        return abs(b - a) > atol + rtol * abs(a)
    return a != b


def compare_rows(rows, metrics, rtol: float, atol: float, changed: bool = False):
    """Rows of the comparison table and the number of marked changes. ``changed``: only the
    rows with a marked change, and per further run its value (``!`` appended when marked)
    instead of value and change."""
    out, marked = [], 0
    for m in metrics:
        vals = [r.get(m) for r in rows]
        line = [m.removeprefix("metric."), _fmt(vals[0])]
        flags = 0
        for v in vals[1:]:
            flag = beyond(vals[0], v, rtol, atol)
            flags += flag
            if changed:
                line.append(_fmt(v) + (" !" if flag else ""))
                continue
            numeric = _is_num(vals[0]) and _is_num(v)
            change = _fmt(v - vals[0]) if numeric else ("-" if not beyond(vals[0], v, 0, 0)
                                                        else "changed")
            line += [_fmt(v), change + (" !" if flag else "")]
        marked += flags
        if flags or not changed:
            out.append(line)
    return out, marked


def cmd_compare(args, df: pd.DataFrame) -> int:
    """``runs compare``: runs side by side, what differs marked; the exit status."""
    rows = [resolve(df, run) for run in args.runs]
    if len(rows) < 2:
        raise RunNotFound("compare needs at least two runs")
    if bad := [r for r in rows if _damaged(r)]:  # no number of theirs is compared as fact
        raise RunUnverified("; ".join(str(r["error"]) for r in bad))
    cols = set().union(*(set(r.index) for r in rows))
    if args.metric:
        wanted = [m for spec in args.metric for m in spec.split(",") if m]
        metrics = []
        for m in wanted:
            for c in (f"metric.{m}", m):
                if c in cols:
                    metrics.append(c)
                    break
            else:
                raise RunNotFound(f"unknown metric {m!r}; known: " + ", ".join(
                    sorted(c[len("metric."):] for c in cols if c.startswith("metric."))))
    else:
        metrics = [c for c in OUTCOME if c in cols] + sorted(
            c for c in cols if c.startswith("metric."))
    labels = _labels(rows)
    header = ["Metric", labels[0]]
    for lab in labels[1:]:
        header += [lab] if args.changed else [lab, "Change"]
    body, marked = compare_rows([r.to_dict() for r in rows], metrics, args.rtol, args.atol,
                                changed=args.changed)
    total = len(metrics) * (len(rows) - 1)
    if args.json:
        print(json.dumps({"runs": {lab: {"run_dir": r["run_dir"], "config_hash":
                                         r["config_hash"]} for lab, r in zip(labels, rows)},
                          "header": header, "rows": body, "marked": marked,
                          "rtol": args.rtol, "atol": args.atol}, indent=2, default=str))
        return 0
    for lab, r in zip(labels, rows):
        print(f"{lab}: {_rel(r['run_dir'])} (config {str(r['config_hash'])[:12]}, "
              f"{r['status']})")
    print()
    if body:
        print(table(body, header, md=args.md))
    else:
        print(f"no metric differs beyond the tolerance from {labels[0]}")
    print(f"\n! = change beyond atol + rtol*|{labels[0]}| (rtol={args.rtol:g}, "
          f"atol={args.atol:g}): {marked} of {total}")
    diff_cfg = [c for c in sorted(cols) if c.startswith("cfg.") and c != "cfg.out_dir"
                and any(beyond(rows[0].get(c), r.get(c), 0.0, 0.0) for r in rows[1:])]
    if diff_cfg:
        print("\nconfig differences")
        print(table([[c[len("cfg."):]] + [_fmt(r.get(c)) for r in rows] for c in diff_cfg],
                    ["Key"] + labels, md=args.md))
    return 0


def cmd_export(args, df: pd.DataFrame) -> int:
    """``runs export``: every run of the catalog to MLflow
    (:func:`stppc.store.mlflow_export.export`); the exit status."""
    if not args.mlflow:
        raise RunNotFound("export needs --mlflow URI (a tracking URI, or a directory for a "
                          "file: store)")
    try:
        summary = mlflow_export.export(df, args.mlflow, args.experiment
                                       or mlflow_export.DEFAULT_EXPERIMENT)
    except mlflow_export.ExportError as exc:
        raise RunNotFound(str(exc)) from None
    return EXIT_DAMAGED if summary.skipped else 0


# ------------------------------------------------------------------------------ command line

#: Options of every command, and of each command: (flags, argparse keywords).
COMMON = [
    (("--root",), {"action": "append", "metavar": "DIR",
                   "help": "directory to scan (repeatable; default: results, multirun, "
                           "outputs)"}),
    (("--catalog",), {"metavar": "PATH", "help": "catalog file --save writes"}),
    (("--save",), {"action": "store_true",
                   "help": "also write the catalog (default: nothing is written)"}),
]
OPTIONS = {
    "list": [
        (("--where",), {"action": "append", "metavar": "COND",
                        "help": "KEY=VALUE, KEY!=VALUE, KEY>VALUE, >=, <, <= (repeatable)"}),
        (("--columns",), {"action": "append", "metavar": "KEY,...",
                          "help": "columns to show instead (+KEY,... to add)"}),
        (("--sort",), {"metavar": "KEY", "help": "sort by KEY (--sort=-KEY: descending)"}),
        (("--status",), {}),
        (("--controller",), {}),
        (("--stage",), {}),
        (("--md",), {"action": "store_true", "help": "markdown table"}),
        (("--csv",), {"action": "store_true", "help": "CSV, full precision"}),
        (("--json",), {"action": "store_true", "help": "JSON records, full precision"}),
    ],
    "show": [
        (("--config",), {"action": "store_true", "help": "also print the resolved config"}),
    ],
    "compare": [
        (("--changed",), {"action": "store_true",
                          "help": "only what differs beyond the tolerance, compactly"}),
        (("--metric",), {"action": "append", "help": "metric name (repeatable, or a,b,c)"}),
        (("--rtol",), {"type": float, "default": 1e-6}),
        (("--atol",), {"type": float, "default": 1e-12}),
        (("--md",), {"action": "store_true", "help": "markdown table"}),
        (("--json",), {"action": "store_true", "help": "JSON output"}),
    ],
    "export": [
        (("--mlflow",), {"metavar": "URI", "help": "MLflow tracking URI, or a directory (a "
                                                   "file: store); needs stppc[mlflow]"}),
        (("--experiment",), {"metavar": "NAME", "help": "MLflow experiment (default: "
                                                        f"{mlflow_export.DEFAULT_EXPERIMENT})"}),
    ],
}
POSITIONALS = {"show": [("run", {})], "compare": [("runs", {"nargs": "+"})]}
#: Prefix of the destinations of options given before the command.
_PRE = "pre_"


def _add(p: argparse.ArgumentParser, spec, prefix: str = "") -> None:
    flags, kw = spec
    kw = dict(kw)
    dest = prefix + flags[0].lstrip("-").replace("-", "_")
    if kw.get("action") != "store_true":
        kw.setdefault("metavar", flags[0].lstrip("-").upper())
    p.add_argument(*flags, **{**kw, "dest": dest, "default": argparse.SUPPRESS})


def parser() -> argparse.ArgumentParser:
    """The command line. Every option is accepted before the command too (``--root DIR list``
    and ``list --root DIR`` are the same); values given before it get their own destinations
    and are merged by :func:`parse` (argparse would let the command's defaults overwrite
    them)."""
    ap = argparse.ArgumentParser(prog="python -m stppc.store.runs",
                                 description=__doc__.split("\n\n")[0], epilog=__doc__.split(
                                     "\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    seen = set()
    for spec in COMMON + [s for specs in OPTIONS.values() for s in specs]:
        if spec[0] not in seen:
            seen.add(spec[0])
            _add(ap, spec, _PRE)
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="{list,show,compare,export}")
    helps = {"list": "list runs", "show": "show one run record",
             "compare": "metrics of runs side by side",
             "export": "log every run to MLflow"}
    for cmd, specs in OPTIONS.items():
        sp = sub.add_parser(cmd, help=helps[cmd], description=helps[cmd])
        for name, kw in POSITIONALS.get(cmd, []):
            sp.add_argument(name, **kw)
        for spec in COMMON + specs:
            _add(sp, spec)
    return ap


def parse(argv=None) -> argparse.Namespace:
    """Parse the command line (:func:`parser`), options anywhere: before or after the
    command and between the runs of ``compare``."""
    ap = parser()
    args, rest = ap.parse_known_args(argv)
    if args.cmd == "compare":  # argparse stops a positional list at the first option
        args.runs = list(args.runs) + [a for a in rest if not a.startswith("-")]
        rest = [a for a in rest if a.startswith("-")]
    if rest:
        ap.error(f"unrecognized arguments: {' '.join(rest)}")
    known = {spec[0][0].lstrip("-").replace("-", "_"): spec for spec in COMMON + OPTIONS[args.cmd]}
    for name, value in list(vars(args).items()):
        if not name.startswith(_PRE):
            continue
        delattr(args, name)
        base = name[len(_PRE):]
        if base not in known:
            ap.error(f"--{base.replace('_', '-')} is not an option of {args.cmd}")
        if known[base][1].get("action") == "append":
            setattr(args, base, value + getattr(args, base, []))
        elif not hasattr(args, base):
            setattr(args, base, value)
    for base, (_, kw) in known.items():
        if not hasattr(args, base):
            default = kw.get("default", False if kw.get("action") == "store_true" else None)
            setattr(args, base, default)
    return args


def main(argv=None) -> int:
    """``python -m stppc.store.runs``: the exit status."""
    args = parse(argv)
    try:
        df = load_catalog(args.root, args.catalog, save=args.save)
        return {"list": cmd_list, "show": cmd_show, "compare": cmd_compare,
                "export": cmd_export}[args.cmd](args, df)
    except RunNotFound as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_NOT_FOUND
    except RunUnverified as exc:
        print(f"error: does not verify: {exc}", file=sys.stderr)
        return EXIT_DAMAGED


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except BrokenPipeError:  # the output piped into head and the like, which closed it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(0) from None
