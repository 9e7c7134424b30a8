"""Render passes: shaded RGB (Mitsuba path tracer) and an exact per-pixel index/depth pass.

Index pass backend, measured with benchmarks/bench_render.py (512x384, 4 meshes / 36k
triangles, 2 cores shared with other jobs): open3d `RaycastingScene` 0.04 s per call (plus
~0.8 s to import open3d once per process), Mitsuba `llvm_ad_rgb` `scene.ray_intersect` on
vectorised rays 0.2 s (mostly building the Mitsuba meshes), Mitsuba `scalar_rgb` one ray per
Python call 0.6 s. They agree on every pixel but shared-edge ties, and in depth to 1e-4 m
(tests). So "auto" = open3d whatever the Mitsuba variant: fastest, exact (Embree, float32),
geometry id = insertion order, and identical output with or without a working LLVM.
`backend="mitsuba"` is the reference it is tested against.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from smplicit.geometry.camera import Camera
from smplicit.render.scene import (
    GroundPlane,
    LightRig,
    RenderMesh,
    RenderSettings,
    build_mitsuba_scene,
    check_meshes,
    merge_for_shading,
    mesh_bounds,
    studio_light_rig,
)
from smplicit.render.variant import get_mitsuba

log = logging.getLogger(__name__)

INDEX_BACKENDS = ("auto", "open3d", "mitsuba")


@dataclass(frozen=True, eq=False)
class IndexPass:
    """Exact per-pixel labels: one ray through each pixel centre (u = j + .5, v = i + .5)."""

    mesh_index: np.ndarray
    """(H, W) int32, index into the mesh list of the nearest hit, -1 for background."""
    depth: np.ndarray
    """(H, W) float32, metres along the camera z axis of that hit, inf for background."""
    backend: str
    """Which ray caster produced it ("open3d" or "mitsuba:<variant>")."""

    def silhouette(self, index: int) -> np.ndarray:
        """(H, W) bool, pixels whose nearest hit is mesh `index`."""
        return self.mesh_index == index


def pixel_rays(camera: Camera, dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray]:
    """Rays through every pixel centre, row-major (i, j).

    Returns origin (3,) world (the camera centre) and directions (H*W, 3) world, both of
    `dtype`, NOT normalised: each has camera-frame z = 1, so a hit at ray parameter s has
    depth s along the camera z axis.
    """
    rot = camera.R_array  # world dir = R^T d_cam = x * R[0] + y * R[1] + R[2]
    x = ((np.arange(camera.width) + 0.5 - camera.cx) / camera.fx).astype(dtype)  # (W,)
    y = ((np.arange(camera.height) + 0.5 - camera.cy) / camera.fy).astype(dtype)  # (H,)
    dirs = (x[None, :, None] * rot[0].astype(dtype) + y[:, None, None] * rot[1].astype(dtype)
            + rot[2].astype(dtype))  # (H, W, 3)
    return camera.center.astype(dtype), dirs.reshape(-1, 3)


def _window_rays(camera: Camera, window, dtype: type) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixel rays inside ``window`` (top, bottom, left, right; None = every pixel):
    origin (3,), directions (N, 3) and their flat pixel indices (N,)."""
    origin, dirs = pixel_rays(camera, dtype)
    if window is None:
        return origin, dirs, np.arange(len(dirs))
    top, bottom, left, right = window
    rows = np.arange(max(top, 0), min(bottom, camera.height))
    cols = np.arange(max(left, 0), min(right, camera.width))
    flat = (rows[:, None] * camera.width + cols[None, :]).ravel()
    return origin, dirs[flat], flat


def _index_pass(camera: Camera, flat: np.ndarray, index: np.ndarray, depth: np.ndarray,
                backend: str) -> IndexPass:
    """The full-image IndexPass from the hits of the rays at flat pixel indices ``flat``."""
    full_index = np.full(camera.height * camera.width, -1, np.int32)
    full_depth = np.full(camera.height * camera.width, np.inf, np.float32)
    full_index[flat], full_depth[flat] = index, depth
    shape = (camera.height, camera.width)
    return IndexPass(full_index.reshape(shape), full_depth.reshape(shape), backend)


