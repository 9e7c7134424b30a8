"""Run-level report: gather every item's ``render_check`` and failures into one page and one JSON.

Not a per-item stage: it runs after the ``Runner`` over the whole ``OUT`` folder, reading

- ``OUT/<item>/render_check/render_check.json`` (and the ``overlay`` / ``side_view`` PNGs
  beside it, shown by relative path),
- ``OUT/<item>/body_registration/estimated_bodies.json``: the people left out (FrankMocap entries with
  no prediction, scores under the threshold, failed registrations) with their reasons, and
  the registration residuals of the people kept,
- ``OUT/<item>/body_refinement/bodies.json``: the people ``person_masks`` left out (repeated
  detections, spectators without labelled pixels, instances another body won),
- ``OUT/<item>/manifest.json`` (``pipeline.cache.Manifest``): failed and skipped stages with
  their errors, and the seconds each stage took when it last ran,
- the ``RunSummary`` of the run, when given: this run's statuses and messages (they take
  precedence over the manifests) and its total time,

and writes, atomically, ``OUT/report.html`` (self-contained: inline CSS, no scripts, images by
relative path) and ``OUT/summary.json`` (format ``smplicit-run-summary/1``).

Means: a person's and an image's mean IoU are the means over their scored garments (as in
``render_check``); the run's ``mean_iou`` and ``mean_iou_per_class`` are means over all scored
(image, person, garment) triples, so an image with more people weighs more.
"""

from __future__ import annotations

import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from pipeline import RunSummary, StageStatus
from pipeline.artifacts import atomic_write_bytes, read_artifact
from pipeline.cache import MANIFEST_NAME, Manifest, ManifestError
from pipeline.item_job import artifact_path
from smplicit.formats.label_maps import GARMENT_CLASSES
from stages.body_refinement import STAGE as REFINED_STAGE
from stages.body_registration import STAGE as BODIES_STAGE
from stages.render_check import STAGE as CHECK_STAGE

__all__ = ["REPORT_NAME", "SUMMARY_FORMAT", "SUMMARY_NAME", "Failure", "ItemReport",
           "collect", "render_html", "summary_dict", "write_report"]

REPORT_NAME = "report.html"
SUMMARY_NAME = "summary.json"
SUMMARY_FORMAT = "smplicit-run-summary/1"
_PROBLEMS = ("failed", "skipped", "missing")  # stage statuses listed as failures, worst first


@dataclass(frozen=True)
class Failure:
    """A stage of an item that did not complete."""

    item: str
    stage: str
    status: str
    """"failed", "skipped" (an upstream stage failed) or "missing" (not selected, not cached)."""
    message: str


@dataclass
class ItemReport:
    """What the report knows about one item."""

    item: str
    check: dict[str, Any] | None = None
    """The item's render_check json, None when there is none (see ``problem``)."""
    problem: str | None = None
    """Why there is no check, when there is none."""
    images: dict[str, str] = field(default_factory=dict)
    """"overlay" / "side_view" -> path relative to OUT, for the files that exist."""
    failures: list[Failure] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    """stage -> seconds it took when it last ran (from the manifest)."""
    people_left_out: list[dict[str, Any]] = field(default_factory=list)
    """{"person" (id or None), "detection_index" (or None), "reason"} of the people of the
    body estimates that were not fitted."""
    registration: dict[str, dict[str, Any]] = field(default_factory=dict)
    """person id -> registration residuals (FrankMocap inputs)."""


def _check_paths(out_dir: Path, item: str) -> dict[str, Path]:
    kinds = CHECK_STAGE.outputs
    return {name: artifact_path(out_dir / item, CHECK_STAGE.name, name, kind)
            for name, kind in kinds.items()}


def _read_json(path: Path) -> dict[str, Any] | None:
    """A json artifact, or None when it is missing or unreadable (the stage's own failure is
    reported from the manifest)."""
    if not path.is_file():
        return None
    try:
        return read_artifact(path, "json")
    except Exception:  # noqa: BLE001 -- reported from the manifest
        return None


def _left_out(entries: list[dict[str, Any]], with_person: bool = True) -> list[dict[str, Any]]:
    return [{"person": e.get("id") if with_person else None,
             "detection_index": e.get("detection_index"), "reason": e.get("reason")}
            for e in entries]


