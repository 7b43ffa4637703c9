"""Export the catalogued runs to MLflow: ``python -m stppc.store.runs export --mlflow URI``.

Every run the catalog lists (:mod:`stppc.store.catalog`, the roots of ``runs list``) becomes one
MLflow run in one experiment (default :data:`DEFAULT_EXPERIMENT`, ``--experiment NAME``).
``URI`` is a tracking URI (``file:``, ``http(s):``, ``sqlite:`` where its packages are
installed) or a directory, taken as a ``file:`` store. MLflow is an optional extra
(``pip install -e '.[mlflow]'``, the ``mlflow-skinny`` package), imported only here and only
when an export runs.

What an MLflow run holds (``docs/CATALOG.md``, "Exporting to MLflow"):

- params: the resolved config flattened to dotted keys (:func:`params_of`; lists and mappings
  as JSON text; a value past MLflow's length limit is cut and says so, the whole config is the
  artifact ``config.json``);
- metrics (:func:`metrics_of`), step 0, timestamp the run's end: the record's headline metrics
  under their own names (worst follower, the catalog's ``metric.*``) and, where the run wrote
  ``metrics.parquet``, every row of it: ``<run>/<metric>`` for a run-level value (agent 0) and
  ``<run>/agent<k>/<metric>`` for follower ``k`` (no reduction: which follower is worst
  depends on the metric's direction, which the analysis layer knows);
- tags (:func:`tags_of`): stage, status, controller, config hash, code fingerprint, git
  commit and dirty flag, singularity time, agent and controller, the Hydra job, overrides,
  host, times, ``pkg.*`` and ``env.*`` as in the catalog, and a compare run's claim verdicts
  as ``verdict.claim<k>``;
- artifacts: the record ``run.json``, ``config.json`` and every PNG figure the record lists
  (verified with the run), under ``figures/``.

An export is idempotent: each MLflow run carries the stppc run's identity as the tag
:data:`KEY_TAG` (:func:`run_key`: the run directory and its record's seal, so a recomputed
run is a new MLflow run), set last, once the run is complete; runs already there with that
tag are skipped. A run that does not verify (:mod:`stppc.store.commit`: the same check that
marks it ``damaged`` in ``runs list``), or a record of an older version without checksums, is
never exported.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import sys
import tempfile
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from urllib.parse import urlparse

from . import catalog, io, tracking
from . import commit as store

__all__ = [
    "DEFAULT_EXPERIMENT",
    "FIGURES",
    "INSTALL_HINT",
    "KEY_TAG",
    "RECORD_TAGS",
    "ExportError",
    "Summary",
    "export",
    "metric_key",
    "metrics_of",
    "params_of",
    "run_key",
    "tags_of",
    "tracking_uri",
]

#: The experiment the runs go to without ``--experiment``.
DEFAULT_EXPERIMENT = "stppc"
#: The artifact directory of a run's PNG figures.
FIGURES = "figures"
#: The tag holding the stppc run's identity (:func:`run_key`).
KEY_TAG = "stppc.run_key"
#: What to do when the package is missing.
INSTALL_HINT = "pip install -e '.[mlflow]'"
#: Catalog columns logged as tags under their own names.
RECORD_TAGS = ("stage", "status", "controller", "config_hash", "code_fingerprint",
               "git_commit", "git_dirty", "package_version", "singularity_time",
               "singularity_agent", "singularity_controller", "event_time", "event_agent",
               "job_num", "job_name", "job_id", "launcher", "sweep_dir", "overrides", "host",
               "start", "end", "wall_time_s", "n_samples", "error")
#: MLflow's limits (``mlflow.utils.validation``): a param value's length, a tag value's, the
#: params or tags and the metrics of one batch.
_PARAM_LEN, _TAG_LEN, _PER_BATCH, _METRICS_PER_BATCH = 6000, 8000, 100, 1000
_CUT = " ... (cut: the whole value is in config.json)"
#: MLflow statuses of the stppc ones (a singular or diverged run finished its computation).
_STATUS = {"failed": "FAILED"}


class ExportError(RuntimeError):
    """Bad input to an export (missing package, unusable tracking URI or experiment): one
    line, nothing written."""


@dataclass
class Summary:
    """What one export did: run directories logged, already there, skipped (with why)."""

    logged: list[str] = field(default_factory=list)
    present: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)


# ------------------------------------------------------------------------------ what is logged

def run_key(run_dir, record: dict) -> str:
    """The identity of a run in MLflow: sha256 of its absolute directory and its record's
    seal (``record_sha256``), 32 hex digits."""
    seal = record.get("record_sha256") or store.seal_of(record)
    return hashlib.sha256(f"{Path(run_dir).resolve()}\0{seal}".encode()).hexdigest()[:32]


def _text(value) -> str:
    """A param or tag value: text as it is, other values as JSON (``true``, ``null``, ``25.0``)."""
    return value if isinstance(value, str) else json.dumps(value, default=str)


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or str(v) in ("<NA>", "nan")


def params_of(record: dict) -> dict[str, str]:
    """The resolved config as MLflow params: dotted keys (:func:`stppc.store.catalog.flatten`),
    values as text, each cut to MLflow's limit with a note (the whole config is
    ``config.json``)."""
    out = {}
    for key, value in catalog.flatten(record.get("config") or {}).items():
        text = _text(value)
        if len(text) > _PARAM_LEN:
            text = text[:_PARAM_LEN - len(_CUT)] + _CUT
        out[key[:250]] = text
    return out


def metric_key(*parts) -> str:
    """A metric name MLflow accepts: each part's characters other than letters, digits,
    ``_ - . : space`` become ``_`` (``design[awbs]`` -> ``design_awbs``), parts joined by ``/``."""
    clean = [re.sub(r"[^\w\-.: ]+", "_", str(p)).strip("_") or "_" for p in parts]
    return "/".join(clean)


def metrics_of(run_dir, record: dict, row: dict | None = None) -> dict[str, float]:
    """The metrics of a verified run (module doc): the headline metrics (the record's, else
    the catalog row's ``metric.*``) and every row of its ``metrics.parquet`` when the record
    lists one (read through :func:`stppc.store.commit.read_table`)."""
    head = record.get("metrics")
    if head is None and row is not None:
        head = {c[len("metric."):]: v for c, v in row.items() if c.startswith("metric.")}
    out = {metric_key(k): float(v) for k, v in (head or {}).items()
           if not _missing(v) and not isinstance(v, (str, bool))}
    if "metrics.parquet" in (record.get("files") or {}):
        table = store.read_table(run_dir, "metrics.parquet", record)
        runs = table["run"] if "run" in table.columns else [record.get("stage")] * len(table)
        for run, agent, metric, value in zip(runs, table["agent"], table["metric"],
                                             table["value"]):
            if _missing(value):
                continue
            key = (metric_key(run, metric) if int(agent) == 0
                   else metric_key(run, f"agent{int(agent)}", metric))
            out[key] = float(value)
    return out


def tags_of(run_dir, record: dict, row: dict) -> dict[str, str]:
    """The tags of a run (module doc): the catalog row's record fields, ``pkg.*`` and
    ``env.*``, the claim verdicts ``verdict.claim<k>``, where the run is, and MLflow's own
    (run name, git commit)."""
    out = {c: row.get(c) for c in RECORD_TAGS}
    out.update({c: v for c, v in row.items() if c.startswith(("pkg.", "env."))})
    for claim, verdict in sorted((record.get("verdicts") or {}).items()):
        out[f"verdict.claim{claim}"] = verdict
    out.update({"stppc.run_dir": str(Path(run_dir).resolve()),
                "stppc.record_sha256": record.get("record_sha256"),
                "stppc.verified": "yes",
                "mlflow.runName": _rel(run_dir),
                "mlflow.source.git.commit": row.get("git_commit")})
    tags = {}
    for k, v in out.items():
        if _missing(v):
            continue
        text = v if isinstance(v, str) else _text(v.item() if hasattr(v, "item") else v)
        tags[k[:250]] = text if len(text) <= _TAG_LEN else text[:_TAG_LEN - 3] + "..."
    return tags


def _rel(path) -> str:
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    return str(path) if rel.startswith("..") else rel


def _ms(iso) -> int | None:
    try:
        return int(datetime.fromisoformat(str(iso)).timestamp() * 1000)
    except (TypeError, ValueError):
        return None


# ------------------------------------------------------------------------------ the store

def tracking_uri(target: str) -> str:
    """``target`` as a tracking URI: a URI as given (``file:``, ``http:``, ...), a path as the
    ``file:`` URI of its absolute directory. Raises :class:`ExportError` for a path that is a
    file, under a file, or an existing directory that is not an MLflow file store (nothing is
    written there)."""
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]+:", target) and not re.match(r"^[A-Za-z]:[\\/]",
                                                                       target):
        parsed = urlparse(target)
        if parsed.scheme != "file":
            return target
        path = Path(parsed.path)
    else:
        path = Path(target)
    path = path.absolute()
    if path.exists() and not path.is_dir():
        raise ExportError(f"--mlflow {target}: {path} is a file, not a tracking directory")
    if path.is_dir() and any(path.iterdir()) and not (
            (path / ".trash").is_dir() or (path / "0" / "meta.yaml").is_file()):
        raise ExportError(f"--mlflow {target}: {path} is a directory that is not an MLflow "
                          "file store (no .trash, no 0/meta.yaml); name a new or an MLflow one")
    parent = next(p for p in [path, *path.parents] if p.exists())
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ExportError(f"--mlflow {target}: cannot create or write {path} ({parent} is not "
                          "a writable directory)")
    return path.as_uri()


@contextlib.contextmanager
def _environment(uri: str):
    """MLflow's settings for the export: a ``file:`` store allowed (MLflow 3 keeps it in
    maintenance mode and refuses it unless told), one HTTP try of a few seconds (an
    unreachable server fails at once instead of retrying for minutes)."""
    want = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", "MLFLOW_HTTP_REQUEST_TIMEOUT": "10"}
    if uri.startswith("file:"):
        want["MLFLOW_ALLOW_FILE_STORE"] = "true"
    old = {k: os.environ.get(k) for k in want}
    os.environ.update({k: v for k, v in want.items() if old[k] is None})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)


def _client(uri: str):
    """The MLflow client of ``uri``, checked to answer (a search of one experiment)."""
    try:
        # deferred: MLflow is an optional extra and takes seconds to import
        from mlflow.tracking import MlflowClient
    except ImportError:
        raise ExportError(f"MLflow is not installed: {INSTALL_HINT}") from None
    try:
        client = MlflowClient(tracking_uri=uri)
        if not uri.startswith("file:"):  # a file store is created on the first write
            client.search_experiments(max_results=1)
    except Exception as exc:  # noqa: BLE001 - any failure to reach the store is bad input
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ExportError(f"--mlflow {uri}: unreachable or unusable ({first[:300]})") from None
    return client


def _experiment(client, name: str, create: bool) -> str | None:
    """The id of the experiment ``name`` (created when ``create``; None when absent)."""
    exp = client.get_experiment_by_name(name)
    if exp is not None and exp.lifecycle_stage != "active":
        raise ExportError(f"--experiment {name}: deleted in that tracking store (restore it, "
                          "or name another)")
    if exp is not None:
        return exp.experiment_id
    return client.create_experiment(name) if create else None


def _logged_keys(client, experiment_id: str | None) -> set[str]:
    """The run keys (:data:`KEY_TAG`) of the finished runs of the experiment."""
    if experiment_id is None:
        return set()
    keys, token = set(), None
    while True:
        page = client.search_runs([experiment_id], filter_string=f"tags.`{KEY_TAG}` != ''",
                                  max_results=1000, page_token=token)
        keys |= {r.data.tags[KEY_TAG] for r in page
                 if r.info.status in ("FINISHED", "FAILED") and KEY_TAG in r.data.tags}
        token = page.token
        if not token:
            return keys


# ------------------------------------------------------------------------------ the export

def _record_path(run_dir: Path) -> Path:
    rp = run_dir / tracking.RECORD_NAME
    if rp.is_file():
        return rp
    tried = store.attempts(run_dir)
    return tried[-1] if tried else rp


def _verified(run_dir: Path, record_path: Path) -> tuple[dict | None, str]:
    """(record, "") of a run that verifies, else (None, why): a committed run through
    :func:`stppc.store.commit.verified_run`, a failed attempt's record by its seal."""
    try:
        rec = io.read_json(record_path)
    except (OSError, io.CorruptFileError) as exc:
        return None, f"{record_path}: unreadable ({exc})"
    if not isinstance(rec, dict):
        return None, f"{record_path}: not a run record"
    if catalog.legacy(rec):
        return None, f"{record_path}: written by an older version, without checksums"
    if record_path != run_dir / tracking.RECORD_NAME:  # every attempt failed: its sealed record
        why = catalog.damage_of(run_dir, record_path, rec)
        return (None, why) if why else (rec, "")
    try:
        return store.verified_run(run_dir), ""
    except store.RunDamaged as exc:
        return None, str(exc)


