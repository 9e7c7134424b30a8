"""Silhouette IoU of fitted people against the true ones, rendered from chosen cameras.

Every surface (each person's body and garments, true or fitted) is labelled with its person
and *layer group* (``evaluate_scenes.GROUP_OF``; bodies are ``body``) and ray cast exactly
(``smplicit.render.render_index``), so people and bodies hide what they hide. For a person P
and group g, the true pixels are those whose nearest true surface is P's garment of group g,
the fitted pixels likewise in the fitted scene. A (P, g) is scored when either side has at
least ``min_pixels`` pixels; a garment missing from the fit then scores 0 wherever it is seen,
and one fitted where the truth has nothing scores 0 too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smplicit.evaluation.scenes import (
    GROUP_OF,
    GROUPS,
    ItemEvaluation,
    ItemTruth,
    place_fitted,
    transform_layers,
    translation_onto,
)
from smplicit.geometry.camera import Camera

__all__ = [
    "BODY",
    "MIN_PIXELS",
    "OWNERS",
    "GroupIoU",
    "fit_scene",
    "group_ious",
    "heldout_camera",
    "label_view",
    "people_centroid",
    "score_views",
    "truth_scene",
    "truth_views",
    "view_means",
]

BODY = "body"
MIN_PIXELS = 20
"""Fewest visible pixels, on either side, for a (person, group) to be scored: fewer are a
sliver at an occluder's edge, not a garment one could see."""
OWNERS = (BODY, *GROUPS)
"""What a code map's ``code % 8`` indexes: the body, then the layer groups."""


@dataclass(frozen=True)
class GroupIoU:
    person: int
    group: str
    iou: float
    true_pixels: int
    fit_pixels: int


LabelledMeshes = tuple[list, list[tuple[int, str]]]
"""(RenderMesh list, (person id, owner) per mesh), owner one of ``BODY`` or ``GROUPS``."""


def people_centroid(truth: ItemTruth) -> np.ndarray:
    """(3,) world: the mean of the people's body-vertex centroids."""
    return np.mean([p.body_vertices.mean(0) for p in truth.people.values()], axis=0)


def heldout_camera(camera: Camera, centre: np.ndarray, angle_deg: float) -> Camera:
    """The image camera turned by ``angle_deg`` about the vertical through ``centre``."""
    return camera.rotated_about_vertical(centre, angle_deg)


def truth_scene(truth: ItemTruth) -> LabelledMeshes:
    from smplicit.render import RenderMesh

    meshes, owners = [], []
    for pid, person in sorted(truth.people.items()):
        meshes.append(RenderMesh(f"p{pid}/body", person.body_vertices, truth.body_faces))
        owners.append((pid, BODY))
        for g in person.garments:
            meshes.append(RenderMesh(f"p{pid}/{g.slot}", g.vertices, g.faces))
            owners.append((pid, g.group))
    return meshes, owners


def fit_scene(people: dict[int, dict]) -> LabelledMeshes:
    """people: person id -> layers {layer: (vertices (V, 3), faces (F, 3))}, world frame."""
    from smplicit.render import RenderMesh

    meshes, owners = [], []
    for pid, layers in sorted(people.items()):
        for layer, (v, f) in layers.items():
            if len(v) < 3 or not len(f):
                continue
            meshes.append(RenderMesh(f"p{pid}/{layer}", v, f))
            owners.append((pid, BODY if layer == BODY else GROUP_OF[layer]))
    return meshes, owners


def label_view(scene: LabelledMeshes, camera: Camera) -> np.ndarray:
    """(H, W) int64 codes of each pixel's nearest surface: ``person * 8 + owner index``
    (``OWNERS``), -1 for background."""
    meshes, owners = scene
    if not meshes:
        return np.full((camera.height, camera.width), -1, np.int64)
    from smplicit.render import render_index

    codes = np.array([pid * 8 + OWNERS.index(o) for pid, o in owners] + [-1], np.int64)
    return codes[render_index(meshes, camera).mesh_index]


def group_ious(true_codes: np.ndarray, fit_codes: np.ndarray,
               min_pixels: int = MIN_PIXELS) -> list[GroupIoU]:
    """IoU of every (person, group) seen by either (H, W) code map (see the module doc)."""
    if true_codes.shape != fit_codes.shape:
        raise ValueError(f"code maps differ in size: {true_codes.shape} and {fit_codes.shape}")
    out = []
    garments = lambda c: np.unique(c[(c >= 0) & (c % 8 != 0)])
    for code in np.union1d(garments(true_codes), garments(fit_codes)):
        t, f = true_codes == code, fit_codes == code
        nt, nf = int(t.sum()), int(f.sum())
        if max(nt, nf) < min_pixels:
            continue
        out.append(GroupIoU(int(code) // 8, OWNERS[int(code) % 8],
                            float((t & f).sum() / (t | f).sum()), nt, nf))
    return out


def score_views(ev: ItemEvaluation, angles: tuple[float, ...], min_pixels: int = MIN_PIXELS,
                codes: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
                ) -> dict[str, list[GroupIoU]]:
    """The view IoUs of one image: ``input_truth`` (the fit as the run posed it, with the
    run's camera, against the truth with the true camera), then per held-out angle A
    ``heldout_A`` (each person after its alignment, ``ev.transforms``) and
    ``heldout_A_translated`` (then moved onto its true body by the mean vertex offset).
    ``codes``, when given, receives each view's (true, fitted) code maps (H, W)."""
    truth = ev.truth
    true_scene = truth_scene(truth)
    out = {}
    codes = {} if codes is None else codes

    def score(key: str, true_codes: np.ndarray, fit_codes: np.ndarray) -> None:
        codes[key] = (true_codes, fit_codes)
        out[key] = group_ious(true_codes, fit_codes, min_pixels)

    if ev.camera is not None:
        score("input_truth", label_view(true_scene, truth.camera),
              label_view(fit_scene(ev.fitted), ev.camera))
    aligned = {pid: ev.aligned(pid) for pid in ev.transforms}
    translated = {pid: transform_layers(layers, translation_onto(
        layers[BODY][0], truth.people[pid].body_vertices)) for pid, layers in aligned.items()}
    centre = people_centroid(truth)
    for angle in angles:
        camera = heldout_camera(truth.camera, centre, angle)
        true_codes = label_view(true_scene, camera)
        key = f"heldout_{angle:g}"
        score(key, true_codes, label_view(fit_scene(aligned), camera))
        score(key + "_translated", true_codes, label_view(fit_scene(translated), camera))
    return out


def truth_views(truth: ItemTruth, fitted: dict, camera: Camera | None,
                angles: tuple[float, ...], min_pixels: int = MIN_PIXELS,
                ) -> tuple[dict[str, list[GroupIoU]], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """One run's people (``fitted``: layered meshes as the run posed them with ``camera``)
    against the truth, seen as the benchmark sees them without alignment (``score_views``):
    per view its IoUs, and per view the (true, fitted) code maps."""
    codes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    return score_views(place_fitted(truth, fitted, camera), angles, min_pixels, codes), codes


def view_means(views: dict[str, list[GroupIoU]]) -> dict[str, dict]:
    """Per view: the mean IoU over its scored (person, group) pairs and each group's mean."""
    out = {}
    for key, rows in views.items():
        groups = {g: float(np.mean([r.iou for r in rows if r.group == g]))
                  for g in dict.fromkeys(r.group for r in rows)}
        out[key] = {"mean_iou": float(np.mean([r.iou for r in rows])) if rows else None,
                    "scored": len(rows), "groups": groups}
    return out