def _index_open3d(meshes: list[RenderMesh], camera: Camera, window=None) -> IndexPass:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:  # geometry ids are 0, 1, ... in this order
        scene.add_triangles(o3d.core.Tensor(m.vertices), o3d.core.Tensor(m.faces))
    origin, dirs, flat = _window_rays(camera, window, np.float32)
    rays = np.empty((len(dirs), 6), np.float32)
    rays[:, :3], rays[:, 3:] = origin, dirs
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    gid = hit["geometry_ids"].numpy().astype(np.int64)
    index = np.where(gid == o3d.t.geometry.RaycastingScene.INVALID_ID, -1, gid)
    depth = np.where(index >= 0, hit["t_hit"].numpy(), np.inf)
    return _index_pass(camera, flat, index, depth, "open3d")


def _index_mitsuba(meshes: list[RenderMesh], camera: Camera, variant: str | None,
                   window=None) -> IndexPass:
    mi = get_mitsuba(variant)
    scene, shapes = build_mitsuba_scene(mi, meshes)
    origin, dirs, flat = _window_rays(camera, window, np.float64)
    norm = np.linalg.norm(dirs, axis=1)
    unit = (dirs / norm[:, None]).astype(np.float32)
    index = np.full(len(dirs), -1, np.int64)
    dist = np.full(len(dirs), np.inf)
    if mi.variant().startswith("scalar_"):  # one ray per call: the slow literal reference
        keys = {s.id(): k for k, s in enumerate(shapes)}
        o = mi.Point3f(*origin)
        for r in range(len(dirs)):
            si = scene.ray_intersect(mi.Ray3f(o, mi.Vector3f(*unit[r])))
            if si.is_valid():
                index[r], dist[r] = keys[si.shape.id()], si.t
    else:
        import drjit as dr  # loaded already by get_mitsuba, with the verified libLLVM

        n = len(dirs)
        ray = mi.Ray3f(mi.Point3f(*[dr.full(mi.Float, float(c), n) for c in origin]),
                       mi.Vector3f(*[mi.Float(np.ascontiguousarray(unit[:, c]))
                                     for c in range(3)]))
        si = scene.ray_intersect(ray)
        hit_id = np.asarray(dr.reinterpret_array(mi.UInt32, si.shape), np.int64)
        ids = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in shapes]
        lut = np.full(max(ids) + 1, -1, np.int64)  # registry id -> mesh index
        lut[ids] = np.arange(len(shapes))
        valid = np.asarray(si.is_valid(), bool)
        index[valid] = lut[np.clip(hit_id[valid], 0, len(lut) - 1)]
        dist[valid] = np.asarray(si.t)[valid]
    depth = np.where(index >= 0, dist / norm, np.inf)  # unit ray: camera z = t * (1 / |d|)
    return _index_pass(camera, flat, index, depth, f"mitsuba:{mi.variant()}")


