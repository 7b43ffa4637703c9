"""The report stage (``python -m pipelines.report``): the notebook, executed, as one HTML file.

Reads the jupytext notebook ``reports/report_notebook.py`` (kept in git without outputs),
injects the paths after its ``parameters`` cell, executes it with nbclient and converts it with
nbconvert into one self-contained HTML file (images embedded as data URIs, code hidden), by
default ``reports/build/report.html``. The notebook reads files only: the parquet tables, the
run records, the figure PNGs and the scenario table ``<out stem>.scenario.json``.

The scenario table (:func:`stppc.stages.provenance.provenance`) is computed here, before the
notebook runs: each stage's overrides and every value in which its resolved config differs
from the stage's default config. It is written beside the HTML file, listed in the record's
manifest and copied into the record (``report.json``, key ``scenario``).

Keyed like the figures stage (:func:`stppc.store.derived.stage_key`): the sha256 of every input
(tables, figure PNGs, the figures' run record, the reconstruction notes, the benchmark,
robustness, tradeoff and frontier tables when present, the tolerance gate's golden files), of the scenario table,
and of the notebook and the code in :data:`CODE`. An unchanged key with an intact HTML file
reuses the report and writes nothing.

Every input goes through the store's verified-read path (:func:`input_damage`): a run under
``results`` or the figures run that does not verify, or figures drawn from other tables than
the ones there now, stop the stage before the notebook runs with one line naming the file and
why (exit 1); the previous report is neither replaced nor reused. The notebook itself reads
only through :func:`stppc.store.commit.read_table` and renders an input that does not verify as
"does not verify: <file>: <why>" in red; such an HTML file is never written as the report.
"""

from __future__ import annotations

import logging
import sys
import threading
from pathlib import Path

from .. import ROOT
from ..errors import ConfigError
from ..store import commit as store
from ..store import io, tracking
from ..store.commit import FRONTIER_RUNS, ROBUSTNESS_RUNS, TRADEOFF_RUNS
from ..store.derived import cached_record, file_digest, scratch_file, stage_key
from .figures import damage_error, damaged_inputs, input_paths
from .provenance import provenance

__all__ = ["CODE", "DAMAGED_MARK", "TABLES", "build_html", "input_damage", "inputs",
           "record_path", "report_stage", "scenario_path", "validate"]

#: Code the report's HTML depends on besides the notebook: this module and the modules whose
#: figures and captions the notebook draws itself (outside the code fingerprint, so no input
#: run changes with them).
CODE = ("stppc/stages/report.py", "stppc/stages/provenance.py", "stppc/store/derived.py",
        "stppc/viz/figures.py", "stppc/viz/robustness.py", "stppc/analysis/bench.py")
TITLE = "stppc reproduction report"
#: nbconvert's lab template without its CDN scripts (require.js, MathJax, mermaid): the
#: report needs no JavaScript, so the HTML file is complete offline.
OFFLINE_TEMPLATE = {"offline.html.j2": (
    "{%- extends 'lab/index.html.j2' -%}"
    "{%- block html_head_js -%}{%- endblock html_head_js -%}"
    "{%- block html_head_js_mathjax -%}{%- endblock html_head_js_mathjax -%}"
    "{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}")}
REPORT_PACKAGES = ("nbconvert", "nbclient", "jupytext", "pandas", "ipykernel")
#: Tables under ``results`` the notebook reads (when present).
TABLES = ("simulate/run.json", "compare/run.json", "compare/claims.parquet",
          "compare/metrics.parquet", "compare/designs.parquet",
          "ablate/ablation_summary.parquet", "ablate/run.json")
#: The tolerance gate's golden file of the paper scenario (``gate.golden`` of conf/check.yaml)
#: and the name of the short scenarios' golden file beside it
#: (``pipelines.check.SCENARIO_GOLDEN``; not imported here, it would load numba). The report's
#: provenance names the scenarios they cover; a ``golden`` entry of the stage config (not in
#: conf/report.yaml; the tests set it) points elsewhere.
GOLDEN = "tests/golden/paper_metrics.json"
SCENARIO_GOLDEN = "scenario_metrics.json"


def record_path(cfg: dict) -> Path:
    """The stage record lives beside the HTML file: ``<out stem>.json``."""
    out = Path(cfg["out"])
    return out.with_suffix(".json")


def scenario_path(cfg: dict) -> Path:
    """The scenario table the notebook reads, beside the HTML file: ``<out stem>.scenario.json``."""
    return Path(cfg["out"]).with_suffix(".scenario.json")


