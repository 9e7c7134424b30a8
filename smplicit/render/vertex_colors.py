"""Per-vertex colours of the layered meshes, sampled from the input photo.

For every layer of every person in one image (``layered``: ``{person id: {layer: (vertices
(V, 3) float32 world metres, faces (F, 3) int)}}``, the ``layered_meshes`` format of
``stages.mesh_export``), each vertex that the camera sees takes the colour of the image
where it projects; the others are filled from the visible ones along the mesh.

1. *Visible* = in front of the camera and inside the image, facing it (``backface``), and
   not hidden by any surface of any layer of any person in the image:
   - ``visibility="zbuffer"`` (default): one exact index/depth pass of all layers
     (``render_index``, a ray through each pixel centre); a vertex is visible when its pixel
     and every pixel within ``edge_erosion_px`` (a square) shows its own layer, at the
     vertex's depth (``depth_tolerance_m`` plus half a pixel's depth change
     along the surface's slope; this only rejects folds of the same mesh in front of it).
   - ``visibility="raycast"``: one ray from the camera centre to each vertex; hidden when it
     hits anything more than ``depth_tolerance_m`` before the vertex (the literal reference;
     its silhouette erosion still takes the index pass).
   With a parse ``label_map``, a visible vertex whose pixel is not labelled as its layer's
   class (``layer_labels``; eroded by ``edge_erosion_px`` too) counts as hidden: a fit a few
   pixels off would otherwise paint skin onto a sleeve.
2. *Sampling*: per-channel median of ``(2 footprint_px + 1)^2`` bilinear taps spaced one
   camera pixel apart around the projected point (``footprint_px = 0``: one bilinear tap).
   Keep ``footprint_px < edge_erosion_px``: the median then outvotes the taps that reach
   the mixed pixels along the region's edge.
3. *Fill*: each hidden vertex takes the colour of its nearest visible vertex along the mesh
   (multi-source Dijkstra over edge lengths), then ``smooth_iterations`` rounds of
   neighbour averaging smooth the hidden vertices (visible ones stay as sampled). A layer
   with fewer than ``min_visible_vertices`` visible vertices gets the median image colour of
   its class's labelled pixels of its person, else ``default_color``; the body is then left
   uncoloured (absent from ``colors``). ``records`` says which happened, per layer.

Image size: the image may be the camera's size, or a uniform scale of it (the pipeline
works at a capped resolution): a point at camera pixel (u, v) is read at (u * sx, v * sy),
sx = image width / camera width (pixel edges scale, as ``Camera.resized``). The label map
and the person regions must be the camera's size or the image's.

Colours are sRGB uint8; medians, bilinear taps and averages are taken on sRGB values.
Everything is deterministic (numpy, scipy, open3d ray casting). Not differentiable.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import dijkstra

from smplicit.camera import Camera
from smplicit.clusters import GARMENT_CLASSES
from smplicit.formats.label_maps import LabelScheme, load_scheme
from smplicit.layers import vertex_normals
from smplicit.meshing import vertex_adjacency
from smplicit.render.render import render_index
from smplicit.render.scene import RenderMesh

__all__ = [
    "BACKFACE_RULES", "BODY_LAYER", "COLOR_LAYERS", "FILL_METHODS", "VISIBILITY_METHODS",
    "LayerColorRecord", "VertexColorConfig", "VertexColoring", "fill_hidden",
    "layer_label_ids", "sample_image", "sample_vertex_colors", "visible_vertices",
]

BODY_LAYER = "body"
COLOR_LAYERS: tuple[str, ...] = (BODY_LAYER, *GARMENT_CLASSES)
"""Layers this module knows, in the order of ``stages.mesh_export.LAYERS``."""
VISIBILITY_METHODS = ("zbuffer", "raycast")
BACKFACE_RULES = ("auto", "cull", "two_sided")
FILL_METHODS = ("none", "nearest", "class_median", "default", "uncoloured", "empty")
"""``records[p][layer].fill``: every vertex visible; hidden ones from the nearest visible;
nothing visible and the class's labelled pixels' median; nothing visible, default colour;
body with nothing visible, left out; a layer without faces (default colour)."""


@dataclass(frozen=True)
class VertexColorConfig:
    """Configures ``sample_vertex_colors``."""

    visibility: str = "zbuffer"
    """"zbuffer" (one index pass of all layers) or "raycast" (one ray per vertex, the
    reference). zbuffer: the edge erosion comes free with it; raycast needs the index pass
    for that too and took 1.5-2x as long (200k vertices, 512-2048 px wide;
    ``python tests/test_vertex_colors.py``)."""
    footprint_px: int = 1
    """Median over (2r+1)^2 bilinear taps, one camera pixel apart; 0 = one bilinear tap."""
    edge_erosion_px: int = 2
    """Vertices within this many camera pixels of their layer's rendered region's edge (and
    of their class's labelled region's edge) are not sampled. 2: pixels an edge crosses mix
    both sides and a bilinear tap reads one pixel further, so 1 still bled (tests)."""
    depth_tolerance_m: float = 0.002
    """A surface more than this in front of a vertex hides it, metres; under the 3 mm layer
    clearance of mesh_layers, so a garment hides the body right under it."""
    min_facing_cos: float = 0.1
    """Vertices seen at a more grazing angle (|cos| of normal vs line of sight) are not
    sampled: their pixel mixes the surface with what lies beyond its silhouette."""
    backface: str = "auto"
    """"cull": skip vertices whose normal faces away; "two_sided": use |cos| (open garment
    sheets have no reliable outside); "auto": cull on closed meshes, two-sided on open."""
    smooth_iterations: int = 10
    """Rounds of neighbour averaging of the filled (hidden) vertices after the nearest fill."""
    min_visible_vertices: int = 10
    """A layer with fewer visible vertices is coloured as if none were visible."""
    default_color: tuple[int, int, int] = (128, 128, 128)
    """sRGB of a garment layer with nothing visible and no labelled pixels: neutral grey."""

    def __post_init__(self) -> None:
        if self.visibility not in VISIBILITY_METHODS:
            raise ValueError(f"VertexColorConfig.visibility: expected one of "
                             f"{VISIBILITY_METHODS}, got {self.visibility!r}")
        if self.backface not in BACKFACE_RULES:
            raise ValueError(f"VertexColorConfig.backface: expected one of {BACKFACE_RULES}, "
                             f"got {self.backface!r}")
        for name in ("footprint_px", "edge_erosion_px", "smooth_iterations",
                     "min_visible_vertices"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(f"VertexColorConfig.{name}: expected an integer >= 0, "
                                 f"got {value!r}")
        if not (np.isfinite(self.depth_tolerance_m) and self.depth_tolerance_m >= 0):
            raise ValueError(f"VertexColorConfig.depth_tolerance_m: expected >= 0 metres, "
                             f"got {self.depth_tolerance_m!r}")
        if not 0.0 <= self.min_facing_cos < 1.0:
            raise ValueError(f"VertexColorConfig.min_facing_cos: expected [0, 1), "
                             f"got {self.min_facing_cos!r}")
        color = np.asarray(self.default_color)
        if color.shape != (3,) or not np.all((color >= 0) & (color <= 255)):
            raise ValueError(f"VertexColorConfig.default_color: expected 3 integers 0..255, "
                             f"got {self.default_color!r}")


@dataclass(frozen=True)
class LayerColorRecord:
    """How one layer was coloured."""

    vertices: int
    """V, the layer's vertex count."""
    visible: int
    """Vertices sampled from the image."""
    fill: str
    """One of ``FILL_METHODS``."""
    median_color: tuple[int, int, int] | None
    """sRGB median of the layer's final colours; None when left uncoloured."""

    @property
    def visible_fraction(self) -> float:
        return self.visible / self.vertices if self.vertices else 0.0


