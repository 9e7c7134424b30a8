"""Which vertices the camera sees: projection and facing, the depth test against every layer
of every person (one index pass, or one ray per vertex), the erosion off each rendered and
labelled region's edge. Fills the ``SceneLayer``s in place."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from smplicit.geometry.camera import Camera
from smplicit.geometry.layers import vertex_normals
from smplicit.render.render import IndexPass, render_index
from smplicit.render.scene import RenderMesh
from smplicit.render.vertex_colors.config import VertexColorConfig
from smplicit.render.vertex_colors.inputs import SceneLayer, check_layered


def _is_closed(faces: np.ndarray) -> bool:
    """Every edge shared by exactly two faces (a closed surface: normals have an outside)."""
    if len(faces) == 0:
        return False
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # (3F, 2)
    keys = np.sort(edges.min(1) * (int(faces.max()) + 1) + edges.max(1))  # one int per edge
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1], True])  # run boundaries
    return bool(np.all(np.diff(starts) == 2))


def _project(layer: SceneLayer, camera: Camera, cfg: VertexColorConfig) -> None:
    """Fills uv, depth, cos and candidate (in front, inside the image, facing the camera)."""
    verts = layer.vertices.astype(np.float64)
    cam = verts @ camera.R_array.T + camera.t_array  # (V, 3) camera frame
    depth = cam[:, 2]
    safe = np.where(depth > 1e-9, depth, 1.0)
    uv = np.stack([camera.fx * cam[:, 0] / safe + camera.cx,
                   camera.fy * cam[:, 1] / safe + camera.cy], 1)  # (V, 2)
    to_cam = camera.center - verts  # (V, 3)
    to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-12)
    cos = np.zeros(len(verts))  # (V,); a layer without faces is never seen
    if len(layer.faces):
        cos = np.einsum("ij,ij->i", vertex_normals(verts, layer.faces), to_cam)
    rule = cfg.backface
    if rule == "auto":
        rule = "cull" if _is_closed(layer.faces) else "two_sided"
    facing = (cos if rule == "cull" else np.abs(cos)) >= max(cfg.min_facing_cos, 1e-6)
    inside = ((uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0)
              & (uv[:, 1] < camera.height))
    layer.uv, layer.depth, layer.cos = uv, depth, cos
    layer.candidate = (depth > 1e-6) & inside & facing


def _scene_meshes(layers: list[SceneLayer]) -> list[RenderMesh]:
    meshes = []
    for layer in layers:
        if len(layer.faces) and len(layer.vertices) >= 3:
            layer.mesh_index = len(meshes)
            meshes.append(RenderMesh(f"p{layer.person}/{layer.name}", layer.vertices,
                                     layer.faces))
    return meshes


def _window(layers: list[SceneLayer], camera: Camera, pad: int) -> tuple[int, int, int, int]:
    """(top, bottom, left, right) pixel box around every candidate vertex, padded."""
    uv = np.concatenate([la.uv[la.candidate] for la in layers if la.candidate is not None])
    if len(uv) == 0:
        return 0, 0, 0, 0
    left, top = np.floor(uv.min(0)).astype(int) - pad
    right, bottom = np.floor(uv.max(0)).astype(int) + pad + 1
    return (max(top, 0), min(bottom, camera.height), max(left, 0), min(right, camera.width))


def _interior(mesh_index: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool: pixels whose (2r+1)^2 square shows the same mesh as they do."""
    same = mesh_index >= 0
    if radius <= 0:
        return same
    padded = np.pad(mesh_index, radius, constant_values=-1)
    height, width = mesh_index.shape
    for di in range(-radius, radius + 1):
        for dj in range(-radius, radius + 1):
            shifted = padded[radius + di: radius + di + height, radius + dj: radius + dj + width]
            same &= shifted == mesh_index
    return same


def _slope_slack(layer: SceneLayer, camera: Camera, cfg: VertexColorConfig) -> np.ndarray:
    """(V,) metres: depth change along the surface over half a pixel, at the vertex's slope."""
    cos = np.maximum(np.abs(layer.cos), max(cfg.min_facing_cos, 1e-3))
    tan = np.sqrt(1.0 - cos**2) / cos
    pixel_m = layer.depth / min(camera.fx, camera.fy)  # one pixel's footprint at the vertex
    return 0.5 * pixel_m * tan


def _visible_zbuffer(layers: list[SceneLayer], index, camera: Camera,
                     cfg: VertexColorConfig) -> None:
    interior = _interior(index.mesh_index, cfg.edge_erosion_px)
    for layer in layers:
        if layer.mesh_index < 0:
            continue
        idx = np.flatnonzero(layer.candidate)
        col = np.floor(layer.uv[idx, 0]).astype(int)
        row = np.floor(layer.uv[idx, 1]).astype(int)
        own = (index.mesh_index[row, col] == layer.mesh_index) & interior[row, col]
        slack = cfg.depth_tolerance_m + _slope_slack(layer, camera, cfg)[idx]
        near = layer.depth[idx] - index.depth[row, col] <= slack
        layer.visible[idx[own & near]] = True