def golden_paths(cfg: dict) -> tuple[Path, Path]:
    """(paper golden file, scenario golden file) of the tolerance gate."""
    p = Path(cfg.get("golden") or ROOT / GOLDEN)
    p = p if p.is_absolute() else ROOT / p
    return p, p.with_name(SCENARIO_GOLDEN)


def inputs(cfg: dict) -> dict:
    """Name -> path of everything the notebook may read."""
    r, fig = Path(cfg["results"]), Path(cfg["figures"])
    found = {f"results/{rel}": r / rel for rel in TABLES}
    found.update({f"figures/{p.name}": p for p in sorted(fig.glob("*.png"))})
    found["figures/run.json"] = fig / tracking.RECORD_NAME
    for sub in (*ROBUSTNESS_RUNS, *TRADEOFF_RUNS, *FRONTIER_RUNS):  # any may be the one shown
        found.update({f"{sub}/{p.name}": p for p in sorted((r / sub).glob("*.parquet"))})
        found[f"{sub}/run.json"] = r / sub / tracking.RECORD_NAME
    found["reconstruction"] = Path(cfg["reconstruction"])
    found["bench"] = Path(cfg["bench"])
    found["golden/paper"], found["golden/scenarios"] = golden_paths(cfg)
    return found


#: The mark of a section the notebook rendered as "does not verify" (reports/report_notebook.py).
DAMAGED_MARK = 'class="damaged"'


def input_damage(cfg: dict) -> list[str]:
    """``"<file>: <why>"`` of every input that is there but cannot be shown as fact: a run
    under ``results`` or the figures run that does not verify (:func:`stppc.store.commit.run_state`),
    a figures run of another stage, or figures drawn from other tables than the ones under
    ``results`` now (a table changed since the figures stage ran)."""
    problems = damaged_inputs(cfg["results"])
    fig = Path(cfg["figures"])
    state, rec, why = store.run_state(fig)
    if state == "damaged":
        problems.append(why)
    elif state == "ok" and rec.get("stage") != "figures":
        problems.append(f"{fig / tracking.RECORD_NAME}: a run of the {rec.get('stage')} "
                        "stage, not of figures")
    elif state == "ok":
        drawn = rec.get("inputs") or {}
        now = {rel: file_digest(p) for rel, p in input_paths(cfg["results"]).items()
               if p.suffix == ".parquet" and p.is_file()}
        was = {rel: d for rel, d in drawn.items() if rel.endswith(".parquet")}
        changed = sorted(rel for rel in set(now) | set(was) if now.get(rel) != was.get(rel))
        if changed:
            problems.append(f"{fig / tracking.RECORD_NAME}: drawn from other tables than "
                            f"those under {cfg['results']} now ({', '.join(changed[:3])}"
                            f"{', ...' if len(changed) > 3 else ''} changed since): run the "
                            "figures stage")
    return problems


def validate(cfg: dict) -> None:
    """Refuse a missing notebook, a bad ``timeout`` or a result set that is not there."""
    nb = Path(cfg["notebook"])
    if not nb.is_file():
        raise ConfigError("notebook", str(nb), "no such notebook")
    t = cfg.get("timeout")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or t <= 0:
        raise ConfigError("timeout", t, "must be a number of seconds > 0")
    if not Path(cfg["results"]).is_dir():  # figures alone cannot vouch for any table
        raise ConfigError("results", cfg["results"],
                          "no such directory: run the earlier stages first (make reproduce)")


def parameters_source(cfg: dict) -> str:
    """The injected-parameters cell: absolute paths, so the kernel's directory is irrelevant."""
    vals = {"RESULTS": cfg["results"], "FIGURES": cfg["figures"],
            "RECONSTRUCTION": cfg["reconstruction"], "BENCH": cfg["bench"],
            "SCENARIO": scenario_path(cfg), "GOLDEN": golden_paths(cfg)[0],
            "GOLDEN_SCENARIOS": golden_paths(cfg)[1]}
    return "\n".join(f"{k} = {str(Path(v).resolve())!r}" for k, v in vals.items())