@dataclass(frozen=True, eq=False)
class VertexColoring:
    """Result of ``sample_vertex_colors``."""

    colors: dict[int, dict[str, np.ndarray]]
    """person id -> layer -> (V, 3) uint8 sRGB per vertex; an uncoloured body is absent."""
    records: dict[int, dict[str, LayerColorRecord]]
    """person id -> layer -> how it was coloured (every input layer)."""
    visibility: str
    """The visibility method used."""

    def records_json(self) -> dict[str, Any]:
        """Plain JSON-able records: {str(person): {layer: {..., visible_fraction}}}."""
        return {str(p): {la: {**asdict(r), "visible_fraction": round(r.visible_fraction, 6)}
                         for la, r in layers.items()} for p, layers in self.records.items()}


@dataclass(eq=False)
class _Layer:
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


# -- input checks ------------------------------------------------------------------------------
def _check_layered(layered: Any) -> list[_Layer]:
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
            out.append(_Layer(int(person), name, verts.astype(np.float32),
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


def _check_image(image: Any, camera: Camera) -> tuple[np.ndarray, tuple[float, float]]:
    if not isinstance(camera, Camera):
        raise TypeError(f"camera: expected a smplicit.camera.Camera, got "
                        f"{type(camera).__name__}")
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8 sRGB, got {image.dtype} "
                         f"{image.shape}")
    return image, _frame_scale(image.shape, camera, "image")


def _check_plane(array: Any, name: str, camera: Camera, image_shape: tuple[int, ...],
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


# -- geometry ----------------------------------------------------------------------------------
def _is_closed(faces: np.ndarray) -> bool:
    """Every edge shared by exactly two faces (a closed surface: normals have an outside)."""
    if len(faces) == 0:
        return False
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # (3F, 2)
    keys = np.sort(edges.min(1) * (int(faces.max()) + 1) + edges.max(1))  # one int per edge
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1], True])  # run boundaries
    return bool(np.all(np.diff(starts) == 2))


