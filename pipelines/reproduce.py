"""The driver of ``make reproduce``: ``python -m pipelines.reproduce [options] [overrides]``.

Runs the stages in order, in this one process (Hydra's compose API builds each stage's config
exactly as its own entry point would, so results are shared with the stand-alone commands):

1. simulate  -> ``<results>/simulate/``  (paper scenario, STPPC)
2. compare   -> ``<results>/compare/``   (STPPC against the baseline; metrics and claims)
3. ablate    -> ``<results>/ablate/``    (the standard ablation set, ``ablation_summary``)
4. robustness -> ``<results>/robustness/`` (a reduced Sobol design over the unknowns)
5. tradeoff  -> ``<results>/tradeoff/``  (a reduced sweep of STPPC's auxiliary-system rates)
6. frontier  -> ``<results>/frontier/``  (a reduced feasibility-frontier study of every design)
6. figures   -> ``<build>/figures/``     (fig1..fig8 and extras, PNG and PDF)
7. report    -> ``<build>/report.html``  (and its record ``report.json``)

``<results>`` is ``results/paper`` and ``<build>`` ``reports/build`` by default; ``--name NAME``
makes them ``results/NAME`` and ``reports/build/NAME`` (a named result set, kept apart from the
paper scenario's).

Every stage reuses its previous output when its key is unchanged: the simulation stages by
config hash and code fingerprint (:func:`stppc.store.tracking.reusable`), the figures and report by
the hash of their input files and code (:func:`stppc.store.derived.stage_key`). Heavy modules
(numba, matplotlib, nbclient) are imported only by a stage that has to recompute, so a run
with nothing changed takes about a second or two. A stage whose code is not in this checkout
is reported as missing and the later stages still run on what exists.

``overrides`` (Hydra syntax) apply to the simulation stages (simulate, compare, ablate), e.g.
``saturation.u_max=25``; prefixed with a stage name and a colon they apply to that stage only,
e.g. ``compare:baseline.T_p=2.5`` (a key only the compare config has) or ``figures:dpi=300``.

Every value in which a stage's resolved config (its run record) differs from that stage's
default config (composed with no overrides, :func:`reference_config`) is collected by
:func:`provenance`; the report stage writes the table beside the report and in ``report.json``
and the report shows it at the top and beside each figure and claim it affects.

A result set built with overrides is never replaced silently: when the run records under
``<results>`` carry overrides other than the ones given now, the driver refuses with one line
(:func:`replacement_conflict`) unless ``--replace`` is given.

Exit status: 0 when every available stage finished, 1 when one failed, 2 on bad input or a
refused replacement, 3 when a stage's directory is being written by another process with
another config (the stages after it are not run: they would read its results).
"""

from __future__ import annotations

import argparse
import copy
import importlib
import os
import re
import sys
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from pipelines import ablate
from pipelines.common import (
    CONF_DIR,
    exit_status,
    interruptible,
    kept_text,
    nested_children,
    plain,
    quote_path_overrides,
    register_configs,
)
from stppc.config import loader
from stppc.errors import ConfigError
from stppc.stages.figures import figures_stage, validate
from stppc.stages.provenance import (  # noqa: F401  (the driver's names, re-exported)
    _ABSENT,
    _REFERENCE,
    CONFIG_NAME,
    DRIVER_DEFAULTS,
    PATH_KEYS,
    REDUCED_FRONTIER,
    REDUCED_ROBUSTNESS,
    REDUCED_TRADEOFF,
    SIM_STAGES,
    STAGES,
    _code_columns,
    _figures_row,
    _report_row,
    _run_row,
    _value_text,
    args_text,
    differences,
    flatten,
    provenance,
    read_record,
    recorded_overrides,
    reference_config,
    semantic_overrides,
)
from stppc.stages.report import report_stage
from stppc.stages.report import validate as validate_report
from stppc.store import tracking
from stppc.store.commit import RunBusy, RunDamaged
from stppc.store.tracking import StageFailed, override_key, overrides_conflict

ROOT = Path(__file__).resolve().parent.parent


def _stage_present(stage: str) -> bool:
    """Whether this checkout has the stage's entry point and config (looked up as files next
    to this module, not on the import path, which an editable install may point elsewhere)."""
    return (ROOT / "pipelines" / f"{stage}.py").is_file() and \
        (ROOT / "conf" / f"{stage}.yaml").is_file()


