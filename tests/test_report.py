"""The report stage: from a short run to one self-contained HTML file with the eight figures
(each beside the paper's words), the seven-row claim scorecard (as in claims.parquet), what
the run was built with (each stage's overrides and every value that differs from the paper
scenario: at the top, beside each figure and claim, in the provenance table and report.json)
and the provenance."""

import re
from html.parser import HTMLParser

import pandas as pd
import pytest

from pipelines import reproduce
from stppc.analysis import bench
from stppc.stages.report import report_stage
from stppc.store import commit as store
from stppc.store import io
from stppc.viz import glossary
from tests.stage_configs import commit_run, compose_stage


class Page(HTMLParser):
    """The parts of the report the test checks: paper figures (id, image sources, text,
    quote) and the rows of the scorecard table."""

    def __init__(self):
        super().__init__()
        self.figures, self.scorecard, self.provenance = {}, [], []
        self._fig = self._row = self._cell = None
        self._in_score = self._in_prov = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "figure" and "paper-figure" in (a.get("class") or ""):
            self._fig = self.figures.setdefault(a["id"], {"imgs": [], "text": "",
                                                          "quote": False})
        elif tag == "img" and self._fig is not None:
            self._fig["imgs"].append(a.get("src", ""))
        elif tag == "blockquote" and self._fig is not None:
            self._fig["quote"] = True
        elif tag == "table" and a.get("id") == "scorecard":
            self._in_score = True
        elif tag == "table" and a.get("id") == "provenance":
            self._in_prov = True
        elif tag == "tr" and (self._in_score or self._in_prov):
            self._row = {"cells": [], "verdict": None}
        elif tag == "td" and self._row is not None:
            self._cell = {"text": "", "verdict": "verdict" in (a.get("class") or "")}

    def handle_endtag(self, tag):
        if tag == "figure":
            self._fig = None
        elif tag == "table":
            self._in_score = self._in_prov = False
        elif tag == "td" and self._cell is not None:
            self._row["cells"].append(self._cell["text"].strip())
            if self._cell["verdict"]:
                self._row["verdict"] = self._cell["text"].strip()
            self._cell = None
        elif tag == "tr" and self._row is not None:
            if self._row["cells"]:  # the header row has <th> only
                (self.scorecard if self._in_score else self.provenance).append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._fig is not None:
            self._fig["text"] += data
        if self._cell is not None:
            self._cell["text"] += data


