"""Look at runs: ``python -m stppc.runs list | show RUN | compare RUN...``.

``RUN`` is a run directory or a prefix of a config hash. The commands read the catalog, which
they first rebuild (cheaply) from the run records under ``results/``, ``multirun/`` and
``outputs/`` (``--root DIR`` to scan other places; the shared ``results/catalog.parquet`` is
rewritten only when the default roots are scanned).

``list [--status S] [--controller C] [--stage S] [--where key=value ...]``
    One line per run: directory, short hash, stage, status, controller, start, wall time and
    the config keys that differ between the listed runs. ``key`` is a config key
    (``saturation.u_max``) or a catalog column (``host``, ``git_commit``, ...).
``show RUN [--config]``
    The run record: status, provenance, job, thread settings, headline metrics, files.
``compare RUN... [--metric M ...] [--rtol X] [--atol Y]``
    Metrics side by side in the shape of ``dvc metrics diff``: one row per metric, one column
    per run and the change from the first run; a change beyond ``atol + rtol * |first|`` is
    marked ``!``. Then the config keys that differ.
"""

from __future__ import annotations

import argparse
import json
import math
import numbers
import os
import sys
from pathlib import Path

import pandas as pd

from . import catalog, io, tracking

EXIT_NOT_FOUND = 2
#: Record fields compared next to the headline metrics.
OUTCOME = ("status", "event_time")


class RunNotFound(LookupError):
    pass


# ------------------------------------------------------------------------------ catalog access

def load_catalog(roots=None, path=None) -> pd.DataFrame:
    """Rebuild the catalog of ``roots`` (default: the standard roots, written to ``path`` or
    ``results/catalog.parquet``); with explicit roots and no path it stays in memory."""
    if roots:
        return catalog.build(roots, out=path)
    return catalog.build(catalog.DEFAULT_ROOTS, out=path or catalog.CATALOG_PATH)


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
        st = (p / tracking.RECORD_NAME).stat()
        one = pd.DataFrame([catalog.row(io.read_json(p / tracking.RECORD_NAME), p.resolve(), st)])
        return one.iloc[0]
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


def _rel(path) -> str:
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    return str(path) if rel.startswith("..") else rel


def _missing(v) -> bool:
    return v is None or v is pd.NA or (isinstance(v, float) and math.isnan(v))