def _collect_people(out_dir: Path, report: ItemReport) -> None:
    item = out_dir / report.item
    bodies = _read_json(artifact_path(item, BODIES_STAGE.name, "estimated_bodies", "json"))
    if bodies is None:
        return
    report.people_left_out += _left_out([*bodies.get("unusable_detections", []),
                                         *bodies.get("merged_detections", [])],
                                        with_person=False)
    report.people_left_out += _left_out(bodies.get("dropped", []))
    for person in bodies.get("people", []):
        if person.get("registration"):
            report.registration[str(person["id"])] = person["registration"]
    refined = _read_json(artifact_path(item, REFINED_STAGE.name, "bodies", "json"))
    if refined is not None:  # person_masks' verdicts: spectators, repeats
        report.people_left_out += _left_out(refined.get("left_out", []))


def _collect_item(out_dir: Path, item: str, results: dict[str, Any]) -> ItemReport:
    report = ItemReport(item)
    _collect_people(out_dir, report)
    failures: dict[str, Failure] = {}
    try:
        manifest = Manifest.load(out_dir / item / MANIFEST_NAME, item)
        for stage, record in manifest.stages.items():
            if record.seconds is not None:
                report.seconds[stage] = float(record.seconds)
            if record.status in _PROBLEMS:
                failures[stage] = Failure(item, stage, record.status, record.error or "")
    except ManifestError as exc:
        failures["manifest"] = Failure(item, "manifest", "failed", str(exc))
    for stage, result in results.items():  # this run's word is the latest
        if result.status in (StageStatus.FAILED, StageStatus.SKIPPED, StageStatus.MISSING):
            failures[stage] = Failure(item, stage, str(result.status), result.message or "")
        else:
            failures.pop(stage, None)
    report.failures = sorted(failures.values(), key=lambda f: _PROBLEMS.index(f.status))
    paths = _check_paths(out_dir, item)
    json_path = paths["render_check"]
    if json_path.is_file():
        try:
            report.check = read_artifact(json_path, "json")
        except Exception as exc:  # noqa: BLE001 -- a bad file is reported, not raised
            report.problem = f"cannot read {json_path.relative_to(out_dir)}: {exc}"
    else:
        report.problem = "no render_check output"
    for name in ("overlay", "side_view"):
        if paths[name].is_file():
            report.images[name] = paths[name].relative_to(out_dir).as_posix()
    return report


def collect(out_dir: Path, summary: RunSummary | None, items: list[str]) -> list[ItemReport]:
    """One ``ItemReport`` per item of ``items`` (then any other item of ``summary``)."""
    out_dir = Path(out_dir)
    by_item = summary.by_item() if summary is not None else {}
    names = list(dict.fromkeys([*items, *by_item]))
    return [_collect_item(out_dir, name, by_item.get(name, {})) for name in names]


def _garment_rows(reports: list[ItemReport]):
    """(item, person id, garment, entry) of every scored garment."""
    for rep in reports:
        for person in (rep.check or {}).get("people", []):
            for garment, entry in person.get("garments", {}).items():
                yield rep.item, person["id"], garment, entry


def _mean(values: list[float]) -> float | None:
    return round(float(np.mean(values)), 6) if values else None


def summary_dict(reports: list[ItemReport], summary: RunSummary | None,
                 skipped: list[tuple[str, str]]) -> dict[str, Any]:
    """The content of ``summary.json``."""
    rows = list(_garment_rows(reports))
    images = {}
    for rep in reports:
        check = rep.check or {}
        images[rep.item] = {
            "checked": rep.check is not None, "problem": rep.problem,
            "mean_iou": check.get("mean_iou"), "num_garments": check.get("num_garments", 0),
            "num_flagged": check.get("num_flagged", 0),
            "side_view_error": (check.get("side_view") or {}).get("error"),
            "people_left_out": rep.people_left_out,
            "registration": rep.registration,
            "people": {str(p["id"]): {
                "mean_iou": p.get("mean_iou"),
                "garments": {g: {k: e.get(k) for k in ("iou", "flagged", "reason")}
                             for g, e in p.get("garments", {}).items()}}
                for p in check.get("people", [])}}
    per_class = {g: _mean([e["iou"] for _, _, c, e in rows if c == g]) for g in GARMENT_CLASSES}
    stage_seconds = {rep.item: rep.seconds for rep in reports if rep.seconds}
    totals: dict[str, float] = {}
    for seconds in stage_seconds.values():
        for stage, s in seconds.items():
            totals[stage] = round(totals.get(stage, 0.0) + s, 6)
    return {
        "format": SUMMARY_FORMAT,
        "items": [rep.item for rep in reports],
        "num_images": len(reports),
        "num_images_checked": sum(rep.check is not None for rep in reports),
        "mean_iou": _mean([e["iou"] for *_, e in rows]),
        "mean_iou_per_class": {g: m for g, m in per_class.items() if m is not None},
        "num_garments": len(rows),
        "num_flagged": sum(bool(e.get("flagged")) for *_, e in rows),
        "flagged": [{"item": item, "person": pid, "garment": g, "iou": e.get("iou"),
                     "reason": e.get("reason")} for item, pid, g, e in rows if e.get("flagged")],
        "images": images,
        "failed": [{"item": f.item, "stage": f.stage, "status": f.status, "error": f.message}
                   for rep in reports for f in rep.failures],
        "skipped_inputs": [{"image": name, "reason": why} for name, why in skipped],
        "people_left_out": [{"item": rep.item, **entry} for rep in reports
                            for entry in rep.people_left_out],
        "status_counts": summary.counts() if summary is not None else None,
        "timings": {"run_seconds": round(summary.seconds, 3) if summary is not None else None,
                    "stage_seconds": stage_seconds, "stage_seconds_total": totals},
    }


