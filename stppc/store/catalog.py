"""The run catalog: one row per run directory, rebuilt by scanning for ``run.json`` (an I/O
module, like :mod:`stppc.store.io` and :mod:`stppc.store.tracking`). A run directory that holds no
committed run because every attempt failed is listed with its latest failed attempt.

Parallel jobs never write a shared file: each job writes only its own run directory, and the
catalog is derived from the run records afterwards, so it cannot lose a run that finished (a
finished run is one with a record) and cannot hold a duplicate (one record per directory).
A rebuild reads only the small JSON records; it writes the catalog atomically.

Columns (every one, with meaning and unit: ``docs/CATALOG.md``): the record's fields
(``run_dir, stage, status, singularity_time, singularity_agent, ...``), the Hydra job (``job_num``, ``job_name``, ...), the headline metrics as ``metric.<name>``, the
resolved config flattened as ``cfg.<dotted.key>`` (lists and mappings as JSON text), the
command-line overrides as typed as ``override.<key>`` (text), package versions as
``pkg.<name>`` and the thread settings as ``env.<name>``. Rows are in job order: runs of one
sweep together, by job number; the sweeps and single runs by start time. Records and
catalogs of older versions are read too (:func:`upgrade`).

``python -m stppc.store.catalog [--root DIR ...] [--out PATH]`` rebuilds ``results/catalog.parquet``
from ``results/``, ``multirun/`` and ``outputs/``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import pandas as pd

from ..engine import progress
from . import commit as store
from . import io, tracking

__all__ = [
    "ALIASES",
    "BASE_COLUMNS",
    "CATALOG_PATH",
    "DAMAGED",
    "DEFAULT_ROOTS",
    "IDENTITY",
    "PREFIXES",
    "NotACatalog",
    "build",
    "count_records",
    "damage_of",
    "damaged_row",
    "flatten",
    "legacy",
    "load",
    "main",
    "missing_root",
    "order",
    "override_items",
    "record_dirs",
    "record_files",
    "row",
    "upgrade",
]

CATALOG_PATH = Path("results") / "catalog.parquet"
DEFAULT_ROOTS = ("results", "multirun", "outputs")
#: The fixed columns, in this order; ``docs/CATALOG.md`` says what each holds and in which
#: unit (its table lists exactly these, tested), then the prefixed ones (:data:`PREFIXES`).
BASE_COLUMNS = ["run_dir", "stage", "status", "singularity_time", "singularity_agent",
                "singularity_controller", "event_time", "event_agent", "config_hash", "controller", "job_num",
                "job_name", "job_id", "launcher", "sweep_dir", "overrides", "git_commit",
                "git_dirty", "package_version", "code_fingerprint", "host", "start", "end",
                "wall_time_s", "n_samples", "error", "record_mtime_ns", "record_size"]
PREFIXES = ("metric.", "cfg.", "override.", "pkg.", "env.")
#: Other names of columns, accepted wherever a column is named (``python -m stppc.store.runs``):
#: the record's own dotted names (``job.num`` is the catalog's ``job_num``).
ALIASES = {"job.num": "job_num", "job.name": "job_name", "job.id": "job_id",
           "job.launcher": "launcher", "job.sweep_dir": "sweep_dir",
           "code.git_commit": "git_commit", "code.git_dirty": "git_dirty",
           "code.fingerprint": "code_fingerprint", "code.package_version": "package_version",
           "wall_time": "wall_time_s"}


def record_dirs(roots) -> list[Path]:
    """Every directory below ``roots`` (or a root itself) that holds a run record, sorted;
    hidden directories (``.submitit``, ``.numba_cache``, ...) are skipped."""
    found = set()
    for root in [roots] if isinstance(roots, (str, Path)) else roots:
        root = Path(root)
        if not root.is_dir():
            continue
        for here, dirs, files in os.walk(root):
            dirs[:] = [d for d in dirs if not d.startswith(".")]
            if tracking.RECORD_NAME in files:
                found.add(Path(here).resolve())
    return sorted(found)


def record_files(roots) -> list[tuple[Path, Path]]:
    """``(run_dir, record)`` of every run below ``roots``: its ``run.json``, or, for a run
    directory that was never committed because every attempt failed, the latest failed
    attempt's record in its sidecar (:func:`stppc.store.commit.attempts`)."""
    out = [(d, d / tracking.RECORD_NAME) for d in record_dirs(roots)]
    for root in [roots] if isinstance(roots, (str, Path)) else roots:
        root = Path(root)
        if not root.is_dir():
            continue
        for here, dirs, _files in os.walk(root):
            sides = [d for d in dirs if d.startswith(".") and d.endswith(store.SIDECAR_SUFFIX)]
            dirs[:] = [d for d in dirs if not d.startswith(".")]
            for side in sides:
                run = (Path(here) / side[1:-len(store.SIDECAR_SUFFIX)]).resolve()
                tried = store.attempts(run)
                if tried and not (run / tracking.RECORD_NAME).is_file():
                    out.append((run, tried[-1]))
    return sorted(set(out))