@contextmanager
def hydra_session():
    """A Hydra compose session on ``conf/`` for the driver's own composing, unless one is
    active already, with the stage schemas registered."""
    # deferred: Hydra only inside a running Hydra app
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    for stage in ("compare", "robustness", "tradeoff", "frontier"):  # they register schemas
        if _stage_present(stage):
            __import__(f"pipelines.{stage}")
    if GlobalHydra.instance().is_initialized():
        yield
        return
    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR, job_name="reproduce"):
        yield
#: Default locations; ``--name NAME`` puts a result set at ``results/NAME``, ``reports/build/NAME``.
RESULTS_ROOT, BUILD_ROOT, DEFAULT_NAME = Path("results"), Path("reports/build"), "paper"
#: Names a result set cannot take (the default set's, and the figures directory of the default
#: build directory).
RESERVED_NAMES = frozenset({DEFAULT_NAME, "figures"})
#: Longest file name and path (Linux); the result set's locations leave room below them.
NAME_MAX, PATH_MAX = 255, 4096
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


@dataclass
class Outcome:
    """What one stage did: ``state`` is reused, computed, missing, failed or busy (held by
    another writer with another config)."""

    state: str
    where: str = ""
    detail: str = ""
    extra: dict = field(default_factory=dict)


class Context:
    """Paths, overrides and the Hydra compose session shared by the stages."""

    def __init__(self, results, build, overrides=(), force=False, stage_overrides=None):
        self.results = Path(results)
        self.build = Path(build)
        self.overrides = list(overrides)
        self.force = force
        #: extra overrides of single stages, by stage name
        self.stage_overrides = dict(stage_overrides or {})
        #: the stage running now (for the line of an interruption)
        self.current: str | None = None
        #: composed stage configs (:meth:`stage_config`): checked before the first stage
        #: and run with, composed once (a composition costs a quarter of a second)
        self._configs: dict[tuple, dict] = {}

    def target(self, stage: str) -> tuple[Path, str]:
        """What ``stage`` writes and its kind (:func:`pipelines.common.kept_text`)."""
        if stage == "figures":
            return self.build / "figures", "run"
        if stage == "report":
            return self.build / "report.html", "report"
        return self.results / stage, "container" if stage == "ablate" else "run"

    def for_stage(self, stage: str) -> list[str]:
        """The overrides of one stage: the shared ones (simulation stages only), the driver's
        defaults of the stage (:data:`DRIVER_DEFAULTS`) whose keys the user did not override,
        then its own."""
        shared = self.overrides if stage in SIM_STAGES else []
        own = self.stage_overrides.get(stage, [])
        given = {override_key(o) for o in [*shared, *own]}
        defaults = [o for o in DRIVER_DEFAULTS.get(stage, ()) if override_key(o) not in given]
        return [*shared, *defaults, *own]

    def requested(self, stage: str) -> list[str]:
        """The user's overrides of one stage (shared and own, without the driver's defaults
        and output keys), as :func:`recorded_overrides` reads them back from a record."""
        return semantic_overrides(self.for_stage(stage), DRIVER_DEFAULTS.get(stage, ()))

    def stage_args(self, stage: str) -> list[str]:
        """The overrides ``stage`` is composed with: its locations in this result set and
        :meth:`for_stage`."""
        if stage == "figures":
            return [f"results={self.results}", f"out_dir={self.build / 'figures'}",
                    *self.for_stage("figures")]
        if stage == "report":
            return [f"results={self.results}", f"figures={self.build / 'figures'}",
                    f"out={self.build / 'report.html'}", *self.for_stage("report")]
        return [*self.for_stage(stage), f"out_dir={self.results / stage}"]

    def stage_config(self, stage: str) -> dict:
        """The plain config ``stage`` runs with (a copy: stages may change theirs), composed
        once per driver run and set of overrides. Needs :func:`hydra_session` the first
        time."""
        key = (stage, self.force, *self.stage_args(stage))  # the overrides may change
        if key not in self._configs:
            self._configs[key] = self.compose(CONFIG_NAME[stage], self.stage_args(stage))
        return copy.deepcopy(self._configs[key])

    def compose(self, config_name: str, overrides=()) -> dict:
        """The plain resolved config of ``config_name`` with ``overrides`` (as the entry
        points compose it)."""
        # deferred: Hydra only inside a running Hydra app
        from hydra import compose

        register_configs(loader.schemas_of(config_name))
        extra = ["force=true"] if self.force else []
        # the paths of a result set may hold any character (quoted for Hydra's grammar)
        return plain(compose(config_name=config_name,
                             overrides=quote_path_overrides([*overrides, *extra])))


