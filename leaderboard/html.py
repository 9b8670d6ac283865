"""The report as ONE self-contained HTML file.

Every picture is embedded as a ``data:`` URI (base64 PNG / JPEG); CSS and a small table sorter
are inline; the page loads no external resource of any kind (no fonts, CDNs or images by URL), so
it can be mailed, archived or opened offline. Clicking a column header sorts the ranked rows by
that column (numbers by the cell's ``data-value``, names as text; again to reverse); the Num.
Scenarios row stays on top and the human upper bound at the bottom. Each score cell shows the
mean (± std over seeds) with its bootstrap interval beneath it and as its tooltip.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import TYPE_CHECKING

from navsafe.errors import NavsafeError

if TYPE_CHECKING:
    from leaderboard.report import Cell, Report, Table

MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:1.5em auto;max-width:1400px;
  padding:0 1em;color:#222;line-height:1.4}
.banner{background:#fff3e0;border:2px solid #e65100;color:#b35900;font-weight:bold;padding:.6em 1em;
  margin-bottom:1em;border-radius:4px}
h1{font-size:1.5em}h2{font-size:1.25em;margin-top:1.6em;border-bottom:1px solid #ddd}h3{font-size:1.05em}
table{border-collapse:collapse;margin:.5em 0 .3em;font-size:.86em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right;white-space:nowrap}
th:first-child,td:first-child{text-align:left}
thead th{background:#f0f0f0;cursor:pointer;user-select:none}
thead th[aria-sort=ascending]::after{content:" \\25B2"}thead th[aria-sort=descending]::after{content:" \\25BC"}
tr.fixed td{background:#fafafa;font-weight:600}
tfoot td{font-style:italic;background:#f4fbf4}
td.best{font-weight:bold}
.ci{display:block;color:#777;font-size:.8em}
.note{color:#555;font-size:.85em;margin:.2em 0 1em}
.scroll{overflow-x:auto;max-width:100%}
.plots img{max-width:100%;height:auto;margin:.5em 0;border:1px solid #eee}
.gallery{display:flex;flex-wrap:wrap;gap:.8em;margin-bottom:1em}
figure{margin:0;width:440px;max-width:100%;font-size:.8em}figure img{width:100%;height:auto;border:1px solid #ddd}
.missing{width:440px;max-width:100%;height:110px;display:flex;align-items:center;justify-content:center;background:#f6f6f6;
  border:1px dashed #bbb;color:#a00;padding:.3em;box-sizing:border-box;text-align:center}
"""

JS = """
(function(){
  function key(cell){
    var v = cell.getAttribute('data-value');
    if (v !== null && v !== '' && !isNaN(parseFloat(v))) return {num: true, v: parseFloat(v)};
    return {num: false, v: (cell.textContent || '').trim().toLowerCase()};
  }
  function sortBy(th){
    var table = th.closest('table'), body = table.tBodies[0];
    if (!body) return;
    var idx = Array.prototype.indexOf.call(th.parentNode.children, th);
    var asc = th.getAttribute('aria-sort') !== 'ascending';
    var heads = th.parentNode.children;
    for (var i = 0; i < heads.length; i++) heads[i].removeAttribute('aria-sort');
    th.setAttribute('aria-sort', asc ? 'ascending' : 'descending');
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function(a, b){
      var x = key(a.cells[idx]), y = key(b.cells[idx]);
      if (x.num !== y.num) return x.num ? -1 : 1;  /* cells without a number go last */
      var c = x.v < y.v ? -1 : (x.v > y.v ? 1 : 0);
      return asc ? c : -c;
    });
    rows.forEach(function(r){ body.appendChild(r); });
  }
  document.querySelectorAll('table.sortable thead tr.columns th').forEach(function(th){
    th.addEventListener('click', function(){ sortBy(th); });
  });
})();
"""


def data_uri(path: str | Path) -> str:
    """``data:image/...;base64,...`` of a PNG or JPEG file."""
    path = Path(path)
    mime = MIME.get(path.suffix.lower())
    if mime is None:
        raise NavsafeError(f"{path}: not a PNG or JPEG picture")
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _td(cell: Cell, extra: str = "") -> str:
    attrs = []
    if cell.value is not None:
        attrs.append(f'data-value="{cell.value:.10g}"')
    if cell.ci:
        attrs.append(f'title="95 % interval {_e(cell.ci)}"')
    classes = [c for c in (extra, "best" if cell.best else "") if c]
    if classes:
        attrs.append(f'class="{" ".join(classes)}"')
    inner = _e(cell.text)
    if cell.ci and cell.ci != cell.text:
        inner += f'<span class="ci">{_e(cell.ci)}</span>'
    return f"<td {' '.join(attrs)}>{inner}</td>" if attrs else f"<td>{inner}</td>"