def render_index(meshes: list[RenderMesh], camera: Camera, backend: str = "auto",
                 variant: str | None = None,
                 window: tuple[int, int, int, int] | None = None) -> IndexPass:
    """Exact index and depth pass of `meshes` (world frame) seen by `camera`, no
    anti-aliasing: the label of pixel (i, j) is the nearest mesh along the ray through
    (u, v) = (j + 0.5, i + 0.5), consistent with `project_points`. Not differentiable.

    backend: "auto" (open3d, else Mitsuba), "open3d", or "mitsuba" (`variant` picks the
    Mitsuba variant, default `select_variant()`; slow on scalar variants).
    window: (top, bottom, left, right): rays only through pixel rows [top, bottom) and
    columns [left, right); every pixel outside reads background (-1, inf).
    """
    meshes = check_meshes(meshes)
    if not isinstance(camera, Camera):
        raise TypeError(f"expected a Camera, got {type(camera).__name__}")
    if backend not in INDEX_BACKENDS:
        raise ValueError(f"backend: expected one of {INDEX_BACKENDS}, got {backend!r}")
    if backend == "auto":
        try:
            return _index_open3d(meshes, camera, window)
        except ImportError as exc:
            log.warning("open3d unavailable (%s): index pass via Mitsuba", exc)
            backend = "mitsuba"
    if backend == "open3d":
        return _index_open3d(meshes, camera, window)
    return _index_mitsuba(meshes, camera, variant, window)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB values in [0, 1] (any shape) -> linear, the same shape."""
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _linear_to_srgb8(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def render_rgb(
    meshes: list[RenderMesh],
    camera: Camera,
    settings: RenderSettings | None = None,
    lights: LightRig | None = None,
    ground: GroundPlane | None = None,
) -> np.ndarray:
    """Path-traced image of `meshes` (world frame) through `camera` -> (H, W, 3) uint8 sRGB.

    settings: spp, seed, background, Mitsuba variant and path depth (``RenderSettings``,
    default its defaults). lights: default `studio_light_rig`. ground: optional floor.
    Needs fx == fy.
    """
    meshes = check_meshes(meshes)
    if not isinstance(camera, Camera):
        raise TypeError(f"expected a Camera, got {type(camera).__name__}")
    settings = settings or RenderSettings()
    if lights is None:
        lights = studio_light_rig(mesh_bounds(meshes), camera)
    mi = get_mitsuba(settings.variant)
    scene, _ = build_mitsuba_scene(mi, merge_for_shading(meshes), camera, lights, ground,
                                   settings)
    rgba = np.asarray(mi.render(scene, spp=settings.spp, seed=settings.seed),
                      np.float64)  # (H, W, 4)
    rgb = rgba[..., :3]
    if settings.background is not None:  # emitters hidden: rgb is premultiplied by alpha
        bg = np.asarray(settings.background, np.float64)
        rgb = rgb + (1.0 - np.clip(rgba[..., 3:], 0, 1)) * srgb_to_linear(bg)
    return _linear_to_srgb8(rgb)


def side_camera(meshes: list[RenderMesh], camera: Camera, angle_deg: float = 90.0) -> Camera:
    """`camera` rotated by `angle_deg` about the vertical (world Y) axis through the centre
    of the meshes' bounding box."""
    return camera.rotated_about_vertical(mesh_bounds(check_meshes(meshes)).center, angle_deg)


def render_side_view(meshes: list[RenderMesh], camera: Camera, angle_deg: float = 90.0,
                     settings: RenderSettings | None = None, lights: LightRig | None = None,
                     ground: GroundPlane | None = None) -> np.ndarray:
    """`render_rgb` from `side_camera(meshes, camera, angle_deg)`."""
    return render_rgb(meshes, side_camera(meshes, camera, angle_deg), settings, lights, ground)


DEFAULT_COLORS = np.array([[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48],
                           [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60]],
                          np.float64) / 255.0


def render_overlay(image: np.ndarray, index_pass: IndexPass | np.ndarray,
                   colors: Any = None, alpha: float = 0.5) -> np.ndarray:
    """Debug picture: `image` (H, W, 3) uint8 with mesh k's pixels blended towards
    colors[k % K] ((K, 3) floats in [0, 1]; default a fixed palette) by `alpha` in [0, 1].
    `index_pass` is an IndexPass or an (H, W) int label map (-1 background)."""
    labels = index_pass.mesh_index if isinstance(index_pass, IndexPass) else index_pass
    labels = np.asarray(labels)
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[:2] != labels.shape:
        raise ValueError(f"expected image (H, W, 3) and labels (H, W) of one size, got "
                         f"{image.shape} and {labels.shape}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha: expected a value in [0, 1], got {alpha}")
    palette = DEFAULT_COLORS if colors is None else np.asarray(colors, np.float64)
    if palette.ndim != 2 or palette.shape[1] != 3 or len(palette) == 0:
        raise ValueError(f"colors: expected (K, 3), got {palette.shape}")
    out = image.astype(np.float64)
    hit = labels >= 0
    tint = 255.0 * palette[labels[hit] % len(palette)]
    out[hit] = (1.0 - alpha) * out[hit] + alpha * tint
    return np.clip(np.round(out), 0, 255).astype(np.uint8)
