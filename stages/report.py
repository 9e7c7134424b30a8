"""Run-level report: every item's ``render_check`` and failures as HTML pages, a JSON and a CSV.

Not a per-item stage: it runs after the ``Runner`` over the whole ``OUT`` folder, reading

- ``OUT/<item>/render_check/render_check.json`` (and the ``thumbnail`` / ``overlay`` /
  ``side_view`` pictures beside it, linked by relative path, never opened),
- ``OUT/<item>/fit_garments/garment_fits.json``: each garment's losses, iterations and codes,
  and the garments it did not fit,
- ``OUT/<item>/body_registration/estimated_bodies.json``: the people left out (FrankMocap entries with
  no prediction, scores under the threshold, failed registrations) with their reasons, and
  the registration residuals of the people kept,
- ``OUT/<item>/body_refinement/bodies.json``: the people ``person_masks`` left out (repeated
  detections, spectators without labelled pixels, instances another body won),
- ``OUT/<item>/manifest.json`` (``pipeline.cache.Manifest``): failed and skipped stages with
  their errors, and the seconds each stage took when it last ran,
- the ``RunSummary`` of the run, when given: this run's statuses and messages (they take
  precedence over the manifests) and its total time,

and writes, atomically, ``OUT/report.html`` (the front page) with ``OUT/report/page-NNNN.html``
(one card per image, ``page_size`` a page; see ``stages.report_pages``), ``OUT/summary.json``
(format ``smplicit-run-summary/1``) and ``OUT/results.csv`` (a row per image, person and
garment; see ``stages.results_table``). Every image costs a few small JSON reads and no
image decoding: the cost is linear in the number of images, about 1.5 ms an image.

Means: a person's and an image's mean IoU are the means over their scored garments (as in
``render_check``); the run's ``mean_iou`` and ``mean_iou_per_class`` are means over all scored
(image, person, garment) triples, so an image with more people weighs more.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import RunSummary, StageStatus
from pipeline.artifacts import atomic_write_bytes, read_artifact
from pipeline.cache import MANIFEST_NAME, Manifest, ManifestError
from pipeline.item_job import artifact_path
from smplicit.core.clusters import GARMENT_CLASSES
from stages.body_refinement import STAGE as REFINED_STAGE
from stages.body_registration import STAGE as BODIES_STAGE
from stages.fit_garments import STAGE as FIT_STAGE
from stages.mesh_layers import STAGE as MESH_STAGE
from stages.render_check import STAGE as CHECK_STAGE
from stages.report_pages import PAGES_DIR, render_front_page, write_pages
from stages.results_table import RESULTS_NAME, write_results_table

__all__ = ["PAGES_DIR", "PAGE_SIZE", "REPORT_NAME", "RESULTS_NAME", "SUMMARY_FORMAT",
           "SUMMARY_NAME", "Failure", "FitRecord", "ItemReport", "collect", "summary_dict",
           "write_report", "write_results_table"]

REPORT_NAME = "report.html"
SUMMARY_NAME = "summary.json"
SUMMARY_FORMAT = "smplicit-run-summary/1"
_PROBLEMS = ("failed", "skipped", "missing")  # stage statuses listed as failures, worst first
PAGE_SIZE = 50  # images a page: 50 thumbnails load at once, 200 pages hold 10 000 images


@dataclass(frozen=True)
class Failure:
    """A stage of an item that did not complete."""

    item: str
    stage: str
    status: str
    """"failed", "skipped" (an upstream stage failed) or "missing" (not selected, not cached)."""
    message: str


@dataclass(frozen=True)
class FitRecord:
    """What ``results.csv`` shows of one ``fit_garments`` fit (a ``GarmentFit``)."""

    loss: float | None
    initial_loss: float | None
    iterations: int | None
    z_cut: str
    """The cut code, space-separated floats to 6 significant digits."""
    z_style: str


@dataclass
class ItemReport:
    """What the report knows about one item."""

    item: str
    check: dict[str, Any] | None = None
    """The item's render_check json, None when there is none (see ``problem``)."""
    problem: str | None = None
    """Why there is no check, when there is none."""
    images: dict[str, str] = field(default_factory=dict)
    """"thumbnail" / "overlay" / "side_view" -> path relative to OUT, for the files that
    exist."""
    mesh: str | None = None
    """Path of the ``mesh_layers`` npz relative to OUT, when it exists."""
    fits: dict[tuple[int, str], FitRecord] = field(default_factory=dict)
    """(person id, garment class) -> its fit, from ``garment_fits.json``."""
    not_fitted: dict[tuple[int, str], str] = field(default_factory=dict)
    """(person id, garment class) -> why ``fit_garments`` did not fit it."""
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