def _is_num(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and not _missing(v) \
        and type(v).__name__ != "bool_"


def _fmt(v) -> str:
    if _missing(v):
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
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


# ------------------------------------------------------------------------------------- filters

def _parse_value(text: str):
    try:
        return json.loads(text)
    except (json.JSONDecodeError, ValueError):
        return text


def _same(a, b) -> bool:
    if isinstance(a, str):
        a = _parse_value(a)
    if isinstance(b, bool) or type(a).__name__ in ("bool", "bool_"):
        return str(a).lower() == str(b).lower()
    if _is_num(a) and _is_num(b):
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
    return a == b


def column_for(df: pd.DataFrame, key: str) -> str:
    """Catalog column of a user key: the column itself, else ``cfg.<key>``,
    else ``metric.<key>``."""
    for c in (key, f"cfg.{key}", f"metric.{key}"):
        if c in df.columns:
            return c
    raise RunNotFound(f"unknown key {key!r} (not a catalog column, config key or metric)")


def where(df: pd.DataFrame, conditions) -> pd.DataFrame:
    """Rows whose ``key`` equals ``value`` for every ``key=value`` (numbers compare as
    numbers, lists as lists: ``controller.c=[52,58]`` matches ``[52.0, 58.0]``)."""
    for cond in conditions or []:
        key, sep, text = cond.partition("=")
        if not sep:
            raise RunNotFound(f"--where needs key=value, got {cond!r}")
        col = column_for(df, key.strip())
        want = _parse_value(text.strip())
        mask = df[col].map(lambda v, w=want: not _missing(v) and _same(v, w))
        df = df[mask.astype(bool)]
    return df


def varying_config(df: pd.DataFrame, limit: int = 6) -> list[str]:
    """Config columns whose value differs between the rows (the swept keys)."""
    cols = [c for c in df.columns if c.startswith("cfg.") and c != "cfg.out_dir"]
    return [c for c in cols if df[c].astype(str).nunique(dropna=False) > 1][:limit]


# ------------------------------------------------------------------------------------ commands

def cmd_list(args, df: pd.DataFrame) -> int:
    if args.status:
        df = df[df["status"] == args.status]
    if args.controller:
        df = df[df["controller"] == args.controller]
    if args.stage:
        df = df[df["stage"] == args.stage]
    df = where(df, args.where)
    extra = varying_config(df)
    header = ["run", "hash", "stage", "status", "controller", "start", "wall_s"] + [
        c[len("cfg."):] for c in extra]
    rows = [[_rel(r["run_dir"]), (r["config_hash"] or "")[:8], _fmt(r["stage"]),
             _fmt(r["status"]), _fmt(r["controller"]), _fmt(r["start"]),
             _fmt(r["wall_time_s"])] + [_fmt(r[c]) for c in extra] for _, r in df.iterrows()]
    print(table(rows, header, md=args.md))
    print(f"{len(df)} run(s)")
    return 0


def cmd_show(args, df: pd.DataFrame) -> int:
    r = resolve(df, args.run)
    rec = io.read_json(Path(r["run_dir"]) / tracking.RECORD_NAME)
    code = rec.get("code") or {}
    job = rec.get("job") or {}
    lines = [
        ("run", _rel(r["run_dir"])),
        ("stage", rec.get("stage")),
        ("status", rec.get("status") + (f" at t={rec['event_time']:.6g} s, agent "
                                       f"{rec.get('event_agent')}"
                                       if rec.get("event_time") is not None else "")),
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


def compare_rows(rows, metrics, rtol: float, atol: float):
    """Rows of the comparison table and the number of marked changes."""
    out, marked = [], 0
    for m in metrics:
        vals = [r.get(m) for r in rows]
        line = [m.removeprefix("metric."), _fmt(vals[0])]
        for v in vals[1:]:
            numeric = _is_num(vals[0]) and _is_num(v)
            change = _fmt(v - vals[0]) if numeric else ("-" if not beyond(vals[0], v, 0, 0)
                                                        else "changed")
            flag = beyond(vals[0], v, rtol, atol)
            marked += flag
            line += [_fmt(v), change + (" !" if flag else "")]
        out.append(line)
    return out, marked


def cmd_compare(args, df: pd.DataFrame) -> int:
    rows = [resolve(df, run) for run in args.runs]
    if len(rows) < 2:
        raise RunNotFound("compare needs at least two runs")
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
        metrics = list(OUTCOME) + sorted(c for c in cols if c.startswith("metric."))
    labels = _labels(rows)
    header = ["Metric", labels[0]]
    for lab in labels[1:]:
        header += [lab, "Change"]
    body, marked = compare_rows([r.to_dict() for r in rows], metrics, args.rtol, args.atol)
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
    print(table(body, header, md=args.md))
    print(f"\n! = change beyond atol + rtol*|{labels[0]}| (rtol={args.rtol:g}, "
          f"atol={args.atol:g}): {marked} of {len(body) * (len(rows) - 1)}")
    diff_cfg = [c for c in sorted(cols) if c.startswith("cfg.") and c != "cfg.out_dir"
                and any(beyond(rows[0].get(c), r.get(c), 0.0, 0.0) for r in rows[1:])]
    if diff_cfg:
        print("\nconfig differences")
        print(table([[c[len("cfg."):]] + [_fmt(r.get(c)) for r in rows] for c in diff_cfg],
                    ["Key"] + labels, md=args.md))
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m stppc.runs",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", action="append", help="directory to scan (repeatable)")
    ap.add_argument("--catalog", help="catalog file to (re)write")
    sub = ap.add_subparsers(dest="cmd", required=True)
    ls = sub.add_parser("list", help="list runs")
    ls.add_argument("--status")
    ls.add_argument("--controller")
    ls.add_argument("--stage")
    ls.add_argument("--where", action="append", metavar="KEY=VALUE")
    ls.add_argument("--md", action="store_true", help="markdown table")
    sh = sub.add_parser("show", help="show one run record")
    sh.add_argument("run")
    sh.add_argument("--config", action="store_true", help="also print the resolved config")
    cp = sub.add_parser("compare", help="metrics of runs side by side")
    cp.add_argument("runs", nargs="+")
    cp.add_argument("--metric", action="append", help="metric name (repeatable, or a,b,c)")
    cp.add_argument("--rtol", type=float, default=1e-6)
    cp.add_argument("--atol", type=float, default=1e-12)
    cp.add_argument("--md", action="store_true", help="markdown table")
    cp.add_argument("--json", action="store_true", help="JSON output")
    return ap


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        df = load_catalog(args.root, args.catalog)
        return {"list": cmd_list, "show": cmd_show, "compare": cmd_compare}[args.cmd](args, df)
    except RunNotFound as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_NOT_FOUND


if __name__ == "__main__":
    raise SystemExit(main())
