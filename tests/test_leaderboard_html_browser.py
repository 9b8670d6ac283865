"""report.html in headless Chromium: loads without console errors, shows the right numbers, every
image decodes, the table sorter sorts, and a screenshot can be taken.

The page is checked twice: as written (Chromium's own console log, ``--enable-logging=stderr``,
must hold no console message or uncaught error), and as a probe copy with a small script
injected first in ``<head>`` that records errors (``window.onerror``, ``console.error``) and,
after load, the number of broken images and the row order after clicking a header; the probe
writes its findings into a ``<pre id="probe">`` that ``--dump-dom`` hands back. Skipped when no
Chromium is installed (Debian / Ubuntu: ``apt-get install chromium``).
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.test_leaderboard_report import FAST, make_world, world_board

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")

PROBE = """<script>
window.__probe = {errors: []};
window.addEventListener('error', function (e) {
  window.__probe.errors.push('error: ' + (e.message || (e.target && (e.target.src || e.target.tagName)) || e));
}, true);
window.addEventListener('unhandledrejection', function (e) { window.__probe.errors.push('rejection: ' + e.reason); });
(function () {
  var orig = console.error;
  console.error = function () { window.__probe.errors.push('console: ' + Array.prototype.join.call(arguments, ' '));
                                 return orig.apply(console, arguments); };
})();
window.addEventListener('load', function () {
  var p = window.__probe, imgs = document.images, broken = 0;
  for (var i = 0; i < imgs.length; i++) if (!(imgs[i].complete && imgs[i].naturalWidth > 0)) broken++;
  p.images = imgs.length; p.broken = broken;
  var names = function () { return Array.prototype.map.call(
      document.querySelectorAll('#table-pdms_mean tbody tr'), function (r) { return r.cells[0].textContent; }); };
  p.before = names();
  var th = document.querySelectorAll('#table-pdms_mean thead tr.columns th')[2];  /* first category */
  th.click(); p.ascending = names();
  th.click(); p.descending = names();
  p.human_last = document.querySelector('#table-pdms_mean tfoot tr').cells[0].textContent;
  var pre = document.createElement('pre'); pre.id = 'probe'; pre.textContent = JSON.stringify(p);
  document.body.appendChild(pre);
});
</script>"""


def find_browser() -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no Chromium on PATH (looked for " + ", ".join(BROWSERS) + "); install it, e.g. "
                "`apt-get install chromium` on Debian / Ubuntu, to run the browser checks")


def chromium(browser: str, url: str, *extra: str, tmp: Path) -> subprocess.CompletedProcess:
    args = [browser, "--headless", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
            "--disable-extensions", "--disable-background-networking", "--disable-sync", "--mute-audio",
            f"--user-data-dir={tmp / 'profile'}", "--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000",
            *extra, url]
    if os.geteuid() == 0:
        args.insert(1, "--no-sandbox")  # Chromium refuses to run as root with its sandbox
    return subprocess.run(args, capture_output=True, text=True, timeout=90, env={**os.environ, "HOME": str(tmp)})


class Tables(HTMLParser):
    """Every <table id=...> as rows of (text, data-value) cells."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[tuple[str, str | None]]]] = {}
        self._table: str | None = None
        self._cell: list[str] | None = None
        self._value: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._table = a.get("id", f"t{len(self.tables)}")
            self.tables[self._table] = []
        elif tag == "tr" and self._table:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table:
            self._cell, self._value = [], a.get("data-value")
        elif tag == "span" and self._cell is not None and a.get("class") == "ci":
            self._cell.append(" | ")

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._table:
            self.tables[self._table][-1].append(("".join(self._cell).strip(), self._value))
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    from leaderboard.board import load_board
    from leaderboard.report import build_report, write_report

    browser = find_browser()
    root = tmp_path_factory.mktemp("browser")
    world, runs = make_world(root)
    board = load_board(world_board(root / "board", world, runs))
    report = build_report(board, FAST)
    paths = write_report(report, root / "report", formats=("html",), gallery_k=1)
    return browser, root, report, paths["html"], runs


