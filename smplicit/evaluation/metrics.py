"""Evaluation metrics: silhouette IoU per garment class (and per person), Chamfer distances in
millimetres, and body vertex error.

Distances are ``smplicit.geometry.surfaces.point_to_surface_mm`` (open3d's
``RaycastingScene.compute_distance``): the exact distance from each query point to the
nearest point of the triangles (not to the nearest vertex). Inputs are in
metres; outputs in millimetres. None of these functions is differentiable (they return
numpy); they are for evaluation only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from smplicit.geometry.surfaces import as_mesh, point_to_surface_mm, sample_surface

# A class is one label or a group of labels (e.g. {"upper": (5, 7)}: upper-clothes + coat).
ClassSpec = Mapping[object, int | Sequence[int]] | Sequence[int]


def _class_table(classes: ClassSpec) -> dict[object, np.ndarray]:
    if isinstance(classes, Mapping):
        items = classes.items()
    else:
        items = ((c, c) for c in classes)
    table = {key: np.atleast_1d(np.asarray(labels, dtype=np.int64)) for key, labels in items}
    if not table:
        raise ValueError("classes is empty")
    return table


def _check_label_map(name: str, value: np.ndarray, shape: tuple[int, ...] | None = None):
    value = np.asarray(value)
    if value.ndim != 2 or not np.issubdtype(value.dtype, np.integer):
        raise ValueError(f"{name} must be an (H, W) integer map, got {value.shape} {value.dtype}")
    if shape is not None and value.shape != shape:
        raise ValueError(f"{name} must be {shape} like the other maps, got {value.shape}")
    return value


def _iou(pred: np.ndarray, gt: np.ndarray) -> float:
    union = np.count_nonzero(pred | gt)
    if union == 0:
        return float("nan")
    return np.count_nonzero(pred & gt) / union


def silhouette_iou(
    pred_labels: np.ndarray, gt_labels: np.ndarray, classes: ClassSpec
) -> dict[object, float]:
    """Intersection over union of each class's silhouette.

    Args:
        pred_labels, gt_labels: (H, W) integer label maps (e.g. CIHP labels).
        classes: label ids, or a mapping name -> label id or tuple of ids (a group counts
            as one silhouette).
    Returns:
        class -> IoU in [0, 1]. A class absent from both maps gets NaN (nothing to score;
        average with ``np.nanmean``); present in only one map it gets 0.
    """
    pred_labels = _check_label_map("pred_labels", pred_labels)
    gt_labels = _check_label_map("gt_labels", gt_labels, pred_labels.shape)
    return {
        key: _iou(np.isin(pred_labels, labels), np.isin(gt_labels, labels))
        for key, labels in _class_table(classes).items()
    }


def match_instances(pred_instances: np.ndarray, gt_instances: np.ndarray) -> dict[int, int]:
    """Match predicted to ground-truth people by silhouette IoU (Hungarian, maximising the
    total IoU). Returns gt id -> pred id for matched pairs with IoU > 0; ids are > 0."""
    from scipy.optimize import linear_sum_assignment

    gt_ids = [int(i) for i in np.unique(gt_instances) if i > 0]
    pred_ids = [int(i) for i in np.unique(pred_instances) if i > 0]
    if not gt_ids or not pred_ids:
        return {}
    iou = np.array([
        [np.nan_to_num(_iou(pred_instances == p, gt_instances == g)) for p in pred_ids]
        for g in gt_ids
    ])  # fmt: skip
    rows, cols = linear_sum_assignment(-iou)
    return {gt_ids[r]: pred_ids[c] for r, c in zip(rows, cols) if iou[r, c] > 0}


def per_person_iou(
    pred_labels: np.ndarray,
    gt_labels: np.ndarray,
    pred_instances: np.ndarray,
    gt_instances: np.ndarray,
    classes: ClassSpec,
    match: str = "id",
) -> dict[int, dict[object, float]]:
    """Silhouette IoU of each class for each ground-truth person.

    Args:
        pred_labels, gt_labels: (H, W) integer label maps.
        pred_instances, gt_instances: (H, W) integer instance maps (0 background, 1..N).
        classes: as for :func:`silhouette_iou`.
        match: ``"id"`` (predicted person k is ground-truth person k) or ``"iou"``
            (:func:`match_instances`).
    Returns:
        gt person id -> (class -> IoU). A ground-truth person without a predicted match is
        scored against an empty prediction (0 for its classes, NaN for absent ones);
        predicted people without a ground-truth match are not scored here.
    """
    pred_labels = _check_label_map("pred_labels", pred_labels)
    shape = pred_labels.shape
    gt_labels = _check_label_map("gt_labels", gt_labels, shape)
    pred_instances = _check_label_map("pred_instances", pred_instances, shape)
    gt_instances = _check_label_map("gt_instances", gt_instances, shape)
    if match not in ("id", "iou"):
        raise ValueError(f"match must be 'id' or 'iou', got {match!r}")
    gt_ids = [int(i) for i in np.unique(gt_instances) if i > 0]
    pairs = (
        match_instances(pred_instances, gt_instances) if match == "iou" else {g: g for g in gt_ids}
    )
    table = _class_table(classes)
    result = {}
    for g in gt_ids:
        gt_person = gt_instances == g
        pred_person = pred_instances == pairs[g] if g in pairs else np.zeros(shape, dtype=bool)
        result[g] = {
            key: _iou(np.isin(pred_labels, labels) & pred_person,
                      np.isin(gt_labels, labels) & gt_person)
            for key, labels in table.items()
        }  # fmt: skip
    return result


# -- surfaces -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChamferResult:
    """Mean surface distances in millimetres: from samples of A to the surface of B, the
    reverse, and their average (``0.5 * (a_to_b_mean + b_to_a_mean)``)."""

    a_to_b_mean: float
    b_to_a_mean: float
    bidirectional_mean: float


def chamfer_mm(mesh_a, mesh_b, n_samples: int = 100_000, seed: int = 0) -> ChamferResult:
    """Chamfer distance between two surfaces, point-to-triangle in both directions.

    Args:
        mesh_a, mesh_b: ``(vertices (V, 3), faces (F, 3))`` in metres, same frame, or any
            object with ``.vertices`` and ``.faces`` (a ``Garment``, a ``trimesh.Trimesh``).
        n_samples: points sampled uniformly by area on each surface.
        seed: sampling seed (the result is deterministic given it).
    """
    va, fa = as_mesh(mesh_a)
    vb, fb = as_mesh(mesh_b)
    rng = np.random.default_rng(seed)
    a_to_b = point_to_surface_mm(sample_surface(va, fa, n_samples, rng), vb, fb).mean()
    b_to_a = point_to_surface_mm(sample_surface(vb, fb, n_samples, rng), va, fa).mean()
    return ChamferResult(float(a_to_b), float(b_to_a), float(0.5 * (a_to_b + b_to_a)))


def body_vertex_error_mm(pred_vertices, gt_vertices) -> float:
    """Mean per-vertex Euclidean error in millimetres (the V2V / PVE metric, no alignment).

    Args:
        pred_vertices, gt_vertices: (V, 3) or (B, V, 3) metres, numpy or torch, same layout.
    """
    pred = np.asarray(_to_numpy(pred_vertices), dtype=np.float64)
    gt = np.asarray(_to_numpy(gt_vertices), dtype=np.float64)
    if pred.shape != gt.shape or pred.shape[-1] != 3 or pred.ndim not in (2, 3):
        raise ValueError(
            f"vertices must both be (V, 3) or (B, V, 3), got {pred.shape} and {gt.shape}"
        )
    return float(np.linalg.norm(pred - gt, axis=-1).mean() * 1000.0)


def _to_numpy(x):
    return x.detach().cpu().numpy() if hasattr(x, "detach") else x