# --------------------------------------------------------------------------- stages

def _tracked(stage: str, fn, cfg: dict, out: Path, ctx: Context) -> dict:
    """Call a simulation stage function ``fn(cfg, out, overrides=...)`` as its entry point
    does: the stage commits through :func:`stppc.store.tracking.tracked_run`, its record marked
    as a stage of the result set ``ctx.results`` (:func:`stppc.store.tracking.result_set`: a
    stage run alone into it later keeps the named-set rule)."""
    ov = [*ctx.for_stage(stage), *(["force=true"] if ctx.force else [])]
    ident = {"results": str(ctx.results.absolute()), "overrides": ctx.requested(stage),
             "driver_defaults": list(DRIVER_DEFAULTS.get(stage, ()))}
    with tracking.result_set(ident):
        return fn(cfg, out, overrides=ov)


def _sim_stage(ctx: Context, stage: str, load) -> Outcome:
    """A simulation stage writing ``<results>/<stage>``: reused when its run record matches
    the composed config and the code (checked before ``load`` imports the stage's module,
    which may pull in numba); else run through the function ``load()`` returns."""
    out = ctx.results / stage
    cfg = ctx.stage_config(stage)
    if tracking.reuse(out, cfg, stage) is not None:
        return Outcome("reused", str(out))
    rec = _tracked(stage, load(), cfg, out, ctx)
    return Outcome("reused" if rec.get("reused") else "computed", str(out),
                   f"status {rec['status']}", {"record": rec})


def _missing(stage: str, lacks: str) -> Outcome | None:
    if _stage_present(stage):
        return None
    return Outcome("missing", "", f"pipelines/{stage}.py is not in this checkout: "
                   f"no {lacks}")


def run_simulate(ctx: Context) -> Outcome:
    def load():
        # deferred: loads the compiled engine (numba); not needed before the stage runs
        from stppc.stages import simulate as stages

        return stages.simulate_stage

    return _sim_stage(ctx, "simulate", load)


def run_compare(ctx: Context) -> Outcome:
    missing = _missing("compare", "compare/ trajectories, metrics or claims tables")
    if missing:
        return missing
    import pipelines.compare  # noqa: F401  (registers the compare schema with Hydra)
    from stppc.stages import compare

    o = _sim_stage(ctx, "compare", lambda: compare.compare_stage)
    rec = o.extra.get("record")
    if rec:
        o.detail = f"STPPC {rec['stppc_status']}, baseline {rec['baseline_status']}"
    return o


def run_ablate(ctx: Context) -> Outcome:
    missing = _missing("ablate", "ablation_summary.parquet")
    if missing:
        return missing

    def load():
        return ablate.standard_set

    o = _sim_stage(ctx, "ablate", load)
    if o.state != "reused" and o.extra["record"]["status"] != "ok":
        o.state, o.detail = "failed", f"jobs: {o.extra['record'].get('jobs')}"
    return o


def run_figures(ctx: Context) -> Outcome:
    out = ctx.build / "figures"
    cfg = ctx.stage_config("figures")
    rec = figures_stage(cfg)
    n = sum(1 for f in rec["figures"] if f.startswith("fig"))
    detail = f"{n} of 8 paper figures"
    not_drawn = sorted(f for f in rec["missing"] if not f.startswith("extra"))
    if not_drawn:
        detail += "; not drawn: " + ", ".join(not_drawn)
    return Outcome("reused" if rec["reused"] else "computed", str(out), detail,
                   {"missing": rec["missing"]})


def run_report(ctx: Context) -> Outcome:
    out = ctx.build / "report.html"
    cfg = ctx.stage_config("report")
    rec = report_stage(cfg)
    return Outcome("reused" if rec["reused"] else "computed", str(out), "",
                   {"scenario": rec.get("scenario")})


def _schema_stage(ctx: Context, stage: str, lacks: str) -> Outcome:
    """A simulation stage whose entry point registers its schema with Hydra (robustness,
    tradeoff): imported first, the stage function ``stppc.stages.<stage>.<stage>_stage``."""
    missing = _missing(stage, lacks)
    if missing:
        return missing
    importlib.import_module(f"pipelines.{stage}")  # registers the stage's schema with Hydra

    def load():
        # deferred: loads the compiled engine (numba); not needed before the stage runs
        return getattr(importlib.import_module(f"stppc.stages.{stage}"), f"{stage}_stage")

    return _sim_stage(ctx, stage, load)


