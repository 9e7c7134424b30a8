"""True and fitted garments paired within a person and layer group; one image scored."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smplicit.evaluation.metrics import ChamferResult, chamfer_mm
from smplicit.evaluation.scenes.alignment import (
    Similarity,
    align_person,
    camera_change,
    transform_layers,
)
from smplicit.evaluation.scenes.groups import GROUP_OF, GROUPS
from smplicit.evaluation.scenes.truth import (
    ItemTruth,
    TruePerson,
    load_fitted,
    load_truth,
    run_camera,
)

__all__ = ["GarmentMatch", "ItemEvaluation", "evaluate_item", "match_person", "place_fitted"]


@dataclass
class GarmentMatch:
    """A true garment and the fitted layer it is scored against."""

    person: int
    slot: str
    """The true garment's slot."""
    layer: str
    """The fitted layer (same group)."""
    chamfer: ChamferResult

    @property
    def group(self) -> str:
        return GROUP_OF[self.slot]


def match_person(person: TruePerson, layers: dict, samples: int,
                 seed: int = 0) -> tuple[list[GarmentMatch], list[str], list[str]]:
    """Pair ``person``'s true garments with its fitted layers (same frame), group by group, to
    the smallest total distance. Returns (matches, missing true slots, extra fitted layers)."""
    from scipy.optimize import linear_sum_assignment

    matches, missing, extra = [], [], []
    fitted = {la: m for la, m in layers.items() if la in GROUP_OF and len(m[1])}
    for group in GROUPS:
        trues = [g for g in person.garments if g.group == group]
        fits = [la for la in fitted if GROUP_OF[la] == group]
        table = [[chamfer_mm(fitted[la], (g.vertices, g.faces), n_samples=samples,
                             seed=seed + person.id) for la in fits] for g in trues]
        rows, cols = (linear_sum_assignment([[c.bidirectional_mean for c in r] for r in table])
                      if trues and fits else ([], []))
        for r, c in zip(rows, cols):
            matches.append(GarmentMatch(person.id, trues[r].slot, fits[c], table[r][c]))
        missing += [trues[r].slot for r in range(len(trues)) if r not in set(rows)]
        extra += [fits[c] for c in range(len(fits)) if c not in set(cols)]
    return matches, missing, extra


@dataclass
class ItemEvaluation:
    """One image of a run, scored in 3D."""

    truth: ItemTruth
    fitted: dict
    """The run's layered meshes, as the run wrote them."""
    camera: object
    """The run's camera (None when the run has no bodies for the image)."""
    transforms: dict[int, Similarity] = field(default_factory=dict)
    """person id -> the map applied before scoring (fitted people only): the change from the
    run's camera frame to the true one, then the alignment."""
    alignment: dict[int, dict] = field(default_factory=dict)
    """person id -> the alignment's size (``Similarity.size``, its shift split along and
    across the true camera's axis)."""
    matches: list[GarmentMatch] = field(default_factory=list)
    missing: list[dict] = field(default_factory=list)
    extra: list[dict] = field(default_factory=list)
    body_mm: dict[int, float] = field(default_factory=dict)
    """person id -> mean 3D body vertex error after the map, mm (same vertex layout only)."""

    def aligned(self, person: int) -> dict:
        """The person's fitted layers after its map."""
        return transform_layers(self.fitted[person], self.transforms[person])


def place_fitted(truth: ItemTruth, fitted: dict, camera, alignment: str = "none"
                 ) -> ItemEvaluation:
    """The run's people carried into the true camera's frame and aligned (``alignment``):
    ``transforms`` and ``alignment`` filled for each true person with a fitted body, nothing
    matched yet. ``camera``: the run's (None: its frame is taken as the true one)."""
    out = ItemEvaluation(truth, fitted, camera)
    change = (Similarity.identity() if camera is None
              else camera_change(camera, truth.camera))
    for pid, person in truth.people.items():
        layers = fitted.get(pid)
        if not layers or "body" not in layers:
            continue
        points = np.concatenate([person.body_vertices] + [g.vertices for g in person.garments])
        layers = transform_layers(layers, change)
        sim = align_person(layers, person.body_vertices, points, alignment)
        out.transforms[pid] = change.then(sim)
        out.alignment[pid] = sim.size(layers["body"][0], truth.camera.R_array[2])
    return out


def evaluate_item(data: Path, run: Path, item: str, body, alignment: str = "none",
                  samples: int = 20000) -> ItemEvaluation:
    """Match and score one image's garments (see the module doc)."""
    truth = load_truth(data, item, body)
    out = place_fitted(truth, load_fitted(run, item), run_camera(run, item), alignment)
    for pid, person in truth.people.items():
        if pid not in out.transforms:
            out.missing += [{"item": item, "person": pid, "garment": g.slot, "group": g.group}
                            for g in person.garments]
            continue
        moved = out.aligned(pid)
        if len(moved["body"][0]) == len(person.body_vertices):
            out.body_mm[pid] = float(np.linalg.norm(
                moved["body"][0] - person.body_vertices, axis=1).mean() * 1000.0)
        matches, missing, extra = match_person(person, moved, samples)
        out.matches += matches
        out.missing += [{"item": item, "person": pid, "garment": s, "group": GROUP_OF[s]}
                        for s in missing]
        out.extra += [{"item": item, "person": pid, "layer": la, "group": GROUP_OF[la]}
                      for la in extra]
    for pid in sorted(set(out.fitted) - set(truth.people)):
        out.extra += [{"item": item, "person": pid, "layer": la, "group": GROUP_OF[la]}
                      for la in out.fitted[pid] if la in GROUP_OF]
    return out
