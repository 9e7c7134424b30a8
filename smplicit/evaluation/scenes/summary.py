"""The 3D figures of a run's images: matched garments, misses at their penalty, coverage."""

from __future__ import annotations

import numpy as np

from smplicit.evaluation.scenes.groups import GROUPS, MISSING_PENALTY_MM
from smplicit.evaluation.scenes.matching import ItemEvaluation

__all__ = ["summarise_garments"]


def _mean(values) -> float | None:
    values = list(values)
    return float(np.mean(values)) if values else None


def summarise_garments(evaluations: list[ItemEvaluation],
                       missing_mm: float = MISSING_PENALTY_MM) -> dict:
    """The 3D figures over images: matched garments, missing ones at ``missing_mm``."""
    rows = [{"item": e.truth.item, "person": m.person, "garment": m.slot, "group": m.group,
             "layer": m.layer, "chamfer_mm": m.chamfer.bidirectional_mean,
             "fit_to_true_mm": m.chamfer.a_to_b_mean, "true_to_fit_mm": m.chamfer.b_to_a_mean}
            for e in evaluations for m in e.matches]
    missing = [m for e in evaluations for m in e.missing]

    def with_missing(group=None):
        got = [r["chamfer_mm"] for r in rows if group in (None, r["group"])]
        lost = [missing_mm for m in missing if group in (None, m["group"])]
        return _mean(got + lost)

    def coverage(group=None):
        got = sum(group in (None, r["group"]) for r in rows)
        total = got + sum(group in (None, m["group"]) for m in missing)
        return got / total if total else None

    present = [g for g in GROUPS if any(x["group"] == g for x in rows + missing)]
    alignment = {f"{e.truth.item}/{pid}": size for e in evaluations
                 for pid, size in e.alignment.items()}
    return {
        "mean_chamfer_mm": _mean(r["chamfer_mm"] for r in rows),
        "median_chamfer_mm": float(np.median([r["chamfer_mm"] for r in rows])) if rows else None,
        "mean_chamfer_mm_per_class": {c: _mean(r["chamfer_mm"] for r in rows if r["garment"] == c)
                                      for c in sorted({r["garment"] for r in rows})},
        "mean_chamfer_mm_per_group": {g: _mean(r["chamfer_mm"] for r in rows if r["group"] == g)
                                      for g in present},
        "mean_chamfer_mm_with_missing": with_missing(),
        "mean_chamfer_mm_with_missing_per_group": {g: with_missing(g) for g in present},
        "missing_penalty_mm": missing_mm,
        "coverage": coverage(), "coverage_per_group": {g: coverage(g) for g in present},
        "num_true_garments": len(rows) + len(missing),
        "garments": rows, "missing": missing, "extra": [x for e in evaluations for x in e.extra],
        "body_vertex_mm": _mean(v for e in evaluations for v in e.body_mm.values()),
        "alignment": alignment,
    }
