"""The report as a real browser shows it: headless Chromium renders ``reports/build/report.html``,
this lists the boxes the rendered page shows in red and writes the page as PNG screenshots.

    .venv/bin/python tools/report_screenshot.py [REPORT] [--out DIR] [--width PX]

The rendered DOM (``chromium --dump-dom``) is searched for the report's red boxes: ``missing``
("not available: ..."), ``damaged`` ("does not verify: ...") and ``unverified`` (records read
without verification). The orange ``differs`` boxes (a stage that did not run the paper
scenario) and the grey ``note`` boxes (something not asked for) are listed but are not faults.
The page is captured at ``--width`` pixels (default 1280) and cut into tiles of 2000 pixels,
``DIR/report-01.png`` and on (default: ``report-screenshots/`` beside the report).

Exit status: 0 when no red box shows, 1 when one does (each is printed), 2 when no headless
browser is found (Debian's package ``chromium``, or ``CHROMIUM=/path/to/chrome``) or the
report cannot be read or rendered.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from html.parser import HTMLParser
from pathlib import Path

#: Boxes that mean something the user asked for failed or cannot be shown.
RED = ("missing", "damaged", "unverified")
#: Boxes that inform: a changed scenario, a stage not asked for.
INFO = ("differs", "note")
#: The flags a headless Chromium needs on a machine without network or display.
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars")
TILE = 2000
#: The tallest page captured (Chromium's time grows faster than the height: 10 s at 38,000).
MAX_HEIGHT = 60000
#: Appended to a copy of the page: the rendered height, read back from the dumped DOM, so
#: that one screenshot of exactly that height holds the whole page.
MEASURE = ('<script>document.documentElement.setAttribute("data-page-height", '
           'Math.ceil(document.documentElement.scrollHeight))</script>')


def browser() -> str | None:
    """The headless browser to use: ``$CHROMIUM``, else the first Chromium on ``PATH``."""
    if os.environ.get("CHROMIUM"):
        return os.environ["CHROMIUM"]
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


class Boxes(HTMLParser):
    """The report's boxes (``<div class=...>`` of :data:`RED` and :data:`INFO`) and their text."""

    def __init__(self):
        super().__init__()
        self.found: list[list] = []  # [class, text, open divs inside it]
        self.images = 0
        self._open: list[list] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img" and (a.get("src") or "").startswith("data:image/png"):
            self.images += 1
        if tag != "div":
            return
        for box in self._open:
            box[2] += 1
        kind = next((c for c in (a.get("class") or "").split() if c in RED + INFO), None)
        if kind:
            entry = [kind, "", 0]
            self.found.append(entry)
            self._open.append(entry)

    def handle_endtag(self, tag):
        if tag != "div" or not self._open:
            return
        for box in list(self._open):
            box[2] -= 1
            if box[2] < 0:
                self._open.remove(box)

    def handle_data(self, data):
        for box in self._open:
            box[1] += data


def render(chrome: str, url: str, args: list[str], profile: str, timeout: float = 120):
    """One headless Chromium call, in a fresh profile; its completed process."""
    return subprocess.run([chrome, *FLAGS, f"--user-data-dir={profile}", *args, url],
                          capture_output=True, text=True, timeout=timeout, check=False)


def tiles(shot: Path, out: Path) -> list[Path]:
    """Cut the full-height screenshot into :data:`TILE`-pixel tiles, the blank tail dropped."""
    from PIL import Image, ImageChops

    img = Image.open(shot).convert("RGB")
    bg = Image.new("RGB", img.size, img.getpixel((img.width - 1, img.height - 1)))
    box = ImageChops.difference(img, bg).getbbox()
    height = min(img.height, (box[3] + 20) if box else img.height)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("report-*.png"):
        old.unlink()
    paths = []
    for k, top in enumerate(range(0, height, TILE), 1):
        path = out / f"report-{k:02d}.png"
        img.crop((0, top, img.width, min(top + TILE, height))).save(path)
        paths.append(path)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", nargs="?", default="reports/build/report.html")
    ap.add_argument("--out", default=None, help="folder of the PNG tiles")
    ap.add_argument("--width", type=int, default=1280)
    a = ap.parse_args(argv)
    report = Path(a.report).resolve()
    if not report.is_file():
        print(f"report_screenshot: no report at {a.report} (make reproduce writes one)",
              file=sys.stderr)
        return 2
    chrome = browser()
    if chrome is None:
        print("report_screenshot: no headless browser found: install Debian's package chromium "
              "or set CHROMIUM=/path/to/chrome", file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else report.parent / "report-screenshots"
    with tempfile.TemporaryDirectory(prefix="stppc-chromium-") as tmp:
        page = Path(tmp) / "page.html"  # the report is self-contained: a copy renders alike
        page.write_text(report.read_text(errors="replace") + MEASURE)
        url = page.as_uri()
        dom = render(chrome, url, ["--dump-dom", f"--window-size={a.width},1000"], f"{tmp}/dom")
        if dom.returncode != 0 or "<body" not in dom.stdout:
            last = (dom.stderr.strip().splitlines() or ["no output"])[-1]
            print(f"report_screenshot: {chrome} could not render {a.report}: {last}",
                  file=sys.stderr)
            return 2
        m = re.search(r'data-page-height="(\d+)"', dom.stdout)
        height = int(m[1]) if m else MAX_HEIGHT
        shot = Path(tmp) / "page.png"
        render(chrome, url, [f"--window-size={a.width},{min(height, MAX_HEIGHT)}",
                             f"--screenshot={shot}"], f"{tmp}/shot")
        paths = tiles(shot, out) if shot.is_file() else []
    parser = Boxes()
    parser.feed(dom.stdout)
    red = [(k, " ".join(t.split())) for k, t, _ in parser.found if k in RED]
    info = [(k, " ".join(t.split())) for k, t, _ in parser.found if k in INFO]
    print(f"{a.report}: rendered by {Path(chrome).name}, {parser.images} figures, "
          f"{len(red)} red boxes, {len(info)} notes")
    for kind, text in red + info:
        print(f"  {'RED ' if kind in RED else 'info'} {kind}: {text[:160]}")
    if paths:
        print(f"screenshots: {paths[0]} .. {paths[-1].name} ({len(paths)} tiles, {a.width} px "
              f"wide, the page {height} px tall"
              + (f", cut at {MAX_HEIGHT} px)" if height > MAX_HEIGHT else ")"))
    else:
        print("screenshots: none (the browser wrote no image)")
    return 1 if red else 0


if __name__ == "__main__":
    sys.exit(main())