# -- HTML --------------------------------------------------------------------------------------
_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:center}
th{background:#eee} td.name{text-align:left} td.na{color:#aaa}
td.flag{background:#f8c9c4;font-weight:bold} td.ok{background:#d7f0d2}
figure{display:inline-block;margin:.3em 1em .3em 0} figure img{max-width:480px;
image-rendering:pixelated;border:1px solid #999}
pre{white-space:pre-wrap;margin:0;text-align:left;max-width:70em}
.totals td{text-align:left} .warn{color:#a00}
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _iou(value: float | None) -> str:
    return "–" if value is None else f"{value:.3f}"


def _cell(entry: dict[str, Any] | None) -> str:
    if entry is None:
        return '<td class="na">–</td>'
    if entry.get("flagged"):
        return (f'<td class="flag" title="{_e(entry.get("reason") or "below threshold")}">'
                f'{_iou(entry.get("iou"))}</td>')
    return f'<td class="ok">{_iou(entry.get("iou"))}</td>'


def _iou_table(reports: list[ItemReport], data: dict[str, Any]) -> list[str]:
    head = "".join(f"<th>{_e(g)}</th>" for g in GARMENT_CLASSES)
    out = ["<table><tr><th>image</th><th>image mean</th><th>person</th>", head,
           "<th>person mean</th></tr>"]
    for rep in reports:
        if rep.check is None:
            continue
        people = rep.check.get("people", [])
        if not people:
            out.append(f'<tr><td class="name">{_e(rep.item)}</td><td>–</td>'
                       f'<td class="na" colspan="{len(GARMENT_CLASSES) + 2}">no people</td></tr>')
            continue
        span = f' rowspan="{len(people)}"'
        for k, person in enumerate(people):
            first = (f'<td class="name"{span}><a href="#item-{_e(rep.item)}">{_e(rep.item)}</a>'
                     f'</td><td{span}>{_iou(rep.check.get("mean_iou"))}</td>') if k == 0 else ""
            cells = "".join(_cell(person["garments"].get(g)) for g in GARMENT_CLASSES)
            out.append(f"<tr>{first}<td>{_e(person['id'])}</td>{cells}"
                       f"<td>{_iou(person.get('mean_iou'))}</td></tr>")
    per_class = data["mean_iou_per_class"]
    out.append('<tr><th colspan="3">mean per class</th>' + "".join(
        f"<th>{_iou(per_class.get(g))}</th>" for g in GARMENT_CLASSES)
        + f"<th>{_iou(data['mean_iou'])}</th></tr></table>")
    return out


def _gallery(reports: list[ItemReport]) -> list[str]:
    out = []
    for rep in reports:
        out.append(f'<section id="item-{_e(rep.item)}"><h3>{_e(rep.item)}</h3>')
        if rep.problem:
            out.append(f'<p class="warn">{_e(rep.problem)}</p>')
        error = ((rep.check or {}).get("side_view") or {}).get("error")
        if error:
            out.append(f'<p class="warn">side view not rendered: {_e(error)}</p>')
        for name, caption in (("overlay", "re-rendered fit over the image"),
                              ("side_view", "side view")):
            if name in rep.images:
                src = quote(rep.images[name])
                out.append(f'<figure><img src="{_e(src)}" alt="{_e(rep.item)} {name}">'
                           f"<figcaption>{caption}</figcaption></figure>")
        out.append("</section>")
    return out


def _failures(reports: list[ItemReport], skipped: list[tuple[str, str]]) -> list[str]:
    failures = [f for rep in reports for f in rep.failures]
    out = [f"<h2>Failures ({len(failures)})</h2>"]
    if failures:
        out.append("<table><tr><th>item</th><th>stage</th><th>status</th><th>message</th></tr>")
        out += [f'<tr><td class="name">{_e(f.item)}</td><td>{_e(f.stage)}</td>'
                f"<td>{_e(f.status)}</td><td><pre>{_e(f.message)}</pre></td></tr>"
                for f in failures]
        out.append("</table>")
    else:
        out.append("<p>none</p>")
    out.append(f"<h2>Skipped inputs ({len(skipped)})</h2>")
    if skipped:
        out.append("<table><tr><th>image</th><th>reason</th></tr>")
        out += [f'<tr><td class="name">{_e(name)}</td><td><pre>{_e(why)}</pre></td></tr>'
                for name, why in skipped]
        out.append("</table>")
    else:
        out.append("<p>none</p>")
    return out


def _people_left_out(data: dict[str, Any]) -> list[str]:
    left = data["people_left_out"]
    out = [f"<h2>People not fitted ({len(left)})</h2>"]
    if not left:
        return out + ["<p>none</p>"]
    out.append("<table><tr><th>image</th><th>person</th><th>detection</th><th>reason</th></tr>")
    out += [f'<tr><td class="name">{_e(p["item"])}</td><td>{_e(p["person"] or "–")}</td>'
            f'<td>{_e("–" if p["detection_index"] is None else p["detection_index"])}</td>'
            f'<td><pre>{_e(p["reason"])}</pre></td></tr>' for p in left]
    out.append("</table>")
    return out


def render_html(reports: list[ItemReport], data: dict[str, Any]) -> str:
    """The self-contained report page (``data``: the ``summary_dict``)."""
    run_s = data["timings"]["run_seconds"]
    counts = data["status_counts"]
    totals = [("images", data["num_images"]), ("checked", data["num_images_checked"]),
              ("with failures", len({f["item"] for f in data["failed"]})),
              ("skipped inputs", len(data["skipped_inputs"])),
              ("people not fitted", len(data["people_left_out"])),
              ("garments scored", data["num_garments"]),
              ("flagged garments", data["num_flagged"]),
              ("mean IoU", _iou(data["mean_iou"])),
              ("run time", "–" if run_s is None else f"{run_s:.1f} s"),
              ("stage statuses", "–" if counts is None else
               ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())))]
    parts = ['<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">',
             "<title>Render check report</title>", f"<style>{_CSS}</style></head><body>",
             "<h1>Render check report</h1>", '<table class="totals">']
    parts += [f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in totals]
    parts.append("</table><h2>IoU per image, person and garment</h2>")
    if data["num_garments"]:
        parts.append("<p>Flagged cells (red) are under the IoU threshold; hover for why.</p>")
        parts += _iou_table(reports, data)
    else:
        parts.append("<p>no garment was scored</p>")
    if data["flagged"]:
        parts.append(f"<h2>Flagged garments ({len(data['flagged'])})</h2><table><tr>"
                     "<th>image</th><th>person</th><th>garment</th><th>IoU</th><th>why</th></tr>")
        parts += [f'<tr><td class="name">{_e(f["item"])}</td><td>{_e(f["person"])}</td>'
                  f'<td>{_e(f["garment"])}</td><td class="flag">{_iou(f["iou"])}</td>'
                  f'<td>{_e(f["reason"])}</td></tr>' for f in data["flagged"]]
        parts.append("</table>")
    parts += _failures(reports, [(s["image"], s["reason"]) for s in data["skipped_inputs"]])
    parts += _people_left_out(data)
    parts.append("<h2>Images</h2>")
    parts += _gallery(reports)
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report(out_dir: Path, summary: RunSummary | None, items: list[str],
                 skipped: list[tuple[str, str]] | None = None,
                 machine: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write ``OUT/report.html`` and ``OUT/summary.json`` (atomically) for ``items``.

    summary: the run's ``RunSummary``, or None to report from what is on disk only.
    skipped: (image file name, reason) of inputs that discovery left out.
    machine: facts about the machine the run ran on (``precision``: the probe's verdict),
        stored under ``machine`` in summary.json.
    Returns (report.html path, summary.json path).
    """
    out_dir = Path(out_dir)
    skipped = list(skipped or [])
    reports = collect(out_dir, summary, list(items))
    data = summary_dict(reports, summary, skipped)
    if machine:
        data["machine"] = machine
    html_path, json_path = out_dir / REPORT_NAME, out_dir / SUMMARY_NAME
    text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n"
    atomic_write_bytes(json_path, text.encode("utf-8"))
    atomic_write_bytes(html_path, render_html(reports, data).encode("utf-8"))
    return html_path, json_path
