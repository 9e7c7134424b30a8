"""Pinhole camera in the OpenCV convention (see docs/conventions.md, "Camera").

`X_cam = R @ X_world + t`; camera x right, y down, z forward (visible points have z > 0).
Pixel (row i, col j) covers u in [j, j+1), v in [i, i+1); its centre is (j + 0.5, i + 0.5);
`u = fx * x / z + cx`, `v = fy * y / z + cy`.

`Camera` is a frozen, hashable value (R and t are stored as tuples of floats); the projection
functions are pure torch and differentiable with respect to the points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

_FIELDS = ("fx", "fy", "cx", "cy", "width", "height", "R", "t")
_ORTHO_TOL = 1e-4


def _finite_float(name: str, value: Any, positive: bool = False) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"Camera field '{name}': expected a number, got {value!r}") from None
    if not math.isfinite(out) or (positive and out <= 0):
        need = "a finite number > 0" if positive else "a finite number"
        raise ValueError(f"Camera field '{name}': expected {need}, got {value!r}")
    return out


def _positive_int(name: str, value: Any) -> int:
    try:
        ok = not isinstance(value, bool) and float(value).is_integer() and int(value) > 0
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"Camera field '{name}': expected a positive integer, got {value!r}")
    return int(value)


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"Camera field '{name}': expected numbers of shape {shape}") from None
    if arr.shape != shape:
        raise ValueError(f"Camera field '{name}': expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"Camera field '{name}': contains non-finite values")
    return arr


@dataclass(frozen=True)
class Camera:
    """Pinhole camera, OpenCV convention; intrinsics in pixels, extrinsics world -> camera."""

    fx: float
    """Focal length along u, pixels."""
    fy: float
    """Focal length along v, pixels."""
    cx: float
    """Principal point u, pixels (the image centre is width / 2)."""
    cy: float
    """Principal point v, pixels (the image centre is height / 2)."""
    width: int
    """Image width W, pixels."""
    height: int
    """Image height H, pixels."""
    R: tuple[tuple[float, float, float], ...]
    """(3, 3) rotation world -> camera, rows are the camera axes in world coordinates."""
    t: tuple[float, float, float]
    """(3,) translation world -> camera, metres: X_cam = R @ X_world + t."""

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            object.__setattr__(self, name, _finite_float(name, getattr(self, name), True))
        for name in ("cx", "cy"):
            object.__setattr__(self, name, _finite_float(name, getattr(self, name)))
        for name in ("width", "height"):
            object.__setattr__(self, name, _positive_int(name, getattr(self, name)))
        rot = _array("R", self.R, (3, 3))
        if np.abs(rot @ rot.T - np.eye(3)).max() > _ORTHO_TOL or np.linalg.det(rot) < 0:
            raise ValueError(
                f"Camera field 'R': expected a rotation (orthonormal, det +1), got {rot.tolist()}"
            )
        trans = _array("t", self.t, (3,))
        object.__setattr__(self, "R", tuple(tuple(float(x) for x in row) for row in rot))
        object.__setattr__(self, "t", tuple(float(x) for x in trans))

    # -- numpy views ------------------------------------------------------------------------
    @property
    def R_array(self) -> np.ndarray:
        """(3, 3) float64 rotation world -> camera."""
        return np.array(self.R, dtype=np.float64)

    @property
    def t_array(self) -> np.ndarray:
        """(3,) float64 translation world -> camera, metres."""
        return np.array(self.t, dtype=np.float64)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    @property
    def center(self) -> np.ndarray:
        """(3,) float64 camera centre in the world frame, metres: C = -R^T t."""
        return -self.R_array.T @ self.t_array

    # -- serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict; `Camera.from_dict(cam.to_dict()) == cam`."""
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "width": self.width, "height": self.height,
            "R": [list(row) for row in self.R], "t": list(self.t),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Camera:
        """Inverse of `to_dict`; raises ValueError naming a missing, unknown or bad field."""
        if not isinstance(data, dict):
            raise TypeError(f"Camera.from_dict: expected a dict, got {type(data).__name__}")
        missing = [k for k in _FIELDS if k not in data]
        if missing:
            raise ValueError(f"Camera.from_dict: missing field(s) {missing}")
        unknown = sorted(set(data) - set(_FIELDS))
        if unknown:
            raise ValueError(f"Camera.from_dict: unknown field(s) {unknown}")
        return cls(**{k: data[k] for k in _FIELDS})

    # -- constructors -----------------------------------------------------------------------
    @classmethod
    def look_at(
        cls,
        eye: Any,
        target: Any,
        up: Any = (0.0, 1.0, 0.0),
        fov_y_deg: float = 45.0,
        width: int = 512,
        height: int = 384,
    ) -> Camera:
        """Camera at `eye` (3,) looking at `target` (3,), world metres, `up` (3,) the world up
        (Y by convention); square pixels, principal point at the image centre."""
        eye_w = _array("eye", eye, (3,))
        forward = _array("target", target, (3,)) - eye_w
        if np.linalg.norm(forward) < 1e-9:
            raise ValueError("Camera.look_at: 'target' coincides with 'eye'")
        z = forward / np.linalg.norm(forward)
        x = np.cross(z, _array("up", up, (3,)))
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("Camera.look_at: 'up' is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # image down
        rot = np.stack([x, y, z])
        fov = _finite_float("fov_y_deg", fov_y_deg, True)
        if fov >= 180.0:
            raise ValueError(f"Camera.look_at: 'fov_y_deg' must be in (0, 180), got {fov}")
        height = _positive_int("height", height)
        f = 0.5 * height / math.tan(math.radians(fov) / 2)
        return cls(f, f, width / 2, height / 2, width, height, rot, -rot @ eye_w)

    def resized(self, width: int, height: int) -> Camera:
        """The same camera for the image resampled to `width` x `height` pixels (pixel edges
        scale: a point lands on the same place of the picture). The aspect ratio must agree
        within a pixel of rounding."""
        width, height = _positive_int("width", width), _positive_int("height", height)
        sx, sy = width / self.width, height / self.height
        if abs(sx * self.height - height) > 1.0 or abs(sy * self.width - width) > 1.0:
            raise ValueError(f"Camera.resized: {self.width}x{self.height} cannot become "
                             f"{width}x{height} (another aspect ratio)")
        return Camera(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height,
                      self.R_array, self.t_array)

    def rotated_about_vertical(self, center: Any, angle_deg: float) -> Camera:
        """This camera carried by a rotation of `angle_deg` about the world Y axis through
        `center` (3,) world metres; intrinsics unchanged. A point rotated with the camera
        lands on the same pixel: R' = R Q^T, t' = t + R c - R Q^T c."""
        c = _array("center", center, (3,))
        a = math.radians(angle_deg)
        q = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        rot = self.R_array @ q.T
        trans = self.t_array + self.R_array @ c - rot @ c
        return Camera(self.fx, self.fy, self.cx, self.cy, self.width, self.height, rot, trans)


def _check_points(points: torch.Tensor) -> None:
    if not isinstance(points, torch.Tensor) or points.dim() != 3 or points.shape[-1] != 3:
        got = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
        raise ValueError(f"expected points (B, N, 3) torch tensor, got {got}")


def world_to_camera(points: torch.Tensor, camera: Camera) -> torch.Tensor:
    """points (B, N, 3) float, world frame, metres -> (B, N, 3) same dtype, camera frame
    (OpenCV: x right, y down, z forward), metres. Differentiable in `points`."""
    _check_points(points)
    rot = torch.as_tensor(camera.R_array, dtype=points.dtype, device=points.device)
    trans = torch.as_tensor(camera.t_array, dtype=points.dtype, device=points.device)
    return points @ rot.T + trans  # (B, N, 3)


def project_points(points: torch.Tensor, camera: Camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points to pixels.

    points (B, N, 3) float, world frame, metres.
    Returns uv (B, N, 2) pixels (u along columns, v along rows; pixel (i, j) has its centre
    at (j + 0.5, i + 0.5)) and depth (B, N) metres along the camera z axis. Points with
    depth <= 0 are behind the camera: their uv are meaningless (no clamping, so gradients of
    visible points are exact). Differentiable in `points`.
    """
    cam = world_to_camera(points, camera)  # (B, N, 3)
    depth = cam[..., 2]  # (B, N)
    u = camera.fx * cam[..., 0] / depth + camera.cx
    v = camera.fy * cam[..., 1] / depth + camera.cy
    return torch.stack([u, v], dim=-1), depth


def image_camera(bodies: dict, frame: tuple[int, int] | None = None) -> Camera:
    """The camera of a ``bodies`` artifact (FrankMocap inputs have none until registered),
    resized to ``frame`` (width, height): the working resolution of the masks
    (``cloth_segmentation.max_side``)."""
    if bodies.get("registration_required") or bodies.get("camera") is None:
        raise ValueError(
            f"{bodies.get('image', '?')}: these body estimates (source "
            f"{bodies.get('source', '?')!r}) have no metric camera; they must be registered "
            "to the body model first"
        )
    camera = Camera.from_dict(bodies["camera"])
    if frame is None or tuple(frame) == (camera.width, camera.height):
        return camera
    try:
        return camera.resized(*frame)
    except ValueError:
        raise ValueError(f"{bodies.get('image', '?')}: the camera of the body estimates is "
                         f"{camera.width}x{camera.height} pixels but the segmentation's working "
                         f"frame is {frame[0]}x{frame[1]}, another aspect ratio") from None


def canonical_depth_axis(canon: torch.Tensor, world: torch.Tensor, camera: Camera,
                          ) -> torch.Tensor:
    """The camera's viewing axis in the garment's canonical frame (3,), unit: the linear map
    world ~ A canon + b fitted to the garment's points (N, 3) each (near one joint the
    skinning is nearly rigid), a = A^T r / |A^T r| for the camera's axis r. An offset along
    it moves the garment in depth only, which one image does not see. canon, world: (N, 3)
    the same points in both frames (N >= 4, not all in one plane)."""
    x = torch.cat([canon, torch.ones(len(canon), 1)], 1).double()
    m = torch.linalg.lstsq(x, world.double()).solution  # (4, 3): world = x @ m
    axis = m[:3] @ torch.tensor(camera.R_array[2], dtype=torch.float64)  # A^T r
    return (axis / axis.norm().clamp_min(1e-12)).float()
