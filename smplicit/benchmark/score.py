"""Score one condition's run: the figures of a results.json column.

Means over garments count every true (image, person, garment) once. A missing garment (true,
not fitted) enters: the IoU means as 0 wherever its group is seen (``views``); the 3D mean
``chamfer_mm`` at ``missing_mm`` (``chamfer_mm_matched`` leaves it out); ``coverage`` as not
covered. The render_check IoU (``iou_parse``) is the pipeline's own: against the parse it
was given, the missing garments at 0 where the parse has them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smplicit.benchmark.views import MIN_PIXELS, GroupIoU, score_views
from smplicit.evaluation.scenes import (
    GROUPS,
    MISSING_PENALTY_MM,
    body_errors,
    evaluate_item,
    items_of,
    summarise_garments,
)

__all__ = ["ConditionScore", "Scoring", "meshing_failures", "score_condition"]


@dataclass
class ConditionScore:
    """The figures of one condition."""

    metrics: dict[str, float | None] = field(default_factory=dict)
    """Flat name -> value; a group's figure is ``NAME/GROUP``."""
    missing: list[dict] = field(default_factory=list)
    extra: list[dict] = field(default_factory=list)
    garments: list[dict] = field(default_factory=list)
    """Per matched garment: image, person, true slot, group, fitted layer, distances."""
    views: dict[str, list[dict]] = field(default_factory=dict)
    """view -> per (image, person, group) IoU and pixel counts."""
    alignment: dict[str, dict] = field(default_factory=dict)
    unmeshed: list[dict] = field(default_factory=list)
    """Fitted garments (garment_fits) that have no mesh."""


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def meshing_failures(run: Path, item: str) -> list[dict]:
    """The garments ``fit_garments`` fitted that ``mesh_layers`` gave no mesh."""
    from smplicit.evaluation.scenes import load_fitted

    path = run / item / "fit_garments" / "garment_fits.json"
    if not path.is_file():
        return []
    fitted = load_fitted(run, item)
    out = []
    for person in json.loads(path.read_text()).get("people", []):
        for g in person.get("garments", []):
            mesh = fitted.get(int(person["id"]), {}).get(g["class"])
            if mesh is None or not len(mesh[1]):
                out.append({"item": item, "person": int(person["id"]), "garment": g["class"]})
    return out


def _view_metrics(name: str, rows: list[tuple[str, GroupIoU]], metrics: dict) -> None:
    metrics[name] = _mean(r.iou for _, r in rows)
    for g in GROUPS:
        metrics[f"{name}/{g}"] = _mean(r.iou for _, r in rows if r.group == g)


def _write_views_picture(path: Path, codes: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """The input view and the held-out views as the alignment scores them (not translated)."""
    from smplicit.benchmark.pictures import scored_views_picture
    from smplicit.formats.fileio import write_artifact

    path.parent.mkdir(parents=True, exist_ok=True)
    write_artifact(path, "png", scored_views_picture(codes))


@dataclass(frozen=True)
class Scoring:
    """How a condition is scored: the fit's alignment to the truth (``none``, ``similarity``,
    ...), the held-out view angles, surface samples per garment, what a missing garment
    counts in the 3D mean, and the fewest pixels a view scores."""

    alignment: str
    angles: tuple[float, ...]
    samples: int
    missing_mm: float = MISSING_PENALTY_MM
    min_pixels: int = MIN_PIXELS


def score_condition(truth: Path, run: Path, body, scoring: Scoring,
                    pictures: Path | None = None) -> ConditionScore:
    """Every figure of one condition but its timings (``truth``: native folder with gt/).
    ``pictures``: a folder for each image's ``<item>_views.png``, the truth beside the fit in
    the input view and the held-out ones (``smplicit.benchmark.pictures``)."""
    alignment, angles, samples = scoring.alignment, scoring.angles, scoring.samples
    missing_mm, min_pixels = scoring.missing_mm, scoring.min_pixels
    out = ConditionScore()
    evaluations, view_rows = [], {}
    for item in items_of(truth):
        ev = evaluate_item(truth, run, item, body, alignment, samples)
        evaluations.append(ev)
        codes = {}
        for view, rows in score_views(ev, angles, min_pixels, codes).items():
            view_rows.setdefault(view, []).extend((item, r) for r in rows)
        if pictures is not None:
            _write_views_picture(pictures / f"{item}_views.png", codes)
        out.unmeshed += meshing_failures(run, item)
    garments = summarise_garments(evaluations, missing_mm)
    m = out.metrics
    summary_path = run / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    m["iou_parse"] = summary.get("mean_iou")
    for c, v in (summary.get("mean_iou_per_class") or {}).items():
        m[f"iou_parse/{c}"] = v
    for view, rows in view_rows.items():
        _view_metrics(f"iou_{view}", rows, m)
    m["chamfer_mm"] = garments["mean_chamfer_mm_with_missing"]
    m["chamfer_mm_matched"] = garments["mean_chamfer_mm"]
    m["coverage"] = garments["coverage"]
    for g in GROUPS:
        m[f"chamfer_mm/{g}"] = garments["mean_chamfer_mm_with_missing_per_group"].get(g)
        m[f"chamfer_mm_matched/{g}"] = garments["mean_chamfer_mm_per_group"].get(g)
        m[f"coverage/{g}"] = garments["coverage_per_group"].get(g)
    m["body_vertex_mm"] = garments["body_vertex_mm"]
    bodies = body_errors(truth, run, body)
    m["body_px_estimate"] = bodies["estimate"]["all"]
    m["body_px_refined"] = bodies["refined"]["all"]
    sizes = list(garments["alignment"].values())
    if alignment != "none":
        for key in ("scale", "rotation_deg", "translation_mm", "depth_mm", "across_mm"):
            m[f"align_{key}"] = _mean(s[key] for s in sizes)
    m["num_images"] = len(evaluations)
    m["num_people"] = sum(len(e.truth.people) for e in evaluations)
    m["num_true_garments"] = garments["num_true_garments"]
    m["num_missing"] = len(garments["missing"])
    m["num_extra"] = len(garments["extra"])
    m["num_unmeshed"] = len(out.unmeshed)
    out.missing, out.extra, out.garments = garments["missing"], garments["extra"], \
        garments["garments"]
    out.alignment = garments["alignment"] if alignment != "none" else {}
    out.views = {view: [{"item": item, "person": r.person, "group": r.group,
                         "iou": r.iou, "true_pixels": r.true_pixels, "fit_pixels": r.fit_pixels}
                        for item, r in rows] for view, rows in view_rows.items()}
    return out
