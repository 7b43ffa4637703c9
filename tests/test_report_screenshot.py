"""tools/report_screenshot.py: the red boxes of a rendered report, and its answer without a
browser (the walk of the README renders a real report with it)."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("report_screenshot",
                                               ROOT / "tools/report_screenshot.py")
shot = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(shot)

PAGE = """<html><body><h1>r</h1>
<div class="note">Not part of this report: the <b>ablate</b> stage</div>
<div class="missing" style="border:1px dashed #c00">not available: <div>x.parquet</div> (why)</div>
<p>after</p><img src="data:image/png;base64,AAAA"><img src="other.png">
<div class="outer"><div class="damaged">does not verify: bad</div></div>
</body></html>"""


@pytest.mark.unit
def test_boxes_reads_each_box_with_its_nested_text():
    b = shot.Boxes()
    b.feed(PAGE)
    found = [(k, " ".join(t.split())) for k, t, _ in b.found]
    assert found == [("note", "Not part of this report: the ablate stage"),
                     ("missing", "not available: x.parquet (why)"),
                     ("damaged", "does not verify: bad")]
    assert b.images == 1  # only embedded figures count


def test_without_a_browser_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    report = tmp_path / "report.html"
    report.write_text(PAGE)
    monkeypatch.delenv("CHROMIUM", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    assert shot.main([str(report)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no headless browser found" in err[0]
    assert shot.main([str(tmp_path / "none.html")]) == 2
    assert "no report at" in capsys.readouterr().err


@pytest.mark.skipif(shot.browser() is None, reason="no headless Chromium on this machine")
@pytest.mark.timeout(300)
def test_a_real_render_lists_the_red_box_and_writes_tiles(tmp_path, capsys):
    report = tmp_path / "report.html"
    report.write_text(PAGE.replace("<p>after</p>", "<p>after</p>" * 400))
    assert shot.main([str(report), "--out", str(tmp_path / "shots"), "--width", "800"]) == 1
    out = capsys.readouterr().out
    assert "2 red boxes, 1 notes" in out and "RED  missing: not available: x.parquet" in out
    tiles = sorted((tmp_path / "shots").glob("report-*.png"))
    assert len(tiles) >= 2  # 400 paragraphs are taller than one tile
    from PIL import Image

    assert {Image.open(t).size[0] for t in tiles} == {800}