def _project(layer: _Layer, camera: Camera, cfg: VertexColorConfig) -> None:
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


def _scene_meshes(layers: list[_Layer]) -> list[RenderMesh]:
    meshes = []
    for layer in layers:
        if len(layer.faces) and len(layer.vertices) >= 3:
            layer.mesh_index = len(meshes)
            meshes.append(RenderMesh(f"p{layer.person}/{layer.name}", layer.vertices,
                                     layer.faces))
    return meshes


def _window(layers: list[_Layer], camera: Camera, pad: int) -> tuple[int, int, int, int]:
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


def _slope_slack(layer: _Layer, camera: Camera, cfg: VertexColorConfig) -> np.ndarray:
    """(V,) metres: depth change along the surface over half a pixel, at the vertex's slope."""
    cos = np.maximum(np.abs(layer.cos), max(cfg.min_facing_cos, 1e-3))
    tan = np.sqrt(1.0 - cos**2) / cos
    pixel_m = layer.depth / min(camera.fx, camera.fy)  # one pixel's footprint at the vertex
    return 0.5 * pixel_m * tan


def _visible_zbuffer(layers: list[_Layer], index, camera: Camera,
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


def _visible_raycast(layers: list[_Layer], index, camera: Camera,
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


def _restrict_to_labels(layers: list[_Layer], label_map: np.ndarray,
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


# -- sampling and filling ----------------------------------------------------------------------
def sample_image(image: np.ndarray, uv: np.ndarray, scale: tuple[float, float] = (1.0, 1.0),
                 footprint_px: int = 0) -> np.ndarray:
    """Colours of ``image`` (H, W, 3) uint8 at camera pixels ``uv`` (N, 2) (u along columns;
    pixel (i, j) spans u in [j, j+1)), read at (u * sx, v * sy) of the image.

    Per-channel median of (2r+1)^2 bilinear taps, r = ``footprint_px``, spaced one camera
    pixel apart around each point (taps past the border clamp to it). Returns (N, 3) float64
    sRGB in [0, 255].
    """
    image = np.asarray(image)
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    height, width = image.shape[:2]
    offsets = np.arange(-footprint_px, footprint_px + 1, dtype=np.float64)
    taps = []
    for dv in offsets:
        for du in offsets:
            # image coordinates with pixel centres on integers, for bilinear weights
            x = np.clip((uv[:, 0] + du) * scale[0] - 0.5, 0.0, width - 1.0)
            y = np.clip((uv[:, 1] + dv) * scale[1] - 0.5, 0.0, height - 1.0)
            x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
            x1, y1 = np.minimum(x0 + 1, width - 1), np.minimum(y0 + 1, height - 1)
            wx, wy = (x - x0)[:, None], (y - y0)[:, None]
            top = (1 - wx) * image[y0, x0] + wx * image[y0, x1]
            bottom = (1 - wx) * image[y1, x0] + wx * image[y1, x1]
            taps.append((1 - wy) * top + wy * bottom)  # (N, 3)
    return taps[0] if len(taps) == 1 else np.median(np.stack(taps), axis=0)


def fill_hidden(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray,
                known: np.ndarray, smooth_iterations: int) -> np.ndarray:
    """Colours for the vertices that are not ``known``.

    vertices (V, 3) float, faces (F, 3) int, colors (V, 3) float (read where ``known``),
    known (V,) bool with at least one True. Each unknown vertex takes the colour of its
    nearest known vertex along the mesh edges (Dijkstra over edge lengths); vertices that no
    known vertex reaches (another component) take the known vertices' median. Then
    ``smooth_iterations`` rounds of averaging over edge neighbours, unknown vertices only.
    Returns (V, 3) float64; known vertices keep their colours.
    """
    num = len(vertices)
    known = np.asarray(known, bool)
    out = np.asarray(colors, np.float64).copy()
    if known.all() or num == 0:
        return out
    adj = vertex_adjacency(num, np.asarray(faces)).tocoo()
    lengths = np.linalg.norm(vertices[adj.row] - vertices[adj.col], axis=1) + 1e-9  # > 0:
    graph = sparse.csr_matrix((lengths, (adj.row, adj.col)), (num, num))  # zero = no edge
    _, _, source = dijkstra(graph, directed=False, indices=np.flatnonzero(known),
                            min_only=True, return_predecessors=True)
    reached = source >= 0
    out[reached & ~known] = out[source[reached & ~known]]
    out[~reached] = np.median(out[known], axis=0)
    adj = adj.tocsr()
    degree = np.asarray(adj.sum(1)).ravel()
    free = ~known & (degree > 0)
    for _ in range(smooth_iterations):
        mean = (adj @ out) / np.maximum(degree, 1)[:, None]
        out[free] = mean[free]
    return out


def _person_pixels(index, person_of_mesh: np.ndarray, person: int) -> np.ndarray:
    return (index.mesh_index >= 0) & (person_of_mesh[index.mesh_index] == person)


def _resample_nearest(plane: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) array read at the pixel centres of an (h, w) grid over the same picture."""
    if plane.shape == shape:
        return plane
    rows = ((np.arange(shape[0]) + 0.5) * plane.shape[0] / shape[0]).astype(int)
    cols = ((np.arange(shape[1]) + 0.5) * plane.shape[1] / shape[1]).astype(int)
    return plane[np.minimum(rows, plane.shape[0] - 1)][:, np.minimum(cols, plane.shape[1] - 1)]


def _visibility(layers: list[_Layer], camera: Camera, cfg: VertexColorConfig):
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
        raise TypeError(f"camera: expected a smplicit.camera.Camera, got "
                        f"{type(camera).__name__}")
    layers = _check_layered(layered)
    _visibility(layers, camera, cfg)
    out: dict[int, dict[str, np.ndarray]] = {}
    for layer in layers:
        out.setdefault(layer.person, {})[layer.name] = layer.visible
    return out


def sample_vertex_colors(
    layered: Mapping[int, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    image: np.ndarray,
    camera: Camera,
    cfg: VertexColorConfig | None = None,
    label_map: np.ndarray | None = None,
    layer_labels: Mapping[str, Sequence[int]] | None = None,
    person_regions: Mapping[int, np.ndarray] | None = None,
) -> VertexColoring:
    """Colour every layer of every person from the photo (see the module docstring).

    layered: person id -> layer (``COLOR_LAYERS``) -> (vertices (V, 3) float world metres,
        faces (F, 3) int); all people of the image (each hides the others).
    image: (H, W, 3) uint8 sRGB, the camera's size or a uniform scale of it.
    camera: the camera the layers are posed for.
    label_map: optional (H, W) int parse labels, the camera's or the image's size; a visible
        vertex on a pixel not of its layer's labels counts as hidden.
    layer_labels: layer -> label indices of ``label_map`` (``layer_label_ids(scheme)``;
        default the ``cihp`` scheme's); must cover every layer given.
    person_regions: optional person id -> (H, W) bool pixels of that person (person_masks
        ``owned``), camera or image size: where a layer with nothing visible looks for its
        class's pixels. Default: the pixels where the re-rendered person is nearest.

    Raises ValueError naming the argument for a wrong image or label-map shape, mismatched
    layer arrays, an unknown layer or a layer missing from ``layer_labels``; TypeError for
    a camera that is not a Camera or ``layered`` that is not nested mappings.
    """
    cfg = cfg or VertexColorConfig()
    image, image_scale = _check_image(image, camera)
    layers = _check_layered(layered)
    label_scale = (1.0, 1.0)
    if label_map is not None:
        label_map, label_scale = _check_plane(label_map, "label_map", camera, image.shape,
                                              "int")
        layer_labels = layer_label_ids() if layer_labels is None else layer_labels
        missing = sorted({la.name for la in layers} - set(layer_labels))
        if missing:
            raise ValueError(f"layer_labels: no label indices for layer(s) {missing}; given "
                             f"for {sorted(layer_labels)}")
    regions_in = {}
    for person, region in (person_regions or {}).items():
        regions_in[int(person)] = _check_plane(region, f"person_regions[{person}]", camera,
                                               image.shape, "bool")[0]

    # 1. visibility: projection, facing, the depth test against every layer, the labels
    meshes, index = _visibility(layers, camera, cfg)
    class_regions = {}
    if label_map is not None:
        class_regions = _restrict_to_labels(layers, label_map, label_scale, layer_labels, cfg)

    # 2.-3. sampling, then the fill
    colors: dict[int, dict[str, np.ndarray]] = {}
    records: dict[int, dict[str, LayerColorRecord]] = {}
    person_of_mesh = np.array([la.person for la in layers if la.mesh_index >= 0] + [-1])
    default = np.asarray(cfg.default_color, np.float64)
    for layer in layers:
        num = len(layer.vertices)
        visible = layer.visible
        out = np.zeros((num, 3), np.float64)
        if layer.mesh_index < 0:
            fill = "empty"
            out[:] = default
        elif visible.sum() >= max(cfg.min_visible_vertices, 1):
            out[visible] = sample_image(image, layer.uv[visible], image_scale, cfg.footprint_px)
            fill = "none" if visible.all() else "nearest"
            out = fill_hidden(layer.vertices.astype(np.float64), layer.faces, out, visible,
                              cfg.smooth_iterations)
        else:
            visible = np.zeros(num, bool)
            fill, median = "default", None
            if label_map is not None and layer.name != BODY_LAYER:
                region = regions_in.get(layer.person)
                if region is None:
                    if index is None:  # raycast without erosion: no index pass yet
                        index = render_index(meshes, camera)
                    region = _person_pixels(index, person_of_mesh, layer.person)
                median = _class_median(image, camera, class_regions[layer.name], region)
            if median is not None:
                fill, out[:] = "class_median", median
            elif layer.name == BODY_LAYER:
                fill = "uncoloured"
            else:
                out[:] = default
        final = np.clip(np.round(out), 0, 255).astype(np.uint8)
        median_color = None
        if fill != "uncoloured":
            colors.setdefault(layer.person, {})[layer.name] = final
            median_color = tuple(int(c) for c in np.median(final, axis=0)) if num else None
        records.setdefault(layer.person, {})[layer.name] = LayerColorRecord(
            num, int(visible.sum()), fill, median_color)
    return VertexColoring(colors, records, cfg.visibility)


def _class_median(image: np.ndarray, camera: Camera, class_region: np.ndarray,
                  person_region: np.ndarray) -> np.ndarray | None:
    """(3,) median image colour of the pixels of ``class_region`` (label-map frame) that lie
    in ``person_region`` (camera or image frame); None if there are none."""
    mask = class_region & _resample_nearest(person_region, class_region.shape)
    if not mask.any():
        return None
    rows, cols = np.nonzero(mask)
    sx, sy = class_region.shape[1] / camera.width, class_region.shape[0] / camera.height
    uv = np.stack([(cols + 0.5) / sx, (rows + 0.5) / sy], 1)  # label pixel centres, camera px
    image_scale = (image.shape[1] / camera.width, image.shape[0] / camera.height)
    return np.median(sample_image(image, uv, image_scale, 0), axis=0)