@pytest.mark.slow
def test_report_embeds_eight_figures_and_the_scorecard(tmp_path):
    """simulate, compare (STPPC, baseline and the ledger's variants), figures and report of
    an 8 s run (the baseline meets its barrier at about 6.9 s), through the driver."""
    res, build = tmp_path / "results", tmp_path / "build"
    rows = pd.DataFrame([bench._row("paper_run", "time_per_run", 0.0123, "s", ratio=7.5)],
                        columns=bench.COLUMNS)
    io.write_parquet(pd.concat([rows, bench.target_rows(rows)], ignore_index=True),
                     tmp_path / "bench.parquet")
    ctx = reproduce.Context(res, build, ["solver.t_end=8.0"], stage_overrides={
        "compare": ["controller.c=[60.0,58.0]"],
        "figures": ["formats=[png]", "dpi=150"],
        "report": [f"bench={tmp_path / 'bench.parquet'}"]})
    out = reproduce.reproduce(ctx, only=["simulate", "compare", "figures", "report"])
    assert {s: o.state for s, o in out.items()} == dict.fromkeys(out, "computed")
    claims = io.read_parquet(res / "compare/claims.parquet")
    base = io.read_json(res / "compare/run.json")
    assert base["baseline_status"] == "singular"
    page = (build / "report.html").read_text()

    doc = Page()
    doc.feed(page)
    assert list(doc.figures) == [f"fig{k}" for k in range(1, 9)]
    for name, fig in doc.figures.items():
        assert fig["imgs"] and all(src.startswith("data:image/png;base64,")
                                   for src in fig["imgs"]), f"{name} not embedded"
        assert "Paper caption" in fig["text"] and fig["quote"]
    assert "singularity problems" in doc.figures["fig6"]["text"]  # the paper's words

    assert len(doc.scorecard) == 7
    assert [r["verdict"] for r in doc.scorecard] == list(claims["verdict"])
    assert [r["cells"][0] for r in doc.scorecard] == [str(c) for c in claims["claim_id"]]

    assert not re.search(r'<script[^>]+src="http', page)  # opens offline
    assert not re.search(r'<(img|link)[^>]+(src|href)="(?!data:)[^"#]', page)
    assert "Assumptions register" in page and "A6" in page
    sim = io.read_json(res / "simulate/run.json")
    assert sim["config_hash"][:16] in page  # provenance
    assert f"{base['singularity_time']:.3f}" in page  # the baseline's singularity time
    # nothing asked for failed: the stages left out (ablate, robustness, tradeoff, frontier)
    # are grey notes, not red boxes
    assert not re.search(r'class="(missing|damaged|unverified)"', page)
    assert len(re.findall(r'class="note"[^>]*>Not part of this report', page)) >= 4
    comparison = page[page.index('id="comparison"'):]
    comparison = comparison[: comparison.index("</table>")]
    assert "<th>meaning</th>" in comparison  # every metric name beside what it is
    every = page[page.index('class="dataframe all-metrics"'):]
    assert "<th>meaning</th>" in every[: every.index("</thead>")]  # the full table too
    shown = re.findall(r'<th rowspan="\d+" valign="top">(\w+)</th>|<th>(\w+)</th>\s*<th>',
                       comparison)
    shown = {a or b for a, b in shown} & set(
        io.read_parquet(res / "compare/metrics.parquet")["metric"])
    assert len(shown) >= 30, sorted(shown)
    for m in shown:
        words = glossary.describe(m)
        assert words != m, f"metric {m} has no entry in the glossary"
        assert words.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;") \
            in comparison, m
    targets = page[page.index('class="dataframe bench-targets"'):]
    targets = re.sub(r"<[^>]+>", " ", targets[: targets.index("</table>")])
    assert re.search(r"paper run &lt;= 40 ms\s+0.0123\s+value &lt;= 0.04\s+met", targets)
    assert re.search(r"paper run &gt;= 60x LSODA\s+7.5\s+ratio &gt;= 60\s+NOT MET", targets)
    assert "issue" not in targets  # targets are named by what they are

    # what the run was built with: solver.t_end (every simulation stage), controller.c (compare)
    assert "Paper scenario" not in page and 'class="scenario modified"' in page
    top = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", page[page.index('id="scenario"'):]))
    top = top[: top.index("What was reproduced")]
    assert "Not the paper scenario" in top
    assert "solver.t_end=8.0 compare:controller.c=[60.0,58.0]" in top
    assert "compare controller.c [60.0,58.0] [52.0,58.0]" in top
    for stage in ("simulate", "compare", "ablate", "robustness", "tradeoff", "frontier"):  # not run: no row
        assert (f"{stage} solver.t_end 8.0 20.0" in top) == (stage in ("simulate", "compare"))
    for name, fig in doc.figures.items():  # beside each figure: the values it depends on
        warned = "did not run the paper scenario" in fig["text"]
        # the topology figure depends on topology.* alone, which this set did not change
        assert warned == (name != "fig1"), name
        assert ("solver.t_end = 8.0" in fig["text"]) == warned, name
    assert "controller.c = [60.0,58.0]" in doc.figures["fig6"]["text"]  # drawn from compare
    assert "controller.c = [60.0,58.0]" in doc.figures["fig3"]["text"]  # its claims' verdicts
    assert all("controller.c" in r["cells"][-1] for r in doc.scorecard)  # beside each claim
    prov = {r["cells"][0]: r["cells"] for r in doc.provenance}
    assert list(prov) == ["simulate", "compare", "ablate", "robustness", "tradeoff", "frontier",
                          "figures",
                          "report"]
    assert prov["compare"][2] == "solver.t_end=8.0 controller.c=[60.0,58.0]"
    assert prov["ablate"][1] == "not run" and prov["figures"][2] == 'dpi=150 formats=["png"]'

    rec = io.read_json(build / "report.json")  # the same table, sealed with the report
    assert not store.verify(build, strict=False, record_name="report.json")
    assert set(rec["files"]) == {"report.html", "report.scenario.json"}
    assert rec["scenario"] == io.read_json(build / "report.scenario.json")
    assert rec["scenario"]["paper"] is False
    assert rec["scenario"]["args"] == "solver.t_end=8.0 compare:controller.c=[60.0,58.0]"
    rows = {r["stage"]: r for r in rec["scenario"]["stages"]}
    assert {"key": "controller.c", "value": [60.0, 58.0], "default": [52.0, 58.0]} in \
        rows["compare"]["differences"]
    assert [d["key"] for d in rows["simulate"]["differences"]] == ["solver.t_end"]


