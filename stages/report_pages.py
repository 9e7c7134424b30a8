"""The run report as HTML: a front page ``OUT/report.html`` and pages ``OUT/report/page-NNNN.html``.

The front page holds what a run of any size fits on one screen: the totals, the mean IoU per
garment class, the pages (with the first and last image of each), and the flagged garments,
failures, images not checked for another reason, skipped inputs and people not fitted, each
list cut at ``LIST_CAP`` rows (the full lists are in ``summary.json`` and ``results.csv``). The pages hold ``page_size`` images each,
one card per image: its mean IoU, an IoU cell per person and garment class, and its
``render_check`` thumbnail linked to the full-size overlay and side view (an output without a
thumbnail, from before the stage wrote one, shows the overlay, shrunk by CSS).

Every page is self-contained (inline CSS, no scripts) and refers to images and other pages by
relative path, so ``OUT`` can be moved or served as it is. Nothing here opens an image: a
10 000-image run costs the same per image as a 10-image one.
"""

from __future__ import annotations

import html
import re
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

from pipeline.artifacts import atomic_write_bytes
from smplicit.core.clusters import GARMENT_CLASSES

if TYPE_CHECKING:  # stages.report imports this module
    from stages.report import ItemReport

__all__ = ["LIST_CAP", "PAGES_DIR", "page_name", "remove_stale_pages", "render_front_page",
           "render_page", "write_pages"]

