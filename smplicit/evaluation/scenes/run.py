"""The figures of one pipeline run on a folder of synthetic scenes."""

from __future__ import annotations

import json
from pathlib import Path

from smplicit.evaluation.scenes.bodies import body_errors
from smplicit.evaluation.scenes.groups import MISSING_PENALTY_MM
from smplicit.evaluation.scenes.matching import evaluate_item
from smplicit.evaluation.scenes.summary import summarise_garments

__all__ = ["evaluate_run", "items_of"]


def items_of(data: Path) -> list[str]:
    """The images of a native folder that have ground truth."""
    return sorted(p.parent.name for p in (data / "gt").glob("*/index.json"))


def evaluate_run(data: Path, run: Path, samples: int = 20000, alignment: str = "none",
                 missing_mm: float = MISSING_PENALTY_MM) -> dict:
    """Figures of one run (see the module doc)."""
    from smplicit.body import build_body_model

    body = build_body_model()
    summary_path = run / "summary.json"
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{summary_path}: cannot read the run's summary ({exc})") from exc
    evaluations = [evaluate_item(data, run, item, body, alignment, samples)
                   for item in items_of(data)]
    return {"mean_iou": summary.get("mean_iou"),
            "mean_iou_per_class": summary.get("mean_iou_per_class"),
            "num_garments_scored_iou": summary.get("num_garments"),
            "alignment_mode": alignment,
            **summarise_garments(evaluations, missing_mm),
            "body_2d_error_px": body_errors(data, run, body)}