def _report_of(tmp_path, sim_config) -> str:
    """The report of a result set holding only a simulate run record with ``sim_config``."""
    res, out = tmp_path / "results", tmp_path / "build" / "report.html"
    commit_run(res / "simulate", {"stage": "simulate", "status": "ok", "config": sim_config,
                                  "overrides": []})
    report_stage(compose_stage("report", [
        f"results={res}", f"figures={tmp_path / 'figures'}", f"out={out}",
        f"bench={tmp_path / 'bench.parquet'}"]))
    return out.read_text()


@pytest.mark.slow
def test_report_says_paper_scenario_only_when_nothing_differs(tmp_path):
    with reproduce.hydra_session():
        sim = reproduce.reference_config("simulate")
    page = _report_of(tmp_path / "paper", sim)
    assert 'class="scenario paper"' in page and "Paper scenario (Section 4)" in page
    assert "Not the paper scenario" not in page and 'class="differs"' not in page

    sat = {**sim["saturation"], "u_max": 25.0}  # the same config as a stage with an override
    page = _report_of(tmp_path / "umax", {**sim, "saturation": sat})
    assert "Paper scenario" not in page and "Not the paper scenario" in page
    assert re.search(r"simulate\s*</td>\s*<td><code>saturation.u_max</code></td>\s*<td><code>"
                     r"25.0</code></td>\s*<td><code>17.5</code>", page)
    # a figure warns of the differences it depends on: the topology figure of none here
    figure = {m[1]: m[2] for m in re.finditer(r'<figure [^>]*id="(fig\d)"(.*?)</figure>', page,
                                                 re.DOTALL)}
    assert 'class="differs"' not in figure["fig1"] and "saturation.u_max" in figure["fig2"]
    # the stages of the set that have no output are all named, the robustness stage too
    missing = re.search(r"Stages without output</strong>[^\n]*", page)[0]
    assert "ablate" in missing and "robustness" in missing, missing


def _designs_tables():
    """designs.parquet and robustness_designs.parquet of three designs (synthetic values):
    ``b`` stops singular on the paper scenario, ``c`` never completes across the design."""
    from stppc.analysis.comparison import DESIGN_COLUMNS, DESIGN_METRICS
    from stppc.analysis.robustness import design_fractions

    rows = []
    vals = {"a": {"completed": 1.0, "singularity_time": float("nan"), "t_last": 20.0,
                  "inside_bounds_after_T_a": 1.0, "rms_tracking_error_after_T_b": 0.125},
            "b": {"completed": 0.0, "singularity_time": 6.9085, "t_last": 6.908,
                  "inside_bounds_after_T_a": 0.0, "rms_tracking_error_after_T_b": 0.0203},
            "c[k=v]": {"completed": 0.0, "singularity_time": 1.7945, "t_last": 1.794,
                       "inside_bounds_after_T_a": 0.0,
                       "rms_tracking_error_after_T_b": float("nan")}}
    for k, (label, m) in enumerate(vals.items()):
        m = {name: m.get(name, 0.5 + k) for name, *_ in DESIGN_METRICS}
        for metric, v in m.items():
            rows.append({"design": label.split("[")[0], "label": label, "run": label,
                         "metric": metric, "value": v, "unit": "rad" if "rms" in metric else "s",
                         "aggregate": "run"})
    designs = pd.DataFrame(rows, columns=DESIGN_COLUMNS)
    pts = []
    for k in range(6):
        for label, ok in (("a", True), ("b", k < 2), ("c[k=v]", False)):
            pts.append({"sample": k, "design": "sobol", "controller": label,
                        "status": "ok" if ok else "singular", "completes": ok,
                        "inside_bounds": ok, "converged": ok and label == "b",
                        "rms": 0.01 * (k + 1) if ok else float("nan")})
    return designs, design_fractions(pd.DataFrame(pts))


class Leaderboard(HTMLParser):
    """Rows of the designs leaderboard: design -> {(source, key): (text, value)}."""

    def __init__(self):
        super().__init__()
        self.rows, self._row, self._cell = {}, None, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "tr" and "data-design" in a:
            self._row = self.rows.setdefault(a["data-design"], {})
        elif tag == "td" and self._row is not None and "data-key" in a:
            self._cell = [(a["data-source"], a["data-key"]), "", a["data-value"]]

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            key, text, v = self._cell
            self._row[key] = (text.strip(), float(v) if v else None)
            self._cell = None
        elif tag == "tr":
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[1] += data