def _batches(items: list, size: int):
    for i in range(0, len(items), size):
        yield items[i:i + size]


def _log_run(client, experiment_id: str, run_dir: Path, record_path: Path, rec: dict,
             row: dict, key: str) -> str:
    """One MLflow run of one verified stppc run; the key tag is set last, and a run that
    fails half-way is deleted. Returns its MLflow run id."""
    # deferred: MLflow is an optional extra (imported by _client before this runs)
    from mlflow.entities import Metric, Param, RunTag

    start, end = _ms(rec.get("start")), _ms(rec.get("end"))
    run = client.create_run(experiment_id, start_time=start)
    run_id = run.info.run_id
    try:
        stamp = end or start or 0
        params = [Param(k, v) for k, v in params_of(rec).items()]
        tags = [RunTag(k, v) for k, v in tags_of(run_dir, rec, row).items()]
        metrics = [Metric(k, v, stamp, 0) for k, v in metrics_of(run_dir, rec, row).items()]
        for chunk in _batches(params, _PER_BATCH):
            client.log_batch(run_id, params=chunk)
        for chunk in _batches(tags, _PER_BATCH):
            client.log_batch(run_id, tags=chunk)
        for chunk in _batches(metrics, _METRICS_PER_BATCH):
            client.log_batch(run_id, metrics=chunk)
        client.log_artifact(run_id, str(record_path))
        with tempfile.TemporaryDirectory(prefix="stppc-mlflow-") as tmp:
            cfg = Path(tmp) / "config.json"
            cfg.write_text(json.dumps(rec.get("config") or {}, indent=2, sort_keys=True,
                                      default=str) + "\n")
            client.log_artifact(run_id, str(cfg))
        for name in sorted(rec.get("files") or {}):
            if name.lower().endswith(".png"):
                client.log_artifact(run_id, str(run_dir / name),
                                    (Path(FIGURES) / Path(name).parent).as_posix())
        client.set_tag(run_id, KEY_TAG, key)
        client.set_terminated(run_id, _STATUS.get(str(rec.get("status")), "FINISHED"),
                              end_time=end)
    except BaseException:
        with contextlib.suppress(Exception):
            client.delete_run(run_id)
        raise
    return run_id