def _visible_raycast(layers: list[SceneLayer], index, camera: Camera,
                     cfg: VertexColorConfig) -> None:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for layer in layers:
        if layer.mesh_index >= 0:
            scene.add_triangles(o3d.core.Tensor(layer.vertices),
                                o3d.core.Tensor(layer.faces.astype(np.uint32)))
    interior = None if index is None else _interior(index.mesh_index, cfg.edge_erosion_px)
    origin = camera.center
    for layer in layers:
        if layer.mesh_index < 0:
            continue
        idx = np.flatnonzero(layer.candidate)
        dirs = layer.vertices[idx].astype(np.float64) - origin  # t = 1 at the vertex
        rays = np.empty((len(idx), 6), np.float32)
        rays[:, :3], rays[:, 3:] = origin, dirs
        t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
        length = np.linalg.norm(dirs, axis=1)
        keep = (1.0 - t_hit) * length <= cfg.depth_tolerance_m  # inf (no hit) keeps too
        if interior is not None:  # the silhouette erosion needs the region of the layer
            col = np.floor(layer.uv[idx, 0]).astype(int)
            row = np.floor(layer.uv[idx, 1]).astype(int)
            keep &= (index.mesh_index[row, col] == layer.mesh_index) & interior[row, col]
        layer.visible[idx[keep]] = True


def restrict_to_labels(layers: list[SceneLayer], label_map: np.ndarray,
                        scale: tuple[float, float], layer_labels: Mapping[str, Sequence[int]],
                        cfg: VertexColorConfig) -> dict[str, np.ndarray]:
    """Drops visible vertices on pixels not labelled as their layer's class; returns each
    layer's (H_l, W_l) bool labelled region (not eroded) for the fallback."""
    regions: dict[str, np.ndarray] = {}
    radius = round(cfg.edge_erosion_px * max(scale))
    for layer in layers:
        if layer.name not in regions:
            region = np.isin(label_map, np.asarray(layer_labels[layer.name], np.int64))
            regions[layer.name] = region
        if not layer.visible.any():
            continue
        allowed = regions[layer.name]
        if radius > 0:
            allowed = ndimage.binary_erosion(allowed, np.ones((2 * radius + 1,) * 2, bool),
                                             border_value=0)
        idx = np.flatnonzero(layer.visible)
        col = np.clip(np.floor(layer.uv[idx, 0] * scale[0]).astype(int), 0,
                      label_map.shape[1] - 1)
        row = np.clip(np.floor(layer.uv[idx, 1] * scale[1]).astype(int), 0,
                      label_map.shape[0] - 1)
        layer.visible[idx[~allowed[row, col]]] = False
    return regions


def layer_visibility(layers: list[SceneLayer], camera: Camera, cfg: VertexColorConfig):
    """Fills every layer's projection and ``visible`` (geometry only, no labels); returns
    (the scene's RenderMeshes, the index pass or None where none was needed)."""
    meshes = _scene_meshes(layers)
    for layer in layers:
        _project(layer, camera, cfg)
        layer.visible = np.zeros(len(layer.vertices), bool)
    index = None
    if meshes and (cfg.visibility == "zbuffer" or cfg.edge_erosion_px > 0):
        pad = cfg.edge_erosion_px + 2  # the erosion looks this far past the vertices
        index = render_index(meshes, camera, window=_window(layers, camera, pad))
    if meshes and cfg.visibility == "zbuffer":
        _visible_zbuffer(layers, index, camera, cfg)
    elif meshes:
        _visible_raycast(layers, index, camera, cfg)
    return meshes, index


def visible_vertices(
    layered: Mapping[int, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    camera: Camera,
    cfg: VertexColorConfig | None = None,
) -> dict[int, dict[str, np.ndarray]]:
    """person id -> layer -> (V,) bool: the vertices ``sample_vertex_colors`` would sample
    before the label-map restriction (in front, in the image, facing, not hidden by any
    layer of any person, off the layer's rendered edge). ``layered`` as there."""
    cfg = cfg or VertexColorConfig()
    if not isinstance(camera, Camera):
        raise TypeError(f"camera: expected a smplicit.geometry.camera.Camera, got "
                        f"{type(camera).__name__}")
    layers = check_layered(layered)
    layer_visibility(layers, camera, cfg)
    out: dict[int, dict[str, np.ndarray]] = {}
    for layer in layers:
        out.setdefault(layer.person, {})[layer.name] = layer.visible
    return out



@dataclass(eq=False)
class PersonPixels:
    """Where each person is nearest in the index pass of the scene's meshes; the pass is
    made on first use where the visibility needed none (raycast without erosion)."""

    meshes: list[RenderMesh]
    camera: Camera
    index: IndexPass | None
    person_of_mesh: np.ndarray
    """(M + 1,) int person id of each mesh of the index pass, then -1 for the background."""

    def __call__(self, person: int) -> np.ndarray:
        """(H, W) bool pixels of ``person``."""
        if self.index is None:
            self.index = render_index(self.meshes, self.camera)
        mesh_index = self.index.mesh_index
        return (mesh_index >= 0) & (self.person_of_mesh[mesh_index] == person)