def test_designs_section_leaderboard_and_golden_scenarios(tmp_path):
    """The section "Saturation-handling designs compared": one leaderboard row per design with
    the values of designs.parquet and robustness_designs.parquet, text computed from them, the
    figures (here absent: said so); the provenance names the golden scenarios of the files."""
    import json

    res, out = tmp_path / "results", tmp_path / "build" / "report.html"
    designs, rdesigns = _designs_tables()
    commit_run(res / "compare", {"stage": "compare", "status": "ok"},
               {"designs.parquet": designs})
    commit_run(res / "robustness", {"stage": "robustness", "status": "ok"},
               {"robustness_designs.parquet": rdesigns})
    golden = tmp_path / "golden"
    io.write_json({"about": "Golden metrics of the paper scenario; rewritten by make golden",
                   "metrics": [{"run": "stppc", "metric": "m"}, {"run": "baseline",
                                                                "metric": "m"}]},
                  golden / "paper_metrics.json")
    io.write_json({"scenarios": {"zz_top": {"of": "stppc", "why": "R99: a reading"},
                                 "qq_short": {"of": "baseline", "why": "no limits"}},
                   "metrics": [{"run": "zz_top", "metric": "m"}]},
                  golden / "scenario_metrics.json")
    with reproduce.hydra_session():
        sim = reproduce.reference_config("simulate")
    cfg = compose_stage("report", [
        f"results={res}", f"figures={tmp_path / 'figures'}", f"out={out}",
        f"bench={tmp_path / 'bench.parquet'}"])
    commit_run(res / "simulate", {"stage": "simulate", "status": "ok", "config": sim,
                                  "overrides": []})
    report_stage({**cfg, "golden": str(golden / "paper_metrics.json")})
    page = out.read_text()
    sec = page[page.index("Saturation-handling designs compared"):
               page.index("Reconstruction choices and assumptions register")]

    board = Leaderboard()
    board.feed(sec)
    assert list(board.rows) == ["a", "b", "c[k=v]"]
    for label, cells in board.rows.items():
        d = designs[designs["label"] == label].set_index("metric")["value"]
        for (src, key), (text, v) in cells.items():
            if src == "paper":
                assert v == d[key] or (pd.isna(v) and pd.isna(d[key])), (label, key)
            else:
                r = rdesigns[(rdesigns["controller"] == label) & (rdesigns["outcome"] == key)]
                want = r["median"] if key.startswith("rms_") else r["fraction"]
                want = float(want.iloc[0])
                assert v == want or (pd.isna(v) and pd.isna(want)), (label, key)
                if not key.startswith("rms_"):
                    assert f"({int(r['holds'].iloc[0])} of 6)" in text
        assert cells[("paper", "completed")][0] == ("yes" if label == "a" else "no")
    assert board.rows["b"][("paper", "singularity_time")][0] == "6.909"
    text = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", sec))
    assert "Runs to the end of the horizon: a ." in text
    assert "b at t = 6.9085 s" in text and "c[k=v] at t = 1.7945 s" in text
    assert "a 1.000 [" in text and "Never completes: c[k=v] ." in text
    assert "No Sobol point has every design completed" in text
    assert "not available: extra_designs_tracking.png" in text
    assert "not available: extra_designs_rms.png" in text

    prov = page[page.index('id="golden-scenarios"'):]
    prov = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", prov[: prov.index("</table>")]))
    gold = json.loads((golden / "scenario_metrics.json").read_text())["scenarios"]
    for name, info in gold.items():
        assert f"{name} {info['of']} {info['why']}" in prov
    assert "paper scenario (Section 4) stppc, baseline Golden metrics of the paper scenario" \
        in prov


@pytest.mark.parametrize("figures", [True, False])
def test_a_missing_result_set_is_refused_naming_it(tmp_path, figures):
    """A result set that is not there is bad input, named by its key, also when a figures
    directory exists (whose record cannot vouch for tables that are not there); nothing is
    written."""
    from stppc.errors import ConfigError

    fig = tmp_path / "figs"
    if figures:
        fig.mkdir()
    cfg = {**compose_stage("report"), "results": str(tmp_path / "nosuch"), "figures": str(fig),
           "out": str(tmp_path / "build" / "report.html")}
    with pytest.raises(ConfigError, match=r"results=.*nosuch.*no such directory"):
        report_stage(cfg)
    assert not (tmp_path / "build").exists()