def export(df, target: str, experiment: str = DEFAULT_EXPERIMENT, out=None) -> Summary:
    """Log every run of the catalog ``df`` (:func:`stppc.store.catalog.build`) to the MLflow
    tracking store ``target`` (:func:`tracking_uri`) in the experiment ``experiment``, one
    line per run to ``out`` (default stdout): ``logged``, ``already there`` or ``skipped``
    (does not verify).

    Raises
    ------
    ExportError
        The package is missing, the store cannot be used, the experiment is deleted: before
        anything is written. Or the store failed while a run was logged: that MLflow run is
        deleted (the runs logged before it are complete; a rerun logs the rest).
    """
    out = out or sys.stdout
    uri = tracking_uri(target)
    summary = Summary()
    if df.empty:  # nothing to log: the store is not even created
        print(f"export: no runs to export; nothing written to {uri}", file=out)
        return summary
    with _environment(uri):
        client = _client(uri)
        try:
            exp_id = _experiment(client, experiment, create=False)
            done = _logged_keys(client, exp_id)
        except ExportError:
            raise
        except Exception as exc:  # noqa: BLE001 - a store that cannot be searched
            raise ExportError(f"--mlflow {target}: cannot read the tracking store "
                              f"({str(exc).splitlines()[0][:300] if str(exc) else exc!r})"
                              ) from None
        for row in df.to_dict("records"):
            run_dir = Path(row["run_dir"])
            name = _rel(run_dir)
            if row.get("status") == catalog.DAMAGED:
                why = row.get("error")
                rec = None
            else:
                record_path = _record_path(run_dir)
                rec, why = _verified(run_dir, record_path)
            if rec is None:
                summary.skipped.append((name, why))
                print(f"skipped        {name}: does not verify: {why}", file=out)
                continue
            key = run_key(run_dir, rec)
            if key in done:
                summary.present.append(name)
                print(f"already there  {name}", file=out)
                continue
            if exp_id is None:
                exp_id = _experiment(client, experiment, create=True)
            try:
                run_id = _log_run(client, exp_id, run_dir, record_path, rec, row, key)
            except store.RunDamaged as exc:  # a table changed since it was verified
                summary.skipped.append((name, str(exc)))
                print(f"skipped        {name}: does not verify: {exc}", file=out)
                continue
            except Exception as exc:  # noqa: BLE001 - the store failed: stop, say where
                text = str(exc).strip().splitlines()[0][:300] if str(exc).strip() else repr(exc)
                raise ExportError(f"{name}: logging to {uri} failed ({text}); that MLflow run "
                                  f"was deleted, the {len(summary.logged)} logged before it "
                                  "are complete: run the export again") from None
            done.add(key)
            summary.logged.append(name)
            print(f"logged         {name} (mlflow run {run_id})", file=out)
    where = uri if summary.logged else f"{uri} (nothing new written)"
    print(f"export: {len(summary.logged)} logged, {len(summary.present)} already there, "
          f"{len(summary.skipped)} skipped (do not verify) -> {where}, experiment "
          f"{experiment!r}", file=out)
    return summary
