"""The report stage: from a short run to one self-contained HTML file with the eight figures
(each beside the paper's words), the seven-row claim scorecard (as in claims.parquet) and
the provenance."""

import re
from html.parser import HTMLParser

import pandas as pd
import pytest

from pipelines import reproduce
from stppc import bench, io


class Page(HTMLParser):
    """The parts of the report the test checks: paper figures (id, image sources, text,
    quote) and the rows of the scorecard table."""

    def __init__(self):
        super().__init__()
        self.figures, self.scorecard = {}, []
        self._fig = self._row = self._cell = None
        self._in_score = False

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
        elif tag == "tr" and self._in_score:
            self._row = {"cells": [], "verdict": None}
        elif tag == "td" and self._row is not None:
            self._cell = {"text": "", "verdict": "verdict" in (a.get("class") or "")}

    def handle_endtag(self, tag):
        if tag == "figure":
            self._fig = None
        elif tag == "table":
            self._in_score = False
        elif tag == "td" and self._cell is not None:
            self._row["cells"].append(self._cell["text"].strip())
            if self._cell["verdict"]:
                self._row["verdict"] = self._cell["text"].strip()
            self._cell = None
        elif tag == "tr" and self._row is not None:
            if self._row["cells"]:  # the header row has <th> only
                self.scorecard.append(self._row)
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
    targets = page[page.index('class="dataframe bench-targets"'):]
    targets = re.sub(r"<[^>]+>", " ", targets[: targets.index("</table>")])
    assert re.search(r"paper run &lt;= 40 ms\s+0.0123\s+value &lt;= 0.04\s+met", targets)
    assert re.search(r"paper run &gt;= 60x LSODA\s+7.5\s+ratio &gt;= 60\s+NOT MET", targets)