def run_robustness(ctx: Context) -> Outcome:
    return _schema_stage(ctx, "robustness", "robustness tables")


def run_tradeoff(ctx: Context) -> Outcome:
    return _schema_stage(ctx, "tradeoff", "tradeoff tables")


def run_frontier(ctx: Context) -> Outcome:
    return _schema_stage(ctx, "frontier", "frontier tables")


RUNNERS = {"simulate": run_simulate, "compare": run_compare, "ablate": run_ablate,
           "robustness": run_robustness, "tradeoff": run_tradeoff, "frontier": run_frontier,
           "figures": run_figures, "report": run_report}


class BadInput(Exception):
    """A stage rejected its configuration (exit status 2)."""


def replacement_conflict(ctx: Context, only=None) -> str | None:
    """Why running ``ctx`` would replace a result set built with other overrides, as one
    line (None when it would not).

    A computing stage about to run conflicts when its record in ``ctx.results`` carries
    user overrides (:func:`recorded_overrides`) other than the ones given now. A set built
    without overrides (the paper scenario) may be replaced: plain ``make reproduce``
    rebuilds it. The rule itself is :func:`stppc.store.tracking.overrides_conflict`, which a stage
    run alone into the set applies too."""
    old, new = {}, {}
    for stage in SIM_STAGES:
        if only and stage not in only:
            continue
        rec = read_record(ctx.results / stage / "run.json")
        was, now = recorded_overrides(stage, rec), ctx.requested(stage)
        if rec is not None:
            old[stage], new[stage] = was, now
    if not overrides_conflict(old, new):
        return None
    was, now = args_text(old), args_text(new)
    where = str(ctx.results)
    if now:
        keep = f'give this run a name of its own: make reproduce NAME=<name> ARGS="{now}"'
        this = f"this run (overrides {now}) would replace them"
    else:
        keep = f'rebuild them as a named set first: make reproduce NAME=<name> ARGS="{was}"'
        this = "this run (the paper scenario) would replace them"
    return (f"{where} holds results built with overrides {was}; {this}. To keep them, {keep}; "
            f"to replace them: make reproduce FORCE=1 (--replace)")


# --------------------------------------------------------------------------- driver

def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m pipelines.reproduce",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("overrides", nargs="*", help="Hydra overrides for the simulation stages; "
                   "STAGE:key=value for one stage only")
    p.add_argument("--name", type=set_name, help="a named result set: tables in "
                   "results/NAME, figures and report in reports/build/NAME (make reproduce "
                   "NAME=...)")
    p.add_argument("--results", help=f"tables (default {RESULTS_ROOT / DEFAULT_NAME})")
    p.add_argument("--build", help=f"figures and report (default {BUILD_ROOT})")
    p.add_argument("--replace", action="store_true", help="replace a result set built with "
                   "other overrides (make reproduce FORCE=1)")
    p.add_argument("--force", action="store_true", help="recompute every stage")
    p.add_argument("--only", type=stage_list, help="comma-separated stages to run, e.g. "
                   "figures,report (default: all)")
    args = p.parse_intermixed_args(argv)  # overrides may come before or after the options
    if args.name and (args.results or args.build):
        p.error("give --name or --results/--build, not both")
    args.results = args.results or str(RESULTS_ROOT / (args.name or DEFAULT_NAME))
    args.build = args.build or str(BUILD_ROOT / args.name if args.name else BUILD_ROOT)
    return args