def count_records(root) -> int:
    """Number of run directories below ``root``."""
    return len(record_dirs(root))


def flatten(mapping: dict, prefix: str = "") -> dict:
    """Nested mapping -> ``{"a.b.c": value}``; lists are kept whole as JSON text."""
    out = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, (list, tuple, dict)):
            out[name] = json.dumps(value, sort_keys=True, default=str)
        else:
            out[name] = value
    return out


def _fallback_metrics(rec: dict, run_dir: Path) -> dict:
    """Headline metrics of a simulate record written before records carried them."""
    path = run_dir / "trajectories.parquet"
    if rec.get("stage") != "simulate" or not path.is_file():
        return {}
    try:
        return tracking.headline_metrics(io.read_parquet(path), rec.get("config") or {})
    except (io.CorruptFileError, KeyError, ValueError):
        return {}


def override_items(overrides) -> list[tuple[str, str]]:
    """``(key, value)`` of command-line overrides as typed: ``saturation.u_max=21`` ->
    ``("saturation.u_max", "21")``, ``aux=off`` -> ``("aux", "off")``; the ``+``, ``++`` and
    ``~`` prefixes are dropped (a deletion ``~key`` has the value None)."""
    out = []
    for text in overrides or []:
        key, sep, value = str(text).partition("=")
        deleted = key.startswith("~")
        key = key.lstrip("+~").strip()
        if key:
            out.append((key, None if deleted or not sep else value))
    return out


def _singularity(rec: dict) -> tuple:
    """(time, agent) of a singular run; records written before ``singularity_time`` existed
    say it with ``status`` and ``event_time``."""
    if "singularity_time" in rec or "singularity_agent" in rec:
        return rec.get("singularity_time"), rec.get("singularity_agent")
    if rec.get("status") == "singular":
        return rec.get("event_time"), rec.get("event_agent")
    return None, None


def _singular_controller(rec: dict, sing_t) -> str | None:
    """The controller whose error met its bound: as recorded, else (records written before
    it was) the baseline's for a compare run, whose singularity is its baseline's, and the
    run's own controller for the other stages."""
    if sing_t is None or (isinstance(sing_t, float) and math.isnan(sing_t)):
        return None
    if rec.get("singularity_controller"):
        return rec["singularity_controller"]
    cfg = rec.get("config") or {}
    part = "baseline" if rec.get("stage") == "compare" else "controller"
    return (cfg.get(part) or {}).get("name")


def row(rec: dict, run_dir: Path, stat: os.stat_result | None = None,
        metrics: dict | None = None) -> dict:
    """One catalog row from one run record."""
    code = rec.get("code") or {}
    job = rec.get("job") or {}
    cfg = rec.get("config") or {}
    sing_t, sing_a = _singularity(rec)
    out = {
        "run_dir": str(run_dir),
        "stage": rec.get("stage"),
        "status": rec.get("status"),
        "singularity_time": sing_t,
        "singularity_agent": sing_a,
        # whose singularity: the compare stage records its baseline's beside STPPC's status
        "singularity_controller": _singular_controller(rec, sing_t),
        "event_time": rec.get("event_time"),
        "event_agent": rec.get("event_agent"),
        "config_hash": rec.get("config_hash"),
        "controller": (cfg.get("controller") or {}).get("name"),
        "job_num": job.get("num"),
        "job_name": job.get("name"),
        "job_id": job.get("id"),
        "launcher": job.get("launcher"),
        "sweep_dir": job.get("sweep_dir"),
        "overrides": " ".join(rec.get("overrides") or []),
        "git_commit": code.get("git_commit"),
        "git_dirty": code.get("git_dirty"),
        "package_version": code.get("package_version"),
        "code_fingerprint": code.get("fingerprint"),
        "host": rec.get("host"),
        "start": rec.get("start"),
        "end": rec.get("end"),
        "wall_time_s": rec.get("wall_time_s"),
        "n_samples": rec.get("n_samples"),
        "error": rec.get("error"),
        "record_mtime_ns": stat.st_mtime_ns if stat else None,
        "record_size": stat.st_size if stat else None,
    }
    metrics = rec.get("metrics") if metrics is None else metrics
    out.update(flatten(metrics or {}, "metric."))
    out.update(flatten(cfg, "cfg."))
    out.update({f"override.{k}": v for k, v in override_items(rec.get("overrides"))})
    out.update(flatten(rec.get("packages") or {}, "pkg."))
    out.update(flatten(rec.get("env") or {}, "env."))
    return out


