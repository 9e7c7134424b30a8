"""Input checks of the vertex colouring: the layered meshes (into one ``SceneLayer`` each),
the image, label maps and person regions at the camera's or the image's size, and the label
indices of each layer."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from smplicit.core.clusters import GARMENT_CLASSES
from smplicit.formats.label_maps import LabelScheme, load_scheme
from smplicit.geometry.camera import Camera
from smplicit.render.vertex_colors.config import BODY_LAYER, COLOR_LAYERS


@dataclass(eq=False)
class SceneLayer:
    """One non-empty layer in the scene, and what is computed for it."""

    person: int
    name: str
    vertices: np.ndarray  # (V, 3) float32 world
    faces: np.ndarray  # (F, 3) int64
    mesh_index: int = -1  # position in the scene's mesh list, -1 for a layer without faces
    uv: np.ndarray | None = None  # (V, 2) float64 camera pixels
    depth: np.ndarray | None = None  # (V,) float64 metres along the camera z axis
    cos: np.ndarray | None = None  # (V,) normal . unit direction to the camera
    candidate: np.ndarray | None = None  # (V,) bool: in front, in the image, facing
    visible: np.ndarray | None = None  # (V,) bool


def check_layered(layered: Any) -> list[SceneLayer]:
    if not isinstance(layered, Mapping):
        raise TypeError(f"layered: expected {{person id: {{layer: (vertices, faces)}}}}, got "
                        f"{type(layered).__name__}")
    bad = [p for p in layered if isinstance(p, bool) or not isinstance(p, int | np.integer)]
    if bad:
        raise ValueError(f"layered: person ids must be integers, got {bad!r}")
    out = []
    for person in sorted(layered):
        layers = layered[person]
        if not isinstance(layers, Mapping):
            raise TypeError(f"layered[{person}]: expected {{layer: (vertices, faces)}}, got "
                            f"{type(layers).__name__}")
        unknown = sorted(set(layers) - set(COLOR_LAYERS))
        if unknown:
            raise ValueError(f"layered[{person}]: unknown layer(s) {unknown}; layers: "
                             f"{list(COLOR_LAYERS)}")
        for name in (la for la in COLOR_LAYERS if la in layers):
            where = f"layered[{person}][{name!r}]"
            mesh = layers[name]
            if not isinstance(mesh, Sequence) or len(mesh) != 2:
                raise ValueError(f"{where}: expected (vertices (V, 3), faces (F, 3)), got "
                                 f"{type(mesh).__name__}")
            verts, faces = np.asarray(mesh[0]), np.asarray(mesh[1])
            if verts.ndim != 2 or verts.shape[1] != 3 or not np.issubdtype(verts.dtype,
                                                                          np.floating):
                raise ValueError(f"{where}: vertices must be float (V, 3), got {verts.dtype} "
                                 f"{verts.shape}")
            if not np.all(np.isfinite(verts)):
                raise ValueError(f"{where}: vertices contain non-finite values")
            if faces.size == 0:
                faces = faces.reshape(0, 3).astype(np.int64)
            if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype,
                                                                          np.integer):
                raise ValueError(f"{where}: faces must be integer (F, 3), got {faces.dtype} "
                                 f"{faces.shape}")
            if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
                raise ValueError(f"{where}: face indices must lie in [0, {len(verts)}) (the "
                                 f"vertex count), got [{faces.min()}, {faces.max()}]")
            out.append(SceneLayer(int(person), name, verts.astype(np.float32),
                              faces.astype(np.int64)))
    return out


def _frame_scale(shape: tuple[int, ...], camera: Camera, what: str) -> tuple[float, float]:
    """(sx, sy) from camera pixels to the pixels of an array of (H, W) ``shape``: the
    camera's size or a uniform scale of it (aspect ratio within a pixel of rounding)."""
    height, width = shape[:2]
    sx, sy = width / camera.width, height / camera.height
    if abs(sx * camera.height - height) > 1.0 or abs(sy * camera.width - width) > 1.0:
        raise ValueError(f"{what} is {width}x{height} pixels: expected the camera's "
                         f"{camera.width}x{camera.height} or a uniform scale of it")
    return sx, sy


def check_image(image: Any, camera: Camera) -> tuple[np.ndarray, tuple[float, float]]:
    if not isinstance(camera, Camera):
        raise TypeError(f"camera: expected a smplicit.geometry.camera.Camera, got "
                        f"{type(camera).__name__}")
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8 sRGB, got {image.dtype} "
                         f"{image.shape}")
    return image, _frame_scale(image.shape, camera, "image")


def check_plane(array: Any, name: str, camera: Camera, image_shape: tuple[int, ...],
                 kind: str) -> tuple[np.ndarray, tuple[float, float]]:
    """A (H, W) label map or region at the camera's or the image's size."""
    array = np.asarray(array)
    ok_dtype = np.issubdtype(array.dtype, np.integer) if kind == "int" else array.dtype == bool
    sizes = {(camera.height, camera.width), tuple(image_shape[:2])}
    if array.ndim != 2 or not ok_dtype or tuple(array.shape) not in sizes:
        raise ValueError(f"{name}: expected ({kind}) (H, W) of the camera's size "
                         f"{camera.height}x{camera.width} or the image's "
                         f"{image_shape[0]}x{image_shape[1]}, got {array.dtype} {array.shape}")
    return array, _frame_scale(array.shape, camera, name)


def layer_label_ids(scheme: LabelScheme | str = "cihp") -> dict[str, tuple[int, ...]]:
    """Layer -> the label indices of ``scheme`` (a LabelScheme or a shipped scheme's name)
    that show it: a garment layer its class (a dress shows as upper and as skirt), the body
    the skin labels."""
    if not isinstance(scheme, LabelScheme):
        scheme = load_scheme(scheme)
    out = {BODY_LAYER: tuple(int(i) for i in scheme.indices("skin"))}
    out.update({c: tuple(int(i) for i in scheme.indices(c)) for c in GARMENT_CLASSES})
    return out