def test_page_loads_without_console_errors(page):
    browser, root, _, path, _ = page
    run = chromium(browser, path.as_uri(), "--dump-dom", tmp=root)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "navsafe leaderboard: world" in run.stdout
    bad = [line for line in run.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    assert not bad, "\n".join(bad)


@pytest.fixture(scope="module")
def probed(page):
    browser, root, _, path, _ = page
    text = path.read_text()
    probe = path.with_name("probe.html")
    probe.write_text(text.replace("<head>", "<head>\n" + PROBE, 1))
    run = chromium(browser, probe.as_uri(), "--dump-dom", tmp=root)
    assert run.returncode == 0, run.stderr[-3000:]
    m = re.search(r'<pre id="probe">(.*?)</pre>', run.stdout, re.S)
    assert m, "the probe never ran (no <pre id=probe> in the dumped DOM)\n" + run.stderr[-2000:]
    parser = Tables()
    parser.feed(run.stdout)
    return json.loads(html.unescape(m.group(1))), parser.tables


def test_no_errors_and_every_image_decodes(probed, page):
    probe, _ = probed
    report = page[2]
    assert probe["errors"] == []
    n_thumbs = sum(1 for i in report.gallery.items if i.image is not None)
    assert n_thumbs >= 6  # the gallery drew thumbnails ...
    assert probe["images"] == 3 + n_thumbs  # ... and the page holds them and the 3 plots
    assert probe["broken"] == 0


def test_tables_hold_the_numbers(probed, page):
    _, tables = probed
    report, runs = page[2], page[4]
    pdms = tables["table-pdms_mean"]
    header = [c for c, _ in pdms[0]]
    assert header == ["Entry", "Seeds", "RDBT", "EXR", "YLD", "Overall (micro)", "Overall (macro)", "All tokens"]
    assert [c for c, _ in pdms[1]] == ["Num. Scenarios", "", "2", "1", "2", "5", "5", "6"]
    rows = {r[0][0]: r for r in pdms[2:]}
    multi = rows["multi"]
    assert multi[1][0] == "3"
    assert all(c.startswith("70.0 ± 10.0 | [70.0, 70.0]") for c, _ in multi[2:])
    assert float(multi[2][1]) == pytest.approx(0.7)
    # the human row: the mean of its evaluated PDMS over the two Roundabout tokens, by hand
    res = pd.read_parquet(runs["human"] / "results.parquet").set_index("token")
    rdbt = [t for t, c in report.board.categories.items() if c == "Roundabout"]
    expected = 100 * res.loc[rdbt, "pdms"].mean()
    human = rows["human (upper bound)"]
    assert human[2][0].split(" | ")[0] == f"{expected:.1f}"
    assert float(human[2][1]) == pytest.approx(expected / 100)
    allv = 100 * res["pdms"].mean()
    assert human[7][0].split(" | ")[0] == f"{allv:.1f}"
    assert "old" not in rows  # stale: listed apart, not in the table


def test_sorting_works(probed, page):
    probe, tables = probed
    report = page[2]
    assert probe["before"] == report.ranked
    rdbt = {n: float(report.value(n, "Roundabout")["mean"]) for n in report.ranked}
    assert probe["ascending"] == sorted(report.ranked, key=lambda n: (rdbt[n], n))
    assert [rdbt[n] for n in probe["descending"]] == sorted(rdbt.values(), reverse=True)
    assert probe["human_last"] == "human (upper bound)"  # the bound stays in the footer


def test_screenshot(page):
    from PIL import Image

    browser, root, _, path, _ = page
    shot = root / "report_screenshot.png"
    run = chromium(browser, path.as_uri(), f"--screenshot={shot}", "--window-size=1280,1600",
                   "--hide-scrollbars", tmp=root)
    assert run.returncode == 0 and shot.is_file(), run.stderr[-3000:]
    with Image.open(shot) as img:
        assert img.size == (1280, 1600)
        assert len(np.unique(np.asarray(img.convert("L").resize((64, 80))))) > 10  # not a blank page


LAYOUT_PROBE = """<script>
window.addEventListener('load', function () {
  var w = window.innerWidth, wide = [];
  var all = document.body.getElementsByTagName('*');
  for (var i = 0; i < all.length; i++) {
    var el = all[i];
    if (el.closest('.scroll')) continue;  // inside a scroller: it may be wider, the scroller is not
    var r = el.getBoundingClientRect();
    if (r.width > 0 && r.right > w + 1) wide.push(el.tagName + (el.className ? '.' + el.className : '') + ' ' + Math.round(r.right));
  }
  var scrollers = document.querySelectorAll('.scroll'), scrolled = 0;
  for (var j = 0; j < scrollers.length; j++) {
    if (scrollers[j].getBoundingClientRect().right > w + 1) wide.push('scroller ' + j);
    if (scrollers[j].scrollWidth > scrollers[j].clientWidth) scrolled++;
  }
  var doc = (window.parent && window.parent !== window) ? window.parent.document : document;
  var pre = doc.createElement('pre'); pre.id = 'layout';
  pre.textContent = JSON.stringify({width: w, page: document.documentElement.scrollWidth, wide: wide.slice(0, 10),
                                    tables: scrollers.length, scrolled: scrolled});
  doc.body.appendChild(pre);
});
</script>"""


@pytest.mark.parametrize("width", [1400, 390])
def test_the_page_fits_a_desktop_and_a_phone_width(page, width):
    """No element wider than the window but inside a horizontal scroller; the page itself never
    scrolls sideways; at a phone's width the wide tables scroll inside their box."""
    browser, root, _, path, _ = page
    probe = path.with_name(f"layout_{width}.html")
    probe.write_text(path.read_text().replace("</body>", LAYOUT_PROBE + "</body>", 1))
    # headless Chromium's window is at least 500 px wide: a phone's width is an iframe of it
    frame = path.with_name(f"frame_{width}.html")
    frame.write_text(f'<!doctype html><html><body style="margin:0"><iframe src="{probe.name}" width="{width}" '
                     'height="900" style="border:0"></iframe></body></html>')
    run = chromium(browser, frame.as_uri(), "--dump-dom", "--window-size=1400,900", "--allow-file-access-from-files",
                   tmp=root)
    assert run.returncode == 0, run.stderr[-2000:]
    m = re.search(r'<pre id="layout">(.*?)</pre>', run.stdout, re.S)
    assert m, "the layout probe never ran\n" + run.stderr[-2000:]
    got = json.loads(html.unescape(m.group(1)))
    assert got["width"] == width
    assert got["wide"] == [], got
    assert got["page"] <= width + 1, got
    assert got["tables"] >= 5
    if width < 500:
        assert got["scrolled"] >= 1, got  # the per-category tables scroll in their box on a phone
