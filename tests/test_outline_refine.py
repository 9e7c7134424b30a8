"""smplicit.fitting.outline_refine: garment outlines moved across the view onto their pixels."""

from __future__ import annotations

import numpy as np
import pytest

from smplicit.fitting.outline_refine import (
    OutlineConfig,
    OutlineTarget,
    refine_outlines,
    signed_distance,
)
from smplicit.geometry.camera import Camera
from smplicit.render import RenderMesh, render_index

W, H = 96, 80


def camera() -> Camera:
    return Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), fov_y_deg=30.0, width=W, height=H)


def plate(half: float, z: float = 0.0, n: int = 41, x0: float = 0.0):
    """A square grid mesh facing the camera: vertices (n*n, 3), faces (2(n-1)^2, 3)."""
    s = np.linspace(-half, half, n)
    xx, yy = np.meshgrid(s + x0, s)
    vertices = np.stack([xx.ravel(), yy.ravel(), np.full(n * n, z)], 1).astype(np.float32)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                            np.stack([a, d, c], -1).reshape(-1, 3)]).astype(np.int64)
    return vertices, faces


def silhouette(mesh, cam: Camera) -> np.ndarray:
    return render_index([RenderMesh("m", *mesh)], cam).mesh_index == 0


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def metres_per_px(cam: Camera, depth: float = 2.0) -> float:
    return depth / cam.fx


def test_signed_distance_is_negative_inside_and_zero_at_the_outline():
    mask = np.zeros((9, 9), bool)
    mask[2:7, 2:7] = True
    d = signed_distance(mask)
    assert d[4, 4] == pytest.approx(-2.5) and d[2, 4] == pytest.approx(-0.5)
    assert d[1, 4] == pytest.approx(0.5) and d[0, 4] == pytest.approx(1.5)
    assert np.isinf(signed_distance(np.zeros((3, 3), bool))).all()


def test_a_plate_posed_off_by_two_pixels_moves_onto_its_pixels_across_the_view_only():
    cam = camera()
    shift = 2.0 * metres_per_px(cam)
    garment = plate(0.25)
    truth = silhouette(plate(0.25, x0=shift), cam)
    backdrop = plate(0.6, z=-0.5)  # a surface behind: the plate's outline over it is its own
    target = OutlineTarget(truth, ~truth)
    before = iou(silhouette(garment, cam), truth)
    (moved, kept), (stats, none) = refine_outlines([garment, backdrop], [target, None], cam,
                                                   OutlineConfig(rounds=3))
    after = iou(silhouette((moved, garment[1]), cam), truth)
    assert before < 0.93 and after > 0.98, (before, after)
    np.testing.assert_array_equal(kept, backdrop[0])  # no target: not moved
    assert none is None and len(stats.outline_vertices) == 3 and stats.outline_vertices[0] > 0
    np.testing.assert_allclose(moved[:, 2], garment[0][:, 2], atol=1e-5)  # depth kept
    dx = moved[:, 0] - garment[0][:, 0]
    assert dx.mean() == pytest.approx(shift, rel=0.3)  # the whole plate moved, not its rim
    assert 1.5 < stats.max_shift_px < 3.5


def test_the_move_does_not_depend_on_the_image_around_the_garment():
    """The step works in a crop around each garment and casts rays only around the moved
    ones: on a canvas with 300 more columns and 200 more rows of background (the same view
    of the plate) every vertex moves exactly as on the small one."""
    small = camera()
    large = Camera(fx=small.fx, fy=small.fy, cx=small.cx, cy=small.cy, width=W + 300,
                   height=H + 200, R=small.R_array, t=small.t_array)
    shift = 2.0 * metres_per_px(small)
    garment, backdrop = plate(0.25), plate(0.6, z=-0.5)
    moved = []
    for cam in (small, large):
        truth = silhouette(plate(0.25, x0=shift), cam)
        vertices, _ = refine_outlines([garment, backdrop], [OutlineTarget(truth, ~truth), None],
                                      cam, OutlineConfig(rounds=2))
        moved.append(vertices[0])
    assert np.abs(moved[0] - garment[0]).max() > 0.5 * shift  # it did move
    np.testing.assert_array_equal(moved[0], moved[1])