def set_name(text: str) -> str:
    """A result set's name: a directory name of letters, digits, ``_``, ``.``, ``-``, not
    one of :data:`RESERVED_NAMES`."""
    if not NAME_PATTERN.fullmatch(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not a result-set name (letters, "
                                         "digits, _ . -, starting with a letter or digit)")
    if text in RESERVED_NAMES:
        raise argparse.ArgumentTypeError(f"{text!r} is reserved (the default set is "
                                         "results/paper: leave NAME out)")
    return text


def stage_list(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in STAGES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown stage {bad or text!r}; stages: "
                                         f"{', '.join(STAGES)}")
    return names


def split_overrides(items) -> tuple[list[str], dict]:
    """Shared overrides and ``STAGE:override`` ones by stage."""
    shared, own = [], {}
    for item in items:
        head, sep, rest = item.partition(":")
        if sep and "=" not in head and head.isidentifier():
            if head not in STAGES:
                raise ValueError(f"unknown stage {head!r} in override {item!r}; stages: "
                                 f"{', '.join(STAGES)}")
            own.setdefault(head, []).append(rest)
        else:
            shared.append(item)
    return shared, own


def line(k, stage, text):
    print(f"[{k}/{len(STAGES)}] {stage:<9} {text}", flush=True)


def reproduce(ctx: Context, only=None) -> dict:
    """Run the stages in order; returns stage -> :class:`Outcome`."""
    # deferred: Hydra only inside a running Hydra app
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    outcomes = {}
    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR, job_name="reproduce"):
        for k, stage in enumerate(STAGES, 1):
            if only and stage not in only:
                continue
            ctx.current = stage
            line(k, stage, "...")
            t0 = time.perf_counter()
            try:
                o = RUNNERS[stage](ctx)
            except (ConfigError, HydraException, OmegaConfBaseException) as exc:
                raise BadInput(f"{stage}: {exc}") from None
            except BadInput:
                raise
            except RunBusy as exc:  # another writer holds it: later stages would read it
                o = Outcome("busy", "", str(exc))
            except StageFailed as exc:  # one line; the attempt is recorded
                o = Outcome("failed", "", str(exc))
            except RunDamaged as exc:  # a reader's input does not verify: one line naming it
                o = Outcome("failed", "", str(exc))
            except Exception as exc:  # noqa: BLE001 - report the failure, run what still can
                traceback.print_exc()
                o = Outcome("failed", "", f"{type(exc).__name__}: {exc}")
            dt = time.perf_counter() - t0
            outcomes[stage] = o
            line(k, stage, f"{o.state:<8} {dt:6.1f} s  {o.where}"
                 + (f"  ({o.detail})" if o.detail else ""))
            if o.state == "busy":  # the stages after it build on its results: run none
                o.extra["not_run"] = [t for t in STAGES[k:] if not only or t in only]
                break
            if o.state == "failed" and stage == "figures":  # the report shows its figures
                o.extra["not_run"] = [t for t in STAGES[k:] if not only or t in only]
                for later in o.extra["not_run"]:
                    line(STAGES.index(later) + 1, later, "not run (figures failed)")
                break
    return outcomes


def summary(ctx: Context, outcomes: dict, wall: float) -> int:
    failed = [s for s, o in outcomes.items() if o.state == "failed"]
    missing = [s for s, o in outcomes.items() if o.state == "missing"]
    print(f"reproduce: {wall:.1f} s")
    print(f"  tables:  {ctx.results}/")
    figs = ctx.build / "figures"
    n_png = len(list(figs.glob("fig[1-8].png"))) if figs.is_dir() else 0
    n_pdf = len(list(figs.glob("fig[1-8].pdf"))) if figs.is_dir() else 0
    print(f"  figures: {figs}/ ({n_png} of 8 PNG, {n_pdf} of 8 PDF)")
    report = ctx.build / "report.html"
    print(f"  report:  {report}" + ("" if report.is_file() else " (not written)"))
    scen = (outcomes.get("report") or Outcome("missing")).extra.get("scenario")
    if scen:
        changed = [f"{row['stage']} {d['key']}" for row in scen["stages"]
                   if row["stage"] in SIM_STAGES for d in row["differences"]]
        print("  scenario: " + ("the paper's (no value differs from the defaults)"
                                if scen["paper"] else
                                f"NOT the paper's: {', '.join(changed)} differ"))
    for s in missing:
        print(f"  MISSING stage {s}: {outcomes[s].detail}")
    fig = outcomes.get("figures")
    if fig and fig.extra.get("missing"):
        for name, why in sorted(fig.extra["missing"].items()):
            print(f"  missing figure {name}: {why}")
    for s in failed:
        later = outcomes[s].extra.get("not_run", [])
        print(f"  FAILED stage {s}: {outcomes[s].detail}"
              + (f"; not run after it: {', '.join(later)}" if later else ""))
    busy = [s for s, o in outcomes.items() if o.state == "busy"]
    for s in busy:
        later = outcomes[s].extra.get("not_run", [])
        print(f"  BUSY stage {s}: {outcomes[s].detail}"
              + (f"; not run after it: {', '.join(later)}" if later else ""))
    if missing and not failed:
        print("reproduce: INCOMPLETE (stages missing from this checkout)")
    if failed:
        return 1
    return 3 if busy else 0


