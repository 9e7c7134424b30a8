"""Metrics: silhouette IoU (per class, per person), point-to-surface, Chamfer, vertex error."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from smplicit.evaluation.metrics import (
    ChamferResult,
    body_vertex_error_mm,
    chamfer_mm,
    match_instances,
    per_person_iou,
    silhouette_iou,
)
from smplicit.geometry.surfaces import point_to_surface_mm, sample_surface


def square_map(shape, value, rows, cols) -> np.ndarray:
    out = np.zeros(shape, dtype=np.uint8)
    out[rows[0] : rows[1], cols[0] : cols[1]] = value
    return out


def test_iou_identical_disjoint_and_exact_partial_overlap():
    gt = square_map((10, 10), 5, (2, 6), (2, 6))  # 16 px
    assert silhouette_iou(gt, gt, [5]) == {5: 1.0}
    disjoint = square_map((10, 10), 5, (6, 10), (6, 10))
    assert silhouette_iou(disjoint, gt, [5]) == {5: 0.0}
    shifted = square_map((10, 10), 5, (2, 6), (4, 8))  # overlaps 8 px, union 24
    assert silhouette_iou(shifted, gt, [5])[5] == pytest.approx(1 / 3, abs=1e-12)


def test_iou_absent_class_is_nan_and_groups_count_as_one_silhouette():
    gt = square_map((8, 8), 5, (0, 4), (0, 8))
    gt[4:, :] = 7  # coat below the upper-clothes
    pred = square_map((8, 8), 7, (0, 8), (0, 8))  # all coat
    iou = silhouette_iou(pred, gt, {"upper": (5, 7), "skirt": 12, "coat": 7})
    assert iou["upper"] == 1.0
    assert math.isnan(iou["skirt"])
    assert iou["coat"] == pytest.approx(0.5)
    only_pred = silhouette_iou(pred, np.zeros_like(gt), [7])
    assert only_pred[7] == 0.0


def test_iou_checks_inputs():
    with pytest.raises(ValueError, match="integer map"):
        silhouette_iou(np.zeros((4, 4), dtype=np.float32), np.zeros((4, 4), np.uint8), [1])
    with pytest.raises(ValueError, match="like the other maps"):
        silhouette_iou(np.zeros((4, 4), np.uint8), np.zeros((4, 5), np.uint8), [1])


def two_people():
    """Person 1 on the left wears upper (5) over pants (9); person 2 on the right wears 5."""
    labels = np.zeros((8, 12), dtype=np.uint8)
    inst = np.zeros((8, 12), dtype=np.uint8)
    labels[0:4, 0:4], labels[4:8, 0:4], inst[:, 0:4] = 5, 9, 1
    labels[0:8, 6:10], inst[:, 6:10] = 5, 2
    return labels, inst


def test_per_person_iou_by_id_and_by_matching():
    labels, inst = two_people()
    pred_labels = labels.copy()
    pred_labels[0:4, 8:10] = 0  # person 2's upper half-missing at the top: 24 of 32 px
    result = per_person_iou(pred_labels, labels, inst, inst, {"upper": 5, "pants": 9})
    assert result[1] == {"upper": 1.0, "pants": 1.0}
    assert result[2]["upper"] == pytest.approx(24 / 32)
    assert math.isnan(result[2]["pants"])
    # Predicted ids swapped: by id everything is wrong, matching recovers the pairing.
    swapped = np.where(inst == 1, 2, np.where(inst == 2, 1, 0)).astype(np.uint8)
    assert match_instances(swapped, inst) == {1: 2, 2: 1}
    by_id = per_person_iou(labels, labels, swapped, inst, [5])
    matched = per_person_iou(labels, labels, swapped, inst, [5], match="iou")
    assert by_id[1][5] == 0.0 and matched[1][5] == 1.0 and matched[2][5] == 1.0
    # A missed person scores 0 against an empty prediction.
    missed = np.where(inst == 2, 0, inst).astype(np.uint8)
    assert per_person_iou(labels, labels, missed, inst, [5], match="iou")[2][5] == 0.0


def unit_square():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    return vertices, np.array([[0, 1, 2], [0, 2, 3]])


def test_point_to_surface_is_exact_point_to_triangle():
    v, f = unit_square()
    points = np.array([[0.5, 0.5, 0.01], [0.3, 0.2, -0.002], [2.0, 0.5, 0.0], [1.003, 1.004, 0]])
    d = point_to_surface_mm(points, v, f)
    np.testing.assert_allclose(d, [10.0, 2.0, 1000.0, 5.0], atol=1e-3)


def test_sample_surface_is_uniform_by_area():
    # Two triangles of areas 1 and 3 side by side: a quarter of the samples on the first.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [1, 0, 0], [4, 0, 0], [1, 2, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    p = sample_surface(v, f, 40_000, rng=1)
    assert np.mean(p[:, 0] < 1.0 - 1e-9) == pytest.approx(0.25, abs=0.01)
    assert np.all(p[:, 2] == 0)


def test_chamfer_of_identical_and_concentric_spheres():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    same = chamfer_mm(sphere, sphere, n_samples=20_000)
    assert isinstance(same, ChamferResult)
    assert same.bidirectional_mean < 1e-3
    bigger = (sphere.vertices * 1.01, sphere.faces)
    result = chamfer_mm((sphere.vertices, sphere.faces), bigger, n_samples=20_000)
    # Flat facets sit ~0.3 mm inside the ideal spheres, the same for both: still ~10 mm.
    assert result.a_to_b_mean == pytest.approx(10.0, abs=0.3)
    assert result.b_to_a_mean == pytest.approx(10.0, abs=0.3)
    assert result.bidirectional_mean == pytest.approx(
        0.5 * (result.a_to_b_mean + result.b_to_a_mean)
    )
    assert chamfer_mm(sphere, bigger, n_samples=5000, seed=3) == chamfer_mm(
        sphere, bigger, n_samples=5000, seed=3
    )


def test_body_vertex_error_mm():
    gt = np.random.default_rng(0).normal(size=(2, 50, 3))
    pred = gt + np.array([0.003, 0.004, 0.0])  # 5 mm everywhere
    assert body_vertex_error_mm(pred, gt) == pytest.approx(5.0, abs=1e-9)
    assert body_vertex_error_mm(torch.from_numpy(pred[0]), torch.from_numpy(gt[0])) == (
        pytest.approx(5.0, abs=1e-9)
    )
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        body_vertex_error_mm(pred[0], gt)