def test_an_outline_on_unknown_pixels_does_not_retreat():
    """The plate covers 2 px more than its pixels on the right, where the pixels are unknown
    (another person's, a coat over it): the left side reaches out, the right stays."""
    cam = camera()
    step = 2.0 * metres_per_px(cam)
    garment = plate(0.25)
    truth = silhouette(plate(0.25, x0=-step), cam)  # the plate should reach 2 px further left
    cols = np.flatnonzero(silhouette(garment, cam).any(0))
    unknown = np.zeros((H, W), bool)
    unknown[:, cols[-1] - 3:] = True
    target = OutlineTarget(truth & ~unknown, ~truth & ~unknown)
    (moved,), _ = refine_outlines([garment], [target], cam, OutlineConfig(rounds=3))
    dx = (moved[:, 0] - garment[0][:, 0]) / metres_per_px(cam)  # pixels
    x = garment[0][:, 0]
    assert dx[x == x.min()].mean() < -1.5  # the left edge went out
    assert abs(dx[x == x.max()].mean()) < 0.8  # the right edge did not come in (2 px)


def test_where_something_in_front_ends_is_not_the_garments_outline():
    """A nearer surface hides the plate's right part; the pixels say the garment runs on
    under it. Its visible outline along that surface's edge is not the plate's: it stays."""
    cam = camera()
    garment = plate(0.25)
    truth = silhouette(garment, cam)  # the plate's own extent, also where it is hidden
    occluder = plate(0.2, z=0.4, x0=0.3)
    target = OutlineTarget(truth, ~truth)
    hidden = silhouette(occluder, cam) & truth
    assert hidden.sum() > 100  # the occluder's edge runs across the plate
    (moved, _), _ = refine_outlines([garment, occluder], [target, None], cam, OutlineConfig())
    dx = (moved[:, 0] - garment[0][:, 0]) / metres_per_px(cam)  # pixels
    edge_x = 0.1 * 2.0 / 1.6  # the occluder's left edge (x 0.1, depth 1.6) seen on the plate
    along = np.abs(garment[0][:, 0] - edge_x) < metres_per_px(cam)
    assert along.sum() > 20
    assert np.abs(dx[along]).mean() < 0.5  # not pushed out under the occluder (3 px)


def test_bad_settings_and_mismatched_masks_are_refused():
    cam = camera()
    garment = plate(0.25)
    ok = OutlineTarget(np.zeros((H, W), bool), np.zeros((H, W), bool))
    with pytest.raises(ValueError, match="outline.rounds"):
        refine_outlines([garment], [ok], cam, OutlineConfig(rounds=-1))
    with pytest.raises(ValueError, match="outline.anchor"):
        refine_outlines([garment], [ok], cam, OutlineConfig(anchor=0.0))
    small = OutlineTarget(np.zeros((4, 4), bool), np.zeros((4, 4), bool))
    with pytest.raises(ValueError, match=r"target 0 masks are \(4, 4\)"):
        refine_outlines([garment], [small], cam, OutlineConfig())
    with pytest.raises(ValueError, match="1 meshes but 2 targets"):
        refine_outlines([garment], [ok, None], cam, OutlineConfig())
    (same,), (stats,) = refine_outlines([garment], [ok], cam, OutlineConfig())  # no pixels
    np.testing.assert_array_equal(same, garment[0])
    assert stats.outline_vertices == []


def test_a_garment_hidden_behind_another_surface_stays():
    cam = camera()
    garment = plate(0.2)
    truth = silhouette(plate(0.2, x0=2.0 * metres_per_px(cam)), cam)
    wall = plate(0.5, z=0.5)  # in front of all of it
    (moved, _), (stats, _) = refine_outlines([garment, wall], [OutlineTarget(truth, ~truth),
                                                              None], cam, OutlineConfig())
    np.testing.assert_array_equal(moved, garment[0])
    assert stats.outline_vertices == [0, 0] and stats.max_shift_px == 0.0


def test_a_ragged_parse_does_not_pull_a_right_outline_into_its_noise():
    """A garment already in place, its parse ragged: half the pixels within 2 px of the
    outline flipped at random and 1 % speckle (IoU 0.78 with the clean mask). The step moves
    the outline by a fraction of a pixel on average and never by 1.5 px, instead of following
    the notches."""
    from scipy.ndimage import binary_dilation, binary_erosion

    cam = camera()
    garment = plate(0.25)
    clean = silhouette(garment, cam)
    rng = np.random.default_rng(0)
    rim = binary_dilation(clean, iterations=2) & ~binary_erosion(clean, iterations=2)
    ragged = np.where(rim & (rng.random(clean.shape) < 0.5), ~clean, clean)
    ragged ^= rng.random(clean.shape) < 0.01  # speckle
    assert iou(clean, ragged) < 0.8
    (moved,), _ = refine_outlines([garment], [OutlineTarget(ragged, ~ragged)], cam,
                                  OutlineConfig(rounds=3))
    shift_px = np.linalg.norm(moved - garment[0], axis=1) / metres_per_px(cam)
    assert shift_px.mean() < 0.5 and shift_px.max() < 1.5, (shift_px.mean(), shift_px.max())
    assert iou(silhouette((moved, garment[1]), cam), clean) > 0.95