PAGES_DIR = "report"
"""Folder of the pages, under OUT."""
LIST_CAP = 200
"""Rows each list of the front page shows at most: a run with 10 000 failures still opens."""
_PAGE_RE = re.compile(r"page-(\d+)\.html")

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:center}
th{background:#eee} td.name{text-align:left} td.na{color:#aaa}
td.flag{background:#f8c9c4;font-weight:bold} td.ok{background:#d7f0d2}
pre{white-space:pre-wrap;margin:0;text-align:left;max-width:70em}
.totals td{text-align:left} .warn{color:#a00} .note{color:#555;font-style:italic}
nav{margin:.5em 0 1em} nav a,nav span{margin-right:1.2em}
.card{border:1px solid #ccc;border-radius:4px;padding:.5em 1em;margin:0 0 1em;
display:flex;gap:1.5em;align-items:flex-start}
.card h3{margin:.2em 0 .4em} .card table{margin:.3em 0}
.card img{border:1px solid #999;display:block}
.card img.full{max-width:256px;height:auto}
"""


def page_name(number: int) -> str:
    """File name of page ``number`` (1-based), e.g. ``page-0001.html``."""
    return f"page-{number:04d}.html"


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _iou(value: float | None) -> str:
    return "–" if value is None else f"{value:.3f}"


def _dash(value: Any) -> str:
    return "–" if value is None else _e(value)


def _cell(entry: dict[str, Any] | None) -> str:
    if entry is None:
        return '<td class="na">–</td>'
    if entry.get("flagged"):
        return (f'<td class="flag" title="{_e(entry.get("reason") or "below threshold")}">'
                f'{_iou(entry.get("iou"))}</td>')
    return f'<td class="ok">{_iou(entry.get("iou"))}</td>'


def _head(title: str) -> list[str]:
    return ['<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">',
            f"<title>{_e(title)}</title>", f"<style>{_CSS}</style></head><body>",
            f"<h1>{_e(title)}</h1>"]


def _item_link(item: str, page_of: dict[str, int], prefix: str) -> str:
    """The item's name, linked to its card (``prefix``: the pages' folder as seen from here)."""
    page = page_of.get(item)
    if page is None:
        return _e(item)
    return (f'<a href="{_e(prefix + page_name(page))}#item-{_e(quote(item))}">'
            f"{_e(item)}</a>")


# -- the pages ---------------------------------------------------------------------------------
def _nav(number: int, count: int) -> str:
    prev = (f'<a href="{page_name(number - 1)}" rel="prev">← previous</a>' if number > 1
            else "<span>← previous</span>")
    nxt = (f'<a href="{page_name(number + 1)}" rel="next">next →</a>' if number < count
           else "<span>next →</span>")
    return (f'<nav>{prev}<a href="../report.html">front page</a>{nxt}'
            f"<span>page {number} of {count}</span></nav>")


def _figure(rep: ItemReport) -> list[str]:
    """The thumbnail (else the overlay, shrunk) linked to the full-size pictures."""
    up = {name: _e("../" + quote(path)) for name, path in rep.images.items()}
    links = [f'<a href="{up[n]}">{label}</a>' for n, label in (("overlay", "overlay"),
                                                                ("side_view", "side view"))
             if n in up]
    if "thumbnail" in up:
        img = f'<img src="{up["thumbnail"]}" alt="{_e(rep.item)} overlay" loading="lazy">'
    elif "overlay" in up:
        img = f'<img class="full" src="{up["overlay"]}" alt="{_e(rep.item)} overlay" ' \
              'loading="lazy">'
    else:
        return ['<div class="note">no picture</div>']
    target = up.get("overlay", up.get("thumbnail"))
    return [f'<div><a href="{target}">{img}</a>', " · ".join(links), "</div>"]


def _card(rep: ItemReport) -> list[str]:
    check = rep.check or {}
    out = [f'<section class="card" id="item-{_e(quote(rep.item))}">', *_figure(rep), "<div>",
           f"<h3>{_e(rep.item)}</h3>", f"<div>mean IoU {_iou(check.get('mean_iou'))}</div>"]
    for failure in rep.failures:
        out.append(f'<p class="warn">{_e(failure.stage)} {_e(failure.status)}</p>'
                   f"<pre>{_e(failure.message)}</pre>")
    if rep.problem:
        out.append(f'<p class="warn">{_e(rep.problem)}</p>')
    error = (check.get("side_view") or {}).get("error")
    if error:
        out.append(f'<p class="warn">side view not rendered: {_e(error)}</p>')
    people = check.get("people", [])
    if people:
        out.append("<table><tr><th>person</th>"
                   + "".join(f"<th>{_e(g)}</th>" for g in GARMENT_CLASSES)
                   + "<th>mean</th></tr>")
        out += [f"<tr><td>{_e(p['id'])}</td>"
                + "".join(_cell(p.get("garments", {}).get(g)) for g in GARMENT_CLASSES)
                + f"<td>{_iou(p.get('mean_iou'))}</td></tr>" for p in people]
        out.append("</table>")
    elif rep.check is not None:
        out.append('<p class="note">no people</p>')
    if rep.people_left_out:
        out.append(f"<div>not fitted: {len(rep.people_left_out)}</div><ul>")
        out += [f"<li>person {_dash(p['person'])}, detection {_dash(p['detection_index'])}: "
                f"{_e(p['reason'])}</li>" for p in rep.people_left_out]
        out.append("</ul>")
    out.append("</div></section>")
    return out


def render_page(reports: list[ItemReport], number: int, count: int, first: int) -> str:
    """Page ``number`` of ``count``: one card per report; ``first`` is the 1-based position
    of its first image in the run."""
    last = first + len(reports) - 1
    parts = _head(f"Render check report, page {number} of {count}")
    parts += [_nav(number, count), f"<p>images {first}–{last}</p>"]
    for rep in reports:
        parts += _card(rep)
    parts += [_nav(number, count), "</body></html>\n"]
    return "\n".join(parts)


def remove_stale_pages(pages_dir: Path, count: int) -> list[Path]:
    """Delete ``page-NNNN.html`` files numbered above ``count`` (left by an earlier, larger run
    into the same OUT); returns them."""
    stale = []
    if pages_dir.is_dir():
        for path in pages_dir.iterdir():
            match = _PAGE_RE.fullmatch(path.name)
            if match and int(match.group(1)) > count:
                path.unlink(missing_ok=True)
                stale.append(path)
    return stale


def write_pages(out_dir: Path, reports: list[ItemReport], page_size: int) -> list[str]:
    """Write the pages of ``reports`` (atomically) and remove stale ones; returns the pages'
    paths relative to ``out_dir``, in order."""
    pages_dir = out_dir / PAGES_DIR
    count = -(-len(reports) // page_size)
    names = []
    for k in range(count):
        chunk = reports[k * page_size:(k + 1) * page_size]
        text = render_page(chunk, k + 1, count, k * page_size + 1)
        atomic_write_bytes(pages_dir / page_name(k + 1), text.encode("utf-8"))
        names.append(f"{PAGES_DIR}/{page_name(k + 1)}")
    remove_stale_pages(pages_dir, count)
    return names


# -- the front page ----------------------------------------------------------------------------
def _capped(title: str, rows: list[Any], head: Iterable[str], row_html,
            where: str) -> list[str]:
    """A titled table of at most ``LIST_CAP`` of ``rows`` (``row_html(row)``: its ``<tr>``),
    with a note on where the rest is."""
    out = [f"<h2>{_e(title)} ({len(rows)})</h2>"]
    if not rows:
        return out + ["<p>none</p>"]
    if len(rows) > LIST_CAP:
        out.append(f'<p class="note">the first {LIST_CAP} of {len(rows)}; all of them are in '
                   f"{where}</p>")
    out.append("<table><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>")
    out += [row_html(row) for row in rows[:LIST_CAP]]
    out.append("</table>")
    return out


def _class_table(reports: list[ItemReport], data: dict[str, Any]) -> list[str]:
    scored = dict.fromkeys(GARMENT_CLASSES, 0)
    flagged = dict.fromkeys(GARMENT_CLASSES, 0)
    for rep in reports:  # one pass over every garment
        for person in (rep.check or {}).get("people", []):
            for garment, entry in person.get("garments", {}).items():
                scored[garment] = scored.get(garment, 0) + 1
                flagged[garment] = flagged.get(garment, 0) + bool(entry.get("flagged"))
    per_class = data["mean_iou_per_class"]
    head = "".join(f"<th>{_e(g)}</th>" for g in GARMENT_CLASSES)
    return ["<table><tr><th></th>", head, "<th>all</th></tr>",
            "<tr><th>mean IoU</th>" + "".join(f"<td>{_iou(per_class.get(g))}</td>"
                                             for g in GARMENT_CLASSES)
            + f"<td>{_iou(data['mean_iou'])}</td></tr>",
            "<tr><th>scored</th>" + "".join(f"<td>{scored[g]}</td>" for g in GARMENT_CLASSES)
            + f"<td>{data['num_garments']}</td></tr>",
            "<tr><th>flagged</th>" + "".join(f"<td>{flagged[g]}</td>" for g in GARMENT_CLASSES)
            + f"<td>{data['num_flagged']}</td></tr></table>"]


def _page_list(reports: list[ItemReport], pages: list[str], page_size: int) -> list[str]:
    out = [f"<h2>Images ({len(reports)}, {page_size} a page)</h2>"]
    if not pages:
        return out + ["<p>none</p>"]
    out.append("<table><tr><th>page</th><th>images</th><th>first</th><th>last</th></tr>")
    for k, page in enumerate(pages):
        chunk = reports[k * page_size:(k + 1) * page_size]
        out.append(f'<tr><td><a href="{_e(page)}">{k + 1}</a></td>'
                   f"<td>{k * page_size + 1}–{k * page_size + len(chunk)}</td>"
                   f'<td class="name">{_e(chunk[0].item)}</td>'
                   f'<td class="name">{_e(chunk[-1].item)}</td></tr>')
    out.append("</table>")
    return out


def render_front_page(reports: list[ItemReport], data: dict[str, Any], pages: list[str],
                      page_size: int, results_name: str,
                      result_counts: dict[str, int]) -> str:
    """``OUT/report.html``. data: the ``summary_dict`` (with ``pages``); pages: the pages'
    paths relative to OUT; result_counts: rows of ``results_name`` per status."""
    page_of = {rep.item: k // page_size + 1 for k, rep in enumerate(reports)}
    prefix = f"{PAGES_DIR}/"
    run_s = data["timings"]["run_seconds"]
    counts = data["status_counts"]
    where = f"summary.json and {results_name}"
    totals = [("images", data["num_images"]), ("checked", data["num_images_checked"]),
              ("with failures", len({f["item"] for f in data["failed"]})),
              ("skipped inputs", len(data["skipped_inputs"])),
              ("people not fitted", len(data["people_left_out"])),
              ("garments scored", data["num_garments"]),
              ("flagged garments", data["num_flagged"]),
              ("mean IoU", _iou(data["mean_iou"])),
              ("run time", "–" if run_s is None else f"{run_s:.1f} s"),
              ("stage statuses", "–" if counts is None else
               ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))),
              (f"{results_name} rows", ", ".join(f"{k}: {v}" for k, v in result_counts.items())
               or "none")]
    parts = _head("Render check report")
    parts.append('<table class="totals">')
    parts += [f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in totals]
    parts.append(f'</table><p>Every image, person and garment, one row each: '
                 f'<a href="{_e(results_name)}">{_e(results_name)}</a>; '
                 'the run in numbers: <a href="summary.json">summary.json</a>.</p>')
    parts.append("<h2>IoU per garment class</h2>")
    if data["num_garments"]:
        parts += _class_table(reports, data)
    else:
        parts.append("<p>no garment was scored</p>")
    parts += _page_list(reports, pages, page_size)
    parts += _capped(
        "Flagged garments", data["flagged"], ("image", "person", "garment", "IoU", "why"),
        lambda f: (f'<tr><td class="name">{_item_link(f["item"], page_of, prefix)}</td>'
                   f'<td>{_e(f["person"])}</td><td>{_e(f["garment"])}</td>'
                   f'<td class="flag">{_iou(f["iou"])}</td><td>{_dash(f["reason"])}</td></tr>'),
        where)
    parts += _capped(
        "Failures", data["failed"], ("image", "stage", "status", "message"),
        lambda f: (f'<tr><td class="name">{_item_link(f["item"], page_of, prefix)}</td>'
                   f'<td>{_e(f["stage"])}</td><td>{_e(f["status"])}</td>'
                   f'<td><pre>{_e(f["error"])}</pre></td></tr>'), where)
    unchecked = [rep for rep in reports if rep.check is None and not rep.failures]
    parts += _capped(
        "Not checked, no failure", unchecked, ("image", "why"),
        lambda rep: (f'<tr><td class="name">{_item_link(rep.item, page_of, prefix)}</td>'
                     f"<td>{_dash(rep.problem)}</td></tr>"), results_name)
    parts += _capped(
        "Skipped inputs", data["skipped_inputs"], ("image", "reason"),
        lambda s: (f'<tr><td class="name">{_e(s["image"])}</td>'
                   f'<td><pre>{_e(s["reason"])}</pre></td></tr>'), where)
    parts += _capped(
        "People not fitted", data["people_left_out"],
        ("image", "person", "detection", "reason"),
        lambda p: (f'<tr><td class="name">{_item_link(p["item"], page_of, prefix)}</td>'
                   f'<td>{_dash(p["person"])}</td><td>{_dash(p["detection_index"])}</td>'
                   f'<td><pre>{_e(p["reason"])}</pre></td></tr>'), where)
    parts.append("</body></html>\n")
    return "\n".join(parts)