def table_html(table: Table) -> str:
    out = [f"<h3>{_e(table.title)}</h3>", '<div class="scroll">',
           f'<table class="sortable" id="table-{_e(table.key)}">', "<thead>",
           '<tr class="columns">' + "".join(f'<th title="{_e(t)}">{_e(c)}</th>' for c, t in zip(table.columns, table.titles))
           + "</tr>"]
    for row in table.head:
        out.append('<tr class="fixed">' + "".join(_td(c) for c in row) + "</tr>")
    out.append("</thead><tbody>")
    for row in table.body:
        out.append("<tr>" + "".join(_td(c) for c in row) + "</tr>")
    out.append("</tbody>")
    if table.foot:
        out.append("<tfoot>" + "".join("<tr>" + "".join(_td(c) for c in row) + "</tr>" for row in table.foot)
                   + "</tfoot>")
    out.append("</table></div>")
    if table.note:
        out.append(f'<p class="note">{_e(table.note)}</p>')
    return "\n".join(out)


def _gallery_html(report: Report) -> list[str]:
    from leaderboard.stats import category_code

    g = report.gallery
    if g is None:
        return []
    out = ["<h2>Failure gallery</h2>",
           f'<p class="note">Per category, the {g.k} lowest-PDMS tokens (below 1) of each entry\'s first seed: BEV '
           "(entry's trajectory red, human green) beside CAM_F0, and the subscores that failed.</p>"]
    if g.note:
        out.append(f'<p class="note">{_e(g.note)}</p>')
    for category, per_entry in g.by_category().items():
        out.append(f"<h3>{_e(category_code(category))}: {_e(category)}</h3>")
        out.append('<div class="gallery">')
        for entry, items in per_entry.items():
            for it in items:
                cap = (f"<b>{_e(entry)}</b> · <code>{_e(it.token)}</code> · seed {it.seed} · "
                       f"PDMS {100 * it.pdms:.1f}<br>{_e(it.failed)}")
                if it.image is not None and Path(it.image).is_file():
                    pic = f'<img alt="{_e(entry)} {_e(it.token)}" src="{data_uri(it.image)}">'
                else:
                    pic = f'<div class="missing">{_e(it.note or "thumbnail missing")}</div>'
                out.append(f"<figure>{pic}<figcaption>{cap}</figcaption></figure>")
        out.append("</div>")
    return out


def report_html(report: Report, plots: dict[str, Path] | None = None) -> str:
    """The whole page as a string (see the module doc)."""
    from leaderboard.report import STALE_NOTE, _intro, _legend

    body = []
    if report.synthetic_label:
        body.append(f'<div class="banner" id="synthetic-banner">{_e(report.synthetic_label)}</div>')
    body.append(f"<h1>{_e(report.title)}</h1>")
    body.append("<ul>" + "".join(f"<li>{_e(x)}</li>" for x in _intro(report)) + "</ul>")
    legend = _legend(report)
    if legend:
        body.append(f'<p class="note">Codes: {_e("; ".join(legend))}. Click a column header to sort.</p>')
    body.append("<h2>Tables</h2>")
    tables = [t for t in report.tables() if t.key != "pdms_ci"]  # in HTML the intervals sit in the cells
    main, details = tables[:2], tables[2:]
    body += [table_html(t) for t in main]
    if report.stale:
        body.append("<h2>Stale entries</h2>")
        body.append(f'<p class="note">{_e(STALE_NOTE)}.</p><ul id="stale">'
                    + "".join(f"<li><code>{_e(s.name)}</code> (seeds {_e(', '.join(map(str, s.seeds)))}): "
                              f"{_e(s.reason)}</li>" for s in report.stale) + "</ul>")
    if plots:
        body.append('<h2>Plots</h2><div class="plots">')
        body += [f'<img alt="{_e(name)}" src="{data_uri(path)}">' for name, path in plots.items()]
        body.append("</div>")
    body += _gallery_html(report)
    if details:
        body.append("<h2>Subscores per category</h2>")
        body.append("<details><summary>" + _e(", ".join(t.key.split("_")[0].upper()
                                                           for t in details)) + " (click to open)</summary>")
        body += [table_html(t) for t in details]
        body.append("</details>")
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<link rel=\"icon\" href=\"data:,\">\n"
            f"<title>{_e(report.title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
            + "\n".join(body) + f"\n<script>{JS}</script>\n</body>\n</html>\n")


def write_html(report: Report, out: str | Path, plots: dict[str, Path] | None = None) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report_html(report, plots), encoding="utf-8")
    return out