#: Status of a run whose record or files do not verify (:func:`damage_of`).
DAMAGED = "damaged"
#: Record fields a damaged run's row keeps: where it is and which sweep and job it belongs to,
#: not what it says it computed.
IDENTITY = ("stage", "job_num", "job_name", "job_id", "launcher", "sweep_dir")


def legacy(rec: dict) -> bool:
    """Whether a record was written by an older version, without a seal or checksums: it is
    read as recorded (``python -m stppc.store.runs show`` says it is unverified); every record the
    store commits now is sealed, and an edit of one shows."""
    return "record_sha256" not in rec


def damage_of(run_dir: Path, record_path: Path, rec: dict) -> str | None:
    """Why the run of ``record_path`` does not verify (naming the file), or None: a committed
    run through the store's verified-read path (:func:`stppc.store.commit.run_state`: seal, every
    file's sha256, no unlisted file, each child); a failed attempt's record (no files) by its
    seal."""
    if legacy(rec):  # nothing to check it against: read as recorded (see :func:`legacy`)
        return None
    if record_path == run_dir / tracking.RECORD_NAME:
        if "children" in rec and store.holder(run_dir, store.SWEEP_LOCK_NAME) is not None:
            return None  # a sweep being written: its writer commits the record next
        state, _, why = store.run_state(run_dir)
        return why if state == "damaged" else None
    if "record_sha256" in rec and rec["record_sha256"] != store.seal_of(rec):
        return f"{record_path}: the record was altered after it was written (seal differs)"
    return None


def damaged_row(rec: dict, run_dir: Path, why: str, stat: os.stat_result | None = None) -> dict:
    """The row of a run that does not verify: status :data:`DAMAGED`, the reason in
    ``error``, its place (directory, sweep, job) and nothing it claims to have computed."""
    out = dict.fromkeys(BASE_COLUMNS)
    full = row(rec, run_dir, stat, metrics={})
    out.update({k: full[k] for k in ("run_dir", *IDENTITY, "record_mtime_ns", "record_size")})
    out.update(status=DAMAGED, error=why)
    return out


def _uniform(col: pd.Series) -> pd.Series:
    """One parquet-storable type per column: numbers, booleans and strings stay as they are;
    a column mixing kinds (e.g. a scalar limit in one run, a per-agent list in another)
    becomes JSON text throughout."""
    values = col.dropna()
    kinds = {bool if isinstance(v, bool) else (float if isinstance(v, (int, float)) else
             str if isinstance(v, str) else object) for v in values}
    if not kinds:
        return col.astype("object")
    if kinds == {bool}:
        return col.astype("boolean")
    if kinds == {float}:
        if all(isinstance(v, int) for v in values):
            return col.astype("Int64")
        return col.astype("float64")
    if kinds == {str}:
        return col
    return col.map(lambda v: v if v is None or (isinstance(v, float) and math.isnan(v))
                   else v if isinstance(v, str) else json.dumps(v, default=str))