def _not_a_directory(path) -> str | None:
    """Why ``path`` cannot hold the stages' output (a file, under a file, not writable), or
    None; checked before any stage runs."""
    p = Path(path).absolute()
    # room for what the stages add: ``.<name>.stppc`` sidecars, staging and file names
    longest = max((len(os.fsencode(part)) for part in p.parts), default=0)
    if longest > NAME_MAX - 16:
        return (f"a name in it is {longest} bytes long; the file system allows "
                f"{NAME_MAX} with room for the stages' own names")
    if len(os.fsencode(str(p))) > PATH_MAX - 512:
        return (f"is {len(os.fsencode(str(p)))} bytes long; paths below it would exceed "
                f"the file system's {PATH_MAX}")
    for q in [p, *p.parents]:
        if q.exists():
            if not q.is_dir():
                return "is a file" if q == p else f"lies under the file {q}"
            if not os.access(q, os.W_OK | os.X_OK):
                return f"cannot be written ({q} is not writable)"
            return None
    return None


def bad_paths(ctx: Context, only=None) -> str | None:
    """Why the locations or the stage configs cannot work, as one line, before any stage
    runs (None: they can): ``--results``/``--build`` a file, under a file, unwritable or a
    name too long for the file system; an override of any requested stage that Hydra or
    the schema refuses (a later stage's bad value would otherwise surface after the
    simulation stages computed); the report's notebook or reconstruction file missing."""
    # deferred: Hydra only inside a running Hydra app
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    for flag, path in (("--results", ctx.results), ("--build", ctx.build)):
        if problem := _not_a_directory(path):
            return f"{flag} {path}: {problem}"
    with hydra_session():
        for stage in STAGES:
            if (only and stage not in only) or not (ROOT / "conf" /
                                                     f"{CONFIG_NAME[stage]}.yaml").is_file():
                continue
            try:
                cfg = ctx.stage_config(stage)
                if stage == "figures":  # its values (dpi, formats): no heavy import

                    validate(cfg)
                if stage == "report":  # its values (timeout, notebook), not yet its inputs

                    validate_report({**cfg, "results": str(ROOT)})
            except (ConfigError, HydraException, OmegaConfBaseException) as exc:
                text = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
                return f"{stage}: {text}"
            for key in ("reconstruction",) if stage == "report" else ():
                if not Path(str(cfg.get(key))).is_file():
                    return f"report: invalid config {key}={cfg.get(key)!r}: no such file"
    return None


def main(argv=None) -> int:
    """``python -m pipelines.reproduce``: the exit status (0 done, 1 a stage failed, 2 bad
    input, 3 busy; 130 or 143 interrupted by SIGINT or SIGTERM, with one line naming the
    stage and what was kept, the stage's child processes ended and its staging removed)."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    box: list = []
    with nested_children() as nested, interruptible(final=argv is None):
        try:
            return _main(args, box)
        except KeyboardInterrupt as exc:
            ctx = box[0] if box else None
            if not nested:
                sys.stdout.flush()
                if ctx is None or ctx.current is None:
                    print("reproduce: interrupted before any stage ran; nothing was written",
                          file=sys.stderr, flush=True)
                else:
                    print(f"reproduce: interrupted in {ctx.current}; "
                          f"{kept_text(*ctx.target(ctx.current))}", file=sys.stderr, flush=True)
            return exit_status(exc)


def _main(args, box: list) -> int:
    t0 = time.perf_counter()
    try:
        shared, own = split_overrides(args.overrides)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # outputs go where the command runs (like Hydra's outputs/); the repository's own files
    # (conf/, the notebook, the reconstruction notes) are found from any directory
    ctx = Context(Path(args.results), Path(args.build), shared, force=args.force,
                  stage_overrides=own)
    box.append(ctx)
    if problem := bad_paths(ctx, args.only):
        print(f"error: {problem}", file=sys.stderr)
        return 2
    if not args.replace and (conflict := replacement_conflict(ctx, args.only)):
        print(f"error: {conflict}", file=sys.stderr)
        return 2
    given = " ".join([*shared, *(f"{s}:{o}" for s, ovs in own.items() for o in ovs)])
    print(f"reproduce: {ctx.results}/ and {ctx.build}/, "
          + (f"overrides {given}" if given else "no overrides"), flush=True)
    try:
        outcomes = reproduce(ctx, only=args.only)
    except BadInput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return summary(ctx, outcomes, time.perf_counter() - t0)


if __name__ == "__main__":
    sys.exit(main())