def execute_off_main_thread(client, err) -> None:
    """Run the notebook (``client.execute``) in a worker thread and wait for it here.

    On the main thread nbclient installs its own SIGINT/SIGTERM handlers, which shut the
    kernel down and swallow the signal, so the stage would end as a failed notebook instead of
    an interruption. Off the main thread it installs none: the stage's handlers
    (:func:`pipelines.common.interruptible`) stay in charge, end the kernel with the other
    child processes and stop the stage in one line. The short joins let the main thread run
    its signal handler while it waits."""
    box: dict = {}

    def work():
        try:
            client.execute(stderr=err)
        except BaseException as exc:  # noqa: BLE001 (handed to the main thread, raised there)
            box["exc"] = exc

    worker = threading.Thread(target=work, name="report-notebook", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(0.1)
    if "exc" in box:
        raise box["exc"]


def build_html(cfg: dict) -> str:
    """Execute the notebook and return the HTML (heavy imports happen here only)."""
    # deferred: the notebook runner only for the report
    import jupytext
    import nbformat
    from jinja2 import DictLoader
    from nbclient import NotebookClient
    from nbconvert import HTMLExporter

    nb = jupytext.read(cfg["notebook"])
    at = next((i for i, c in enumerate(nb.cells)
               if "parameters" in c.get("metadata", {}).get("tags", [])), -1)
    nb.cells.insert(at + 1, nbformat.v4.new_code_cell(
        parameters_source(cfg), metadata={"tags": ["injected-parameters"]}))
    log = logging.getLogger("stppc.stages.report")
    log.setLevel(logging.WARNING)
    client = NotebookClient(nb, timeout=cfg["timeout"], kernel_name="python3", log=log,
                            resources={"metadata": {"path": str(ROOT)}})
    with scratch_file() as err:  # the kernel's stderr, shown only on failure
        try:
            execute_off_main_thread(client, err)
        except Exception:
            err.seek(0)
            sys.stderr.write(err.read().decode(errors="replace"))
            raise
    exporter = HTMLExporter(template_name="lab", extra_loaders=[DictLoader(OFFLINE_TEMPLATE)],
                            template_file="offline.html.j2", exclude_input=True,
                            exclude_input_prompt=True, exclude_output_prompt=True,
                            embed_images=True)
    body, _ = exporter.from_notebook_node(nb, resources={"metadata": {"name": TITLE}})
    return body


def report_stage(cfg: dict) -> dict:
    """Run the report stage for the plain config ``cfg`` (keys of ``conf/report.yaml``).

    The scenario table (:func:`scenario_path`) and the HTML file are written atomically,
    then their record ``<out stem>.json`` with both files' sizes and sha256, the scenario
    table itself and a seal (:mod:`stppc.store.commit`): a kill before the record leaves complete
    files beside an older record that no longer matches them, so the next run recomputes.
    Reused when the key is unchanged and the files verify."""
    validate(cfg)
    if problems := input_damage(cfg):  # before anything is computed or written
        raise damage_error(cfg["results"], problems)
    found = inputs(cfg)
    code = [Path(cfg["notebook"])] + [ROOT / c for c in CODE]
    scenario = provenance(cfg["results"], cfg["figures"], cfg)
    key = stage_key(found, code, {"scenario": scenario}, REPORT_PACKAGES)
    scenario["stages"][-1]["config_hash"] = key  # the report's own row: its stage key
    rec_path = record_path(cfg)
    force = bool(cfg.get("force"))
    cached = cached_record(rec_path, key, force=force)
    if cached is not None:
        return {**cached, "reused": True}
    out = Path(cfg["out"])
    store.check_target(out.parent, key="out", container=True)
    with store.lock(out, key, "report"):
        cached = cached_record(rec_path, key, force=force)
        if cached is not None:
            return {**cached, "reused": True}
        timer = tracking.Timer()
        table = scenario_path(cfg)
        io.write_json(scenario, table)  # before the notebook, which reads it
        html = build_html(cfg)
        if DAMAGED_MARK in html:  # an input changed while the notebook ran: not a good report
            raise store.RunDamaged(f"{out}: the notebook found inputs that do not verify; "
                                   "not written (run the report again)")
        io.write_bytes(html.encode(), out)
        rec = store.sealed({
            "stage": "report", "key": key, "status": "ok",
            "files": store.manifest(out.parent, [out.name, table.name]),
            "scenario": scenario,
            "inputs": {k: file_digest(p) for k, p in found.items() if p.is_file()},
            "notebook": str(cfg["notebook"]),
            "code": {**tracking.code_version(), "fingerprint": tracking.code_fingerprint()},
            "packages": tracking.package_versions(), **timer.stop()})
        io.write_json(rec, rec_path)
    return {**rec, "reused": False}