def _previous_metrics(path) -> dict:
    """Metrics of the existing catalog keyed by (run_dir, record mtime, size), so a rebuild
    does not reread trajectories for records that have not changed."""
    path = Path(path)
    if not path.is_file():
        return {}
    try:
        old = io.read_parquet(path)
    except io.CorruptFileError:
        return {}
    cols = [c for c in old.columns if c.startswith("metric.")]
    if not {"run_dir", "record_mtime_ns", "record_size"} <= set(old.columns):
        return {}
    out = {}
    for r in old[["run_dir", "record_mtime_ns", "record_size", *cols]].itertuples(index=False):
        vals = {c[len("metric."):]: v for c, v in zip(cols, r[3:]) if pd.notna(v)}
        out[(r[0], r[1], r[2])] = vals
    return out


def build(roots=DEFAULT_ROOTS, out=CATALOG_PATH, cache=None) -> pd.DataFrame:
    """Scan ``roots`` for run records and return the catalog in job order (:func:`order`).

    Parameters
    ----------
    roots : path or sequence of paths
        Directories to scan (a run directory itself counts).
    out : path or None
        Write the catalog there (atomically); None: keep it in memory only.
    cache : path, optional
        An earlier catalog whose metrics of unchanged records are taken instead of rereading
        trajectories (default: ``out``).

    An unreadable record (or one that is not a JSON object) is reported and left out; a run
    that does not verify (:func:`damage_of`) is listed with status ``damaged`` and the reason
    in ``error``, without its numbers.
    """
    found = record_files(roots)
    cache = out if cache is None else cache
    cached = _previous_metrics(cache) if cache is not None else {}
    rows, sweeps = [], []
    for d, path in progress.track(found, desc="catalog", unit="run"):
        try:
            stat = path.stat()
            rec = io.read_json(path)
        except (OSError, io.CorruptFileError) as exc:
            tracking._warn(f"skipping {path}: {exc}")
            continue
        if not isinstance(rec, dict):
            tracking._warn(f"skipping {path}: not a run record (a JSON "
                           f"{type(rec).__name__ if rec is not None else 'null'})")
            continue
        if why := damage_of(d, path, rec):
            rows.append(damaged_row(rec, d, why, stat))
            continue
        metrics = None
        if "metrics" not in rec:
            key = (str(d), stat.st_mtime_ns, stat.st_size)
            metrics = cached[key] if key in cached else _fallback_metrics(rec, d)
        rows.append(row(rec, d, stat, metrics))
        sweeps.append(((rec.get("job") or {}).get("sweep_identity"), rows[-1]))
    _warn_mixed_sweeps(sweeps)
    # object columns: a column of ints with gaps stays ints (Int64), not floats
    df = _columns(pd.DataFrame(rows, columns=None if rows else BASE_COLUMNS, dtype=object))
    df = order(pd.DataFrame({c: _uniform(df[c]) for c in df.columns}))
    if out is not None:
        io.write_parquet(df, out)
    return df


def _warn_mixed_sweeps(sweeps) -> None:
    """Warn when the job runs of one sweep directory come from different sweeps (``sweeps``:
    (sweep identity of the record, catalog row) pairs; an identity differs, or some records
    have none: written before the directory was bound to one sweep): the listing would count
    them as one sweep."""
    by_dir: dict = {}
    for ident, r in sweeps:
        if r.get("sweep_dir"):
            by_dir.setdefault(r["sweep_dir"], {}).setdefault(ident, []).append(
                r.get("job_num"))
    for sweep, groups in by_dir.items():
        if len(groups) > 1:
            parts = "; ".join(f"jobs {', '.join(str(n) for n in sorted(nums, key=str))}"
                              for nums in groups.values())
            tracking._warn(f"{sweep} holds the jobs of {len(groups)} different sweeps "
                           f"({parts}); they are not one sweep")


def _columns(df: pd.DataFrame) -> pd.DataFrame:
    """The base columns first (added empty where missing), then the prefixed ones by prefix
    (:data:`PREFIXES`) and name."""
    for c in BASE_COLUMNS:
        if c not in df.columns:
            df[c] = None
    extra = sorted(c for c in df.columns if c not in BASE_COLUMNS)
    extra.sort(key=lambda c: next((i for i, p in enumerate(PREFIXES) if c.startswith(p)),
                                  len(PREFIXES)))
    return df[BASE_COLUMNS + extra]


