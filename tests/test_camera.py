"""Camera: OpenCV projection, look_at, serialisation, gradients (docs/conventions.md)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from conftest import assert_close

from smplicit.geometry.camera import Camera, project_points, world_to_camera


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _camera(seed: int = 0) -> Camera:
    rng = np.random.default_rng(seed)
    return Camera(fx=410.0, fy=395.0, cx=70.3, cy=41.8, width=128, height=96,
                  R=_rotation(seed), t=rng.normal(size=3))


def _project_reference(points: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Literal per-point K (R X + t) with the homogeneous divide."""
    uv, depth = [], []
    for p in points.reshape(-1, 3):
        x = cam.K @ (cam.R_array @ p + cam.t_array)
        uv.append(x[:2] / x[2])
        depth.append(x[2])
    return np.array(uv).reshape(*points.shape[:-1], 2), np.array(depth).reshape(points.shape[:-1])


def test_optical_axis_lands_on_principal_point():
    cam = _camera(1)
    axis_points = cam.center + np.outer([0.5, 1.0, 7.0], cam.R_array[2])  # along camera z
    uv, depth = project_points(torch.tensor(axis_points[None]), cam)
    assert_close(uv[0], np.tile([cam.cx, cam.cy], (3, 1)), atol=1e-9)
    assert_close(depth[0], np.array([0.5, 1.0, 7.0]), atol=1e-9)


def test_project_matches_reference_and_world_to_camera():
    cam = _camera(2)
    pts = np.random.default_rng(3).normal(size=(2, 50, 3)) + cam.center + 4 * cam.R_array[2]
    uv, depth = project_points(torch.tensor(pts), cam)
    uv_ref, depth_ref = _project_reference(pts, cam)
    assert_close(uv, uv_ref, atol=1e-8)
    assert_close(depth, depth_ref, atol=1e-10)
    origin = world_to_camera(torch.tensor(cam.center[None, None]), cam)
    assert_close(origin, np.zeros((1, 1, 3)), atol=1e-12)


def test_look_at_centres_target_and_keeps_up_up():
    cam = Camera.look_at(eye=(1.0, 2.0, 3.0), target=(0.1, 0.9, -0.2), up=(0, 1, 0),
                         fov_y_deg=50.0, width=128, height=96)
    pts = torch.tensor([[[0.1, 0.9, -0.2], [0.1, 1.0, -0.2]]], dtype=torch.float64)
    uv, depth = project_points(pts, cam)
    assert_close(uv[0, 0], np.array([64.0, 48.0]), atol=1e-9)
    assert depth[0, 0] > 0
    assert uv[0, 1, 1] < 48.0  # world up is image up (v decreases)
    assert cam.fy == pytest.approx(48.0 / math.tan(math.radians(25.0)))
    assert_close(cam.center, np.array([1.0, 2.0, 3.0]), atol=1e-12)
    with pytest.raises(ValueError, match="parallel"):
        Camera.look_at((0, 2, 0), (0, 0, 0), up=(0, 1, 0))


def test_dict_round_trip_and_validation():
    cam = _camera(4)
    back = Camera.from_dict(json.loads(json.dumps(cam.to_dict())))
    assert back == cam and hash(back) == hash(cam)
    good = cam.to_dict()
    bad_cases = {
        "fx": dict(good, fx=-1.0),
        "width": dict(good, width=0),
        "height": dict(good, height=12.5),
        "'R'": dict(good, R=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]),
        "'t'": dict(good, t=[0.0, 1.0]),
        "cy": dict(good, cy=float("nan")),
        "missing": {k: v for k, v in good.items() if k != "fy"},
        "unknown": dict(good, skew=0.0),
    }
    for field, data in bad_cases.items():
        with pytest.raises(ValueError, match=field):
            Camera.from_dict(data)
    with pytest.raises(ValueError, match="'R'"):  # a reflection is not a rotation
        Camera.from_dict(dict(good, R=np.diag([1.0, 1.0, -1.0]).tolist()))


def test_gradients_flow_and_match_finite_differences():
    cam = _camera(5)
    pts = torch.tensor(np.random.default_rng(6).normal(size=(1, 4, 3))
                       + cam.center + 3 * cam.R_array[2], requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: project_points(p, cam), (pts,))
    uv, depth = project_points(pts.float(), cam)
    (uv.sum() + depth.sum()).backward()
    assert pts.grad is not None and torch.isfinite(pts.grad).all() and pts.grad.abs().sum() > 0


def test_rotated_camera_sees_rotated_point_on_same_pixel():
    cam = _camera(7)
    center = np.array([0.2, 1.0, -0.3])
    side = cam.rotated_about_vertical(center, 90.0)
    p = cam.center + 2.5 * cam.R_array[2] + 0.1
    q = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]]) @ (p - center) + center  # +90 about Y
    uv_a, _ = project_points(torch.tensor(p[None, None]), cam)
    uv_b, _ = project_points(torch.tensor(q[None, None]), side)
    assert_close(uv_a, uv_b, atol=1e-9)


def test_bad_points_shape_raises():
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        project_points(torch.zeros(5, 3), _camera())
