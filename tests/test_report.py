"""The report stage: from a short run to one self-contained HTML file with the eight figures
(each beside the paper's words), the seven-row claim scorecard and the provenance."""

import re
from html.parser import HTMLParser

import pandas as pd
import pytest

from stppc import io, stages
from tests.conftest import compose_plain

VERDICTS = ["reproduced", "reproduced", "reproduced under assumption", "reproduced",
            "not reproduced", "reproduced", "reproduced"]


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


def short_results(root, t_end=8.0):
    """Results of a short run: the simulate stage (STPPC) and, laid out as the compare stage's
    tables (docs/ARCHITECTURE.md), STPPC and the baseline on the same scenario. The claims
    table is made up here: the report must show whatever it holds."""
    runs, sim_rec = {}, None
    for ctrl in ("stppc", "ptftc"):
        cfg = compose_plain([f"controller={ctrl}", f"solver.t_end={t_end}"])
        out = root / ("simulate" if ctrl == "stppc" else f"tmp_{ctrl}")
        rec = stages.simulate_stage(cfg, out)
        sim_rec = sim_rec or rec
        runs[ctrl] = (rec, io.read_parquet(out / "trajectories.parquet"))
    traj = pd.concat([t.assign(run=c, controller=c, variant="default") for c, (_, t) in
                      runs.items()], ignore_index=True)
    traj = traj[["run", "controller", "variant"] + [c for c in traj.columns
                                                   if c not in ("run", "controller", "variant")]]
    cmp_dir = root / "compare"
    io.write_parquet(traj, cmp_dir / "trajectories.parquet")
    base = runs["ptftc"][0]
    metrics = pd.DataFrame([
        {"run": c, "controller": c, "variant": "default", "agent": 0,
         "metric": "singularity_time", "unit": "s",
         "value": r["event_time"] if r["status"] == "singular" else float("nan")}
        for c, (r, _) in runs.items()])
    io.write_parquet(metrics, cmp_dir / "metrics.parquet")
    claims = pd.DataFrame({
        "claim_id": [f"C{k}" for k in range(1, 8)],
        "claim": [f"claim {k} of Section 4" for k in range(1, 8)],
        "verdict": VERDICTS, "measured": [f"m{k}" for k in range(1, 8)],
        "threshold": [f"thr{k}" for k in range(1, 8)], "assumptions": ["A6"] * 7,
        "evidence": ["Figures 3-5", "Figure 3", "Figures 3-5", "Figure 6", "Figure 7",
                     "Figure 8", "Figures 2-8"], "note": [""] * 7,
        "measured_value": [float(k) for k in range(1, 8)], "threshold_value": [1.0] * 7})
    io.write_parquet(claims, cmp_dir / "claims.parquet")
    io.write_json({"stage": "compare", "status": "ok", "config": base["config"],
                   "runs": {c: {"controller": c, "status": r["status"],
                                "event_time": r["event_time"], "event_agent": r["event_agent"]}
                            for c, (r, _) in runs.items()}}, cmp_dir / "run.json")
    return sim_rec, claims, base


@pytest.mark.slow
def test_report_embeds_eight_figures_and_the_scorecard(tmp_path):
    from pipelines.figures import figures_stage
    from pipelines.report import report_stage

    res, build = tmp_path / "results", tmp_path / "build"
    sim_rec, claims, base = short_results(res)
    assert base["status"] == "singular"  # the baseline meets the barrier before t = 8 s
    figs = figures_stage({"results": str(res), "out_dir": str(build / "figures"), "dpi": 150,
                          "formats": ["png"]})
    assert figs["missing"] == {"extra_ablation": figs["missing"]["extra_ablation"]}
    cfg = {"results": str(res), "figures": str(build / "figures"),
           "notebook": "reports/report.py", "reconstruction": "reports/reconstruction.md",
           "bench": str(tmp_path / "no_bench.parquet"), "out": str(build / "report.html"),
           "timeout": 300}
    rec = report_stage(cfg)
    assert not rec["reused"]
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
    assert [r["cells"][0] for r in doc.scorecard] == list(claims["claim_id"])

    assert not re.search(r'<script[^>]+src="http', page)  # opens offline
    assert not re.search(r'<(img|link)[^>]+(src|href)="(?!data:)[^"#]', page)
    assert "Assumptions register" in page and "A6" in page
    assert sim_rec["config_hash"][:16] in page  # provenance
    assert f"{base['event_time']:.3f}" in page  # baseline singularity time from metrics

    again = report_stage(cfg)
    assert again["reused"]