def order(df: pd.DataFrame) -> pd.DataFrame:
    """Rows in job order: the runs of one sweep together and by job number (job 10 after job
    9, whatever order they finished in), sweeps and single runs by their first start time,
    then by directory."""
    if df.empty:
        return df.reset_index(drop=True)
    group = df["sweep_dir"].where(df["sweep_dir"].notna(), df["run_dir"]).astype(str)
    start = df["start"].astype("string")
    key = pd.DataFrame({
        "first": start.groupby(group).transform("min").fillna("~"),
        "group": group,
        "job": pd.to_numeric(df["job_num"], errors="coerce"),
        "start": start.fillna("~"),
        "run_dir": df["run_dir"].astype(str),
    })
    idx = key.sort_values(["first", "group", "job", "start", "run_dir"], kind="stable",
                          na_position="last").index
    return df.loc[idx].reset_index(drop=True)


def upgrade(df: pd.DataFrame) -> pd.DataFrame:
    """A catalog of an older version in today's schema: every base column (missing ones
    empty), ``singularity_time``/``singularity_agent`` derived from ``status`` and
    ``event_time``/``event_agent`` where they were not recorded, and job order."""
    df = df.copy()
    had_singularity = "singularity_time" in df.columns
    df = _columns(df)
    if not had_singularity and len(df):
        singular = df["status"] == "singular"
        df["singularity_time"] = pd.to_numeric(df["event_time"], errors="coerce").where(singular)
        df["singularity_agent"] = pd.to_numeric(df["event_agent"],
                                                errors="coerce").where(singular).astype("Int64")
    if len(df):  # a catalog written before singularity_controller was a column
        own = df["controller"].where(df["stage"] != "compare", df.get("cfg.baseline.name"))
        df["singularity_controller"] = df["singularity_controller"].where(
            df["singularity_controller"].notna() | df["singularity_time"].isna(), own)
    return order(df)


class NotACatalog(ValueError):
    """A catalog file that is damaged or not a catalog (the message names the file)."""


def load(path=CATALOG_PATH) -> pd.DataFrame:
    """Read a catalog written by :func:`build` (of this or an older version: :func:`upgrade`);
    raises :class:`NotACatalog` naming the file when it is damaged or holds another table."""
    try:
        df = io.read_parquet(path)
    except io.CorruptFileError as exc:
        raise NotACatalog(f"{path}: not a readable catalog ({exc})") from None
    if "run_dir" not in df.columns:
        raise NotACatalog(f"{path}: not a run catalog (no run_dir column)")
    return upgrade(df)


def missing_root(roots) -> str | None:
    """The message for the first of ``roots`` (given by the user: ``--root``) that is not a
    directory, which would otherwise read as an empty store; None when all are. The default
    roots are not checked: a fresh checkout has none of them."""
    for root in roots or ():
        if not Path(root).is_dir():
            return f"--root {root}: no such directory"
    return None


def main(argv=None) -> int:
    """``python -m stppc.store.catalog``: rebuild the run catalog; the exit status."""
    ap = argparse.ArgumentParser(prog="python -m stppc.store.catalog", description=__doc__.split(
        "\n\n")[0])
    ap.add_argument("--root", action="append", help="directory to scan (repeatable; default: "
                    + ", ".join(DEFAULT_ROOTS) + ")")
    ap.add_argument("--out", default=str(CATALOG_PATH), help="catalog path (default: %(default)s)")
    args = ap.parse_args(argv)
    if msg := missing_root(args.root):
        print(f"error: {msg}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.is_dir():
        print(f"error: --out {args.out}: is a directory; a catalog file is needed",
              file=sys.stderr)
        return 2
    if out.is_file():  # a table of another kind is not replaced; a damaged catalog is
        try:
            load(out)
        except NotACatalog as exc:
            if "no run_dir column" in str(exc):
                print(f"error: --out {exc}; choose another path", file=sys.stderr)
                return 2
            tracking._warn(f"{exc}; rebuilding it")
    df = build(args.root or DEFAULT_ROOTS, args.out)
    counts = df["status"].value_counts().to_dict() if len(df) else {}
    print(f"catalog: {len(df)} runs {counts} -> {args.out}")
    bad = df[df["status"] == DAMAGED] if len(df) else df
    for r in bad.itertuples():
        print(f"damaged: {r.error}", file=sys.stderr)
    return 1 if len(bad) else 0


if __name__ == "__main__":
    raise SystemExit(main())
