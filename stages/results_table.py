"""``OUT/results.csv``: the whole run as one table, a row per (image, person, garment class).

Every image of the run and every input discovery skipped has at least one row, so a run of
any size can be accounted for from this file alone (``status`` per row):

- ``ok`` / ``flagged``: a garment ``render_check`` scored, IoU at / under its threshold;
- ``missed``: a garment of the person's input masks with no pixel in the fit (not fitted,
  or fitted but hidden by other surfaces); ``reason`` says which, with ``fit_garments``' own
  reason when it did not fit it;
- ``no_garments``: a person checked with no garment in the input or the fit (class empty);
- ``no_people``: an image checked with no people (person and class empty);
- ``failed``: a stage of the image failed, was skipped or was missing (one row per such
  stage, ``reason`` "stage status: error"); the image then has no garment rows, since its
  ``render_check`` output, if any, is an earlier run's;
- ``unchecked``: an image with no failure and no ``render_check`` output (never run);
- ``left_out``: a person the pipeline did not fit (body_registration's unusable, merged and
  dropped detections, body_refinement's ``left_out``; class empty);
- ``skipped_input``: an image discovery skipped (``image`` is its file name).

The fit columns (``loss``, ``initial_loss``, ``iterations``, ``z_cut``, ``z_style``) come
from ``fit_garments/garment_fits.json``, matched by person id and class; the codes are
space-separated floats to 6 significant digits. ``fit_seconds`` / ``image_seconds``: the
``fit_garments`` stage's / all stages' seconds for the image from its manifest (when each last
ran). Paths are relative to OUT. Empty cells are unknown or not applicable; text cells are
on one line (whitespace runs collapsed) so that one line is one row.
"""

from __future__ import annotations

import csv
import enum
import io
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.artifacts import atomic_write_bytes
from smplicit.core.clusters import GARMENT_CLASSES
from stages.fit_garments import STAGE as FIT_STAGE

if TYPE_CHECKING:  # stages.report imports this module
    from stages.report import ItemReport

__all__ = ["RESULTS_COLUMNS", "RESULTS_NAME", "ResultRow", "ResultStatus", "ResultsTable",
           "result_rows", "write_results_table"]

RESULTS_NAME = "results.csv"


class ResultStatus(str, enum.Enum):
    """What one row of ``results.csv`` stands for (see the module docstring)."""

    OK = "ok"
    FLAGGED = "flagged"
    MISSED = "missed"
    NO_GARMENTS = "no_garments"
    NO_PEOPLE = "no_people"
    FAILED = "failed"
    UNCHECKED = "unchecked"
    LEFT_OUT = "left_out"
    SKIPPED_INPUT = "skipped_input"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class ResultRow:
    """One row; the fields in column order (``garment_class`` is the column ``class``)."""

    image: str
    person: int | None
    garment_class: str | None
    status: ResultStatus
    iou: float | None = None
    flagged: bool | None = None
    reason: str | None = None
    loss: float | None = None
    initial_loss: float | None = None
    iterations: int | None = None
    z_cut: str | None = None
    z_style: str | None = None
    fit_seconds: float | None = None
    image_seconds: float | None = None
    mesh: str | None = None
    overlay: str | None = None
    detection_index: int | None = None
    """The detection of a ``left_out`` person (an index into the body estimates)."""


_FIELDS = tuple(f.name for f in fields(ResultRow))
RESULTS_COLUMNS = tuple("class" if name == "garment_class" else name for name in _FIELDS)


@dataclass(frozen=True)
class ResultsTable:
    """What ``write_results_table`` wrote."""

    path: Path
    status_counts: dict[str, int]
    """Rows per status, in ``ResultStatus`` order, statuses with no row left out."""


def _one_line(text: Any) -> str | None:
    return None if text is None else " ".join(str(text).split())


def _missed_reason(entry: dict[str, Any], not_fitted: str | None) -> str | None:
    reason = entry.get("reason")
    return f"{reason}: {not_fitted}" if not_fitted else reason