def _code(values: Any) -> str:
    return " ".join(f"{float(v):.6g}" for v in values or [])


def _collect_fits(out_dir: Path, report: ItemReport) -> None:
    fits = _read_json(artifact_path(out_dir / report.item, FIT_STAGE.name, "garment_fits",
                                    "json"))
    for person in (fits or {}).get("people", []):
        pid = person.get("id")
        for fit in person.get("garments", []):
            report.fits[(pid, fit.get("class"))] = FitRecord(
                fit.get("loss"), fit.get("initial_loss"), fit.get("iterations"),
                _code(fit.get("z_cut")), _code(fit.get("z_style")))
        for skipped in person.get("not_fitted", []):
            report.not_fitted[(pid, skipped.get("class"))] = skipped.get("reason") or ""


def _collect_item(out_dir: Path, item: str, results: dict[str, Any]) -> ItemReport:
    report = ItemReport(item)
    _collect_people(out_dir, report)
    _collect_fits(out_dir, report)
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
    for name in ("thumbnail", "overlay", "side_view"):
        if paths[name].is_file():
            report.images[name] = paths[name].relative_to(out_dir).as_posix()
    mesh = artifact_path(out_dir / item, MESH_STAGE.name, "layered_meshes", "npz")
    if mesh.is_file():
        report.mesh = mesh.relative_to(out_dir).as_posix()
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


def write_report(out_dir: Path, summary: RunSummary | None, items: list[str],
                 skipped: list[tuple[str, str]] | None = None,
                 machine: dict[str, Any] | None = None,
                 page_size: int = PAGE_SIZE) -> tuple[Path, Path]:
    """Write, atomically, for ``items``: ``OUT/results.csv``, the pages
    ``OUT/report/page-NNNN.html`` (stale ones of an earlier, larger run removed),
    ``OUT/summary.json``, and last the front page ``OUT/report.html``.

    summary: the run's ``RunSummary``, or None to report from what is on disk only.
    skipped: (image file name, reason) of inputs that discovery left out.
    machine: facts about the machine the run ran on (``precision``: the probe's verdict),
        stored under ``machine`` in summary.json.
    page_size: images a page (>= 1).
    Returns (report.html path, summary.json path); results.csv is ``OUT / RESULTS_NAME``.
    """
    if int(page_size) < 1:
        raise ValueError(f"write_report: page_size must be >= 1 image, got {page_size}")
    page_size = int(page_size)
    out_dir = Path(out_dir)
    skipped = list(skipped or [])
    reports = collect(out_dir, summary, list(items))
    table = write_results_table(out_dir, reports, skipped)
    pages = write_pages(out_dir, reports, page_size)
    data = summary_dict(reports, summary, skipped)
    data.update(pages=pages, page_size=page_size, results_table=RESULTS_NAME,
                result_status_counts=table.status_counts)
    if machine:
        data["machine"] = machine
    html_path, json_path = out_dir / REPORT_NAME, out_dir / SUMMARY_NAME
    text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n"
    atomic_write_bytes(json_path, text.encode("utf-8"))
    front = render_front_page(reports, data, pages, page_size, RESULTS_NAME,
                              table.status_counts)
    atomic_write_bytes(html_path, front.encode("utf-8"))
    return html_path, json_path