def _garment_rows(rep: ItemReport, base: dict[str, Any]) -> Iterator[ResultRow]:
    people = rep.check.get("people", [])
    if not people:
        yield ResultRow(status=ResultStatus.NO_PEOPLE, person=None, garment_class=None, **base)
        return
    for person in people:
        pid = person["id"]
        scored = person.get("garments", {})
        classes = [g for g in GARMENT_CLASSES if g in scored or (pid, g) in rep.not_fitted]
        classes += sorted(g for g in scored if g not in GARMENT_CLASSES)
        for garment in classes:
            entry = scored.get(garment)
            fit = rep.fits.get((pid, garment))
            fit_cols = {} if fit is None else {
                "loss": fit.loss, "initial_loss": fit.initial_loss,
                "iterations": fit.iterations, "z_cut": fit.z_cut, "z_style": fit.z_style}
            if entry is None:  # fit_garments skipped it and render_check did not score it
                yield ResultRow(person=pid, garment_class=garment, status=ResultStatus.MISSED,
                                reason=rep.not_fitted[(pid, garment)], **fit_cols, **base)
                continue
            if entry.get("input_pixels", 0) > 0 and entry.get("fit_pixels", 0) == 0:
                status = ResultStatus.MISSED
                reason = _missed_reason(entry, rep.not_fitted.get((pid, garment)))
            else:
                status = ResultStatus.FLAGGED if entry.get("flagged") else ResultStatus.OK
                reason = entry.get("reason")
            yield ResultRow(person=pid, garment_class=garment, status=status,
                            iou=entry.get("iou"), flagged=bool(entry.get("flagged")),
                            reason=reason, **fit_cols, **base)
        if not classes:
            yield ResultRow(person=pid, garment_class=None, status=ResultStatus.NO_GARMENTS,
                            **base)


def _item_rows(rep: ItemReport) -> Iterator[ResultRow]:
    fit_s = rep.seconds.get(FIT_STAGE.name)
    base = {"image": rep.item, "fit_seconds": None if fit_s is None else round(fit_s, 3),
            "image_seconds": round(sum(rep.seconds.values()), 3) if rep.seconds else None,
            "mesh": rep.mesh, "overlay": rep.images.get("overlay")}
    if rep.failures:
        for f in rep.failures:
            yield ResultRow(person=None, garment_class=None, status=ResultStatus.FAILED,
                            reason=f"{f.stage} {f.status}: {f.message}", **base)
    elif rep.check is None:
        yield ResultRow(person=None, garment_class=None, status=ResultStatus.UNCHECKED,
                        reason=rep.problem, **base)
    else:
        yield from _garment_rows(rep, base)
    for p in rep.people_left_out:
        yield ResultRow(image=rep.item, person=p["person"], garment_class=None,
                        status=ResultStatus.LEFT_OUT, reason=p["reason"],
                        detection_index=p["detection_index"])


def result_rows(reports: list[ItemReport],
                skipped: list[tuple[str, str]]) -> Iterator[ResultRow]:
    """The rows of ``results.csv``: each report's in order, then the skipped inputs'."""
    for rep in reports:
        yield from _item_rows(rep)
    for name, why in skipped:
        yield ResultRow(image=name, person=None, garment_class=None,
                        status=ResultStatus.SKIPPED_INPUT, reason=why)


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return _one_line(value)
    return value


def write_results_table(out_dir: Path, reports: list[ItemReport],
                        skipped: list[tuple[str, str]] | None = None) -> ResultsTable:
    """Write ``OUT/results.csv`` (atomically): a header, then ``result_rows``."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(RESULTS_COLUMNS)
    counts: Counter[str] = Counter()
    for row in result_rows(reports, list(skipped or [])):
        counts[row.status.value] += 1
        writer.writerow([_cell(getattr(row, name)) for name in _FIELDS])
    path = Path(out_dir) / RESULTS_NAME
    atomic_write_bytes(path, buf.getvalue().encode("utf-8"))
    order = [s.value for s in ResultStatus]
    return ResultsTable(path, {s: counts[s] for s in order if counts[s]})
