"""Move posed garment meshes so that their visible outlines sit on their pixels.

The garment codes (paper Eq. 2) make only shapes the model knows, posed on a body that is
still a few pixels off (``stages.body_refinement``): what is left after the fit is mostly a
band of one to three pixels along each garment's outline. This step, run on the posed,
layered meshes, moves each garment's outline onto the outline of its segmentation and carries
the move smoothly into the rest of the mesh. It moves vertices across the camera's view only
(their depth is kept), a few pixels at most, so it cannot invent a garment the codes did not
give; what it changes is recorded (``OutlineStats``).

One round (``OutlineConfig.rounds`` of them):

1. The whole scene (every mesh passed: bodies and garments of all people) is ray cast with the
   camera (``smplicit.render.render_index``), through the pixels around the moved garments:
   M, the pixels where a garment is the nearest surface.
2. Outline vertices of a garment: vertices projecting within ``near_px`` of M's outline where,
   a pixel inside, M is the garment and, 1.5 pixels outside, the ray sees the background or a
   surface at least ``depth_margin`` behind the vertex. That is the garment's own edge (over
   the background, over the body, a coat's edge over the shirt), not where something in front
   of it ends (a hand over a shirt): there the garment's extent is not seen.
3. Each outline vertex steps along the outline's outward normal by minus the signed distance of
   its position to the garment's positive pixels: outwards where the garment should reach
   further, inwards where it covers negative pixels; never inwards from an unknown pixel (one
   that may hide the garment: another person's, a coat over a T-shirt); at most
   ``max_step_px``.
4. The displacement d (V, 2) of every vertex minimises
   ``sum_outline (n_i . d_i - step_i)^2 + anchor sum_i |d_i|^2
   + smoothness sum_edges |d_i - d_j|^2`` (n_i the outline's normal; a sparse SPD system,
   ``cg_iterations`` of Jacobi-preconditioned conjugate gradients). An outline vertex is held
   only across its outline, free to slide along it, and the interior follows: a garment posed
   two pixels off moves as a whole.
5. In camera coordinates, x += d_u z / fx and y += d_v z / fy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.ndimage import gaussian_filter, map_coordinates
from scipy.sparse.linalg import cg

from smplicit.core.meshing import vertex_adjacency
from smplicit.geometry.camera import Camera
from smplicit.geometry.image_ops import distance_to_zero

__all__ = ["OutlineConfig", "OutlineStats", "OutlineTarget", "refine_outlines",
           "signed_distance"]


@dataclass(frozen=True)
class OutlineConfig:
    """Configures ``refine_outlines`` (``mesh_layers.outline`` in the pipeline)."""

    rounds: int = 2
    """Render-and-move rounds; 0 turns the step off."""
    max_step_px: float = 3.0
    """Largest step of an outline vertex in one round, pixels."""
    smoothness: float = 4.0
    """Weight of the edge term (how far into the mesh an outline's step is carried)."""
    anchor: float = 1e-3
    """Weight pulling every vertex's displacement towards zero (relative to an outline
    vertex's weight 1)."""
    near_px: float = 1.0
    """A vertex within this distance of its garment's visible outline may be an outline vertex,
    pixels."""
    depth_margin: float = 0.002
    """The surface seen just outside an outline must be this much behind the vertex (metres)
    for the outline to be the garment's own edge; garments lie 3 mm apart
    (``mesh_layers.clearance_mm``)."""
    cg_iterations: int = 80
    """Conjugate-gradient iterations of the displacement solve."""

    def check(self) -> None:
        """Raise ValueError naming the first out-of-range field."""
        for name in ("rounds", "cg_iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"outline.{name}: expected an integer >= 0, got {value!r}")
        for name in ("max_step_px", "smoothness", "near_px", "depth_margin", "anchor"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"outline.{name}: expected a number >= 0, got {value!r}")
        if self.anchor <= 0:
            raise ValueError(f"outline.anchor: expected > 0 (the solve needs it), got "
                             f"{self.anchor!r}")


@dataclass(frozen=True)
class OutlineTarget:
    """The pixels one garment mesh is moved to (arrays (H, W) bool; pixels in neither are
    unknown)."""

    positive: np.ndarray
    """The garment's pixels."""
    negative: np.ndarray
    """Pixels where it is not: background, the person's other classes."""


@dataclass
class OutlineStats:
    """What ``refine_outlines`` did to one garment mesh."""

    outline_vertices: list[int] = field(default_factory=list)
    """Per round, how many vertices were outline vertices."""
    mean_step_px: list[float] = field(default_factory=list)
    """Per round, the mean |step| of those, pixels."""
    max_shift_px: float = 0.0
    """Largest total move of a vertex across the view, pixels (at the vertex's depth)."""
    first_steps: np.ndarray | None = None
    """(N, 3) float32 (u, v, step px) of the first round's outline vertices, for debug
    pictures (not in ``to_dict``)."""

    def to_dict(self) -> dict:
        return {"outline_vertices": self.outline_vertices,
                "mean_step_px": [round(s, 4) for s in self.mean_step_px],
                "max_shift_px": round(self.max_shift_px, 4)}


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) float64 distance in pixels to the outline of ``mask`` (H, W) bool: negative
    inside, positive outside, about 0 half way between a mask pixel and its outside
    neighbour."""
    if not mask.any():
        return np.full(mask.shape, np.inf)
    if mask.all():
        return np.full(mask.shape, -np.inf)
    return np.where(mask, 0.5 - distance_to_zero(mask), distance_to_zero(~mask) - 0.5)


def _sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear ``image`` (H, W) at pixel positions uv (N, 2) (centres at j + .5, i + .5)."""
    return map_coordinates(image, [uv[:, 1] - 0.5, uv[:, 0] - 0.5], order=1, mode="nearest")


def _pixel(uv: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    i = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, shape[0] - 1)
    j = np.clip(np.floor(uv[:, 0]).astype(np.int64), 0, shape[1] - 1)
    return i, j


def _laplacian(num_verts: int, faces: np.ndarray) -> sparse.csr_matrix:
    adj = vertex_adjacency(num_verts, faces).astype(np.float64)
    return (sparse.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()


def _steps(cam_points: np.ndarray, camera: Camera, mesh_id: int, index: np.ndarray,
           depth: np.ndarray, target: OutlineTarget,
           cfg: OutlineConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(V,) bool outline vertices, (V, 2) outward normals, (V,) steps along them and (V, 2)
    the vertices' pixel positions, pixels (steps 2 and 3). The distance maps are computed in
    the crop that holds the garment's pixels, its target's and its vertices (``_crop``):
    the same values as over the whole image, at a fraction of the cost on a large one."""
    z = cam_points[:, 2]
    front = z > 1e-6
    uv = np.stack([camera.fx * cam_points[:, 0] / np.where(front, z, 1.0) + camera.cx,
                   camera.fy * cam_points[:, 1] / np.where(front, z, 1.0) + camera.cy], 1)
    own = index == mesh_id
    crop = _crop([own, target.positive], uv[front], index.shape, cfg)
    at = uv - np.array([crop[1].start, crop[0].start])  # positions in the crop
    psi = gaussian_filter(signed_distance(own[crop]), 0.7)  # smooth: stable normals
    grad_i, grad_j = np.gradient(psi)
    normal = np.stack([_sample(grad_j, at), _sample(grad_i, at)], 1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    inside = index[_pixel(uv - normal, index.shape)] == mesh_id
    out_i, out_j = _pixel(uv + 1.5 * normal, index.shape)
    beyond = index[out_i, out_j]
    own_edge = (beyond == -1) | ((beyond != mesh_id) & (depth[out_i, out_j] > z + cfg.depth_margin))
    outline = front & (np.abs(_sample(psi, at)) <= cfg.near_px) & inside & own_edge
    step = -_sample(signed_distance(target.positive[crop]), at)
    pi, pj = _pixel(uv, index.shape)
    unknown = ~target.positive[pi, pj] & ~target.negative[pi, pj]
    step = np.where(unknown & (step < 0), 0.0, step)
    step = np.clip(np.nan_to_num(step, posinf=0.0, neginf=0.0), -cfg.max_step_px, cfg.max_step_px)
    return outline, normal, np.where(outline, step, 0.0), uv


def _crop(masks: list[np.ndarray], uv: np.ndarray, shape: tuple[int, int],
          cfg: OutlineConfig) -> tuple[slice, slice]:
    """Rows and columns of the image (H, W) = ``shape`` around every pixel of ``masks`` and
    every position ``uv`` (N, 2), with room for the smoothing and the gradient: every value
    a caller samples there is the one the whole image would give."""
    rows, cols = [], []
    for mask in masks:
        r, c = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
        rows += [r.min(), r.max()] if len(r) else []
        cols += [c.min(), c.max()] if len(c) else []
    if len(uv):
        rows += [np.floor(uv[:, 1].min()), np.ceil(uv[:, 1].max())]
        cols += [np.floor(uv[:, 0].min()), np.ceil(uv[:, 0].max())]
    pad = int(np.ceil(cfg.max_step_px + cfg.near_px)) + 8
    top, bottom = (int(np.clip(v, 0, shape[0])) for v in (min(rows) - pad, max(rows) + pad + 1))
    left, right = (int(np.clip(v, 0, shape[1])) for v in (min(cols) - pad, max(cols) + pad + 1))
    return slice(top, bottom), slice(left, right)


def _window(cam_points: list[np.ndarray], camera: Camera,
            cfg: OutlineConfig) -> tuple[int, int, int, int] | None:
    """(top, bottom, left, right) pixels around the moved garments' vertices (camera frame,
    (V, 3) each), with room for the looks just outside an outline (``_steps``); None (the
    whole image) when a vertex is behind the camera. Only there does a round need rays."""
    points = np.concatenate(cam_points)
    if not len(points) or (points[:, 2] <= 1e-6).any():
        return None
    u = camera.fx * points[:, 0] / points[:, 2] + camera.cx
    v = camera.fy * points[:, 1] / points[:, 2] + camera.cy
    pad = int(np.ceil(cfg.near_px + cfg.max_step_px)) + 4
    return (int(np.floor(v.min())) - pad, int(np.ceil(v.max())) + pad + 1,
            int(np.floor(u.min())) - pad, int(np.ceil(u.max())) + pad + 1)


def _displacement(laplacian: sparse.csr_matrix, outline: np.ndarray, normals: np.ndarray,
                  steps: np.ndarray, cfg: OutlineConfig) -> np.ndarray:
    """(V, 2) pixels: step 4 of the module doc."""
    num_verts = laplacian.shape[0]
    smooth = cfg.anchor * sparse.identity(num_verts) + cfg.smoothness * laplacian
    # Unknowns (d_u of every vertex, then d_v); an outline vertex adds n n^T to its 2x2 block.
    nu, nv = outline * normals[:, 0], outline * normals[:, 1]
    system = sparse.bmat([[smooth + sparse.diags(nu * nu), sparse.diags(nu * nv)],
                          [sparse.diags(nu * nv), smooth + sparse.diags(nv * nv)]]).tocsr()
    jacobi = sparse.diags(1.0 / system.diagonal())
    rhs = np.concatenate([nu * steps, nv * steps])
    d = cg(system, rhs, M=jacobi, maxiter=max(cfg.cg_iterations, 1), rtol=1e-6)[0]
    return np.stack([d[:num_verts], d[num_verts:]], 1)


def refine_outlines(meshes: Sequence[tuple[np.ndarray, np.ndarray]],
                    targets: Sequence[OutlineTarget | None], camera: Camera,
                    cfg: OutlineConfig) -> tuple[list[np.ndarray], list[OutlineStats | None]]:
    """Move the meshes that have a target onto it (see the module doc).

    Args:
        meshes: every surface of the scene, [(vertices (V, 3) world metres, faces (F, 3))];
            all of them hide and show each other, only those with a target move.
        targets: one per mesh; None keeps the mesh (bodies). Masks are (camera.height,
            camera.width).
    Returns:
        the vertices (V, 3) float32 of every mesh (moved or not), and per mesh its
        ``OutlineStats`` (None where there was no target).
    """
    from smplicit.render import RenderMesh, render_index

    cfg.check()
    if len(targets) != len(meshes):
        raise ValueError(f"refine_outlines: {len(meshes)} meshes but {len(targets)} targets")
    shape = (camera.height, camera.width)
    for k, target in enumerate(targets):
        if target is not None and (target.positive.shape != shape
                                   or target.negative.shape != shape):
            raise ValueError(f"refine_outlines: target {k} masks are {target.positive.shape}, "
                             f"the camera renders {shape}")
    vertices = [np.asarray(v, np.float32) for v, _ in meshes]
    faces = [np.asarray(f, np.int64) for _, f in meshes]
    stats = [None if t is None else OutlineStats() for t in targets]
    moved = [k for k, t in enumerate(targets)
             if t is not None and t.positive.any() and len(faces[k])]
    start = [vertices[k].astype(np.float64) for k in range(len(meshes))]
    rot, trans = camera.R_array, camera.t_array
    laplacians = {k: _laplacian(len(vertices[k]), faces[k]) for k in moved} if cfg.rounds else {}
    for _ in range(cfg.rounds if moved else 0):
        drawn = [k for k in range(len(meshes)) if len(vertices[k]) >= 3 and len(faces[k])]
        cams = {k: vertices[k].astype(np.float64) @ rot.T + trans for k in moved}
        passed = render_index([RenderMesh(str(k), vertices[k], faces[k]) for k in drawn], camera,
                              window=_window(list(cams.values()), camera, cfg))
        index = np.where(passed.mesh_index >= 0, np.asarray(drawn)[passed.mesh_index], -1)
        new = {}
        for k in moved:
            if not (index == k).any():  # hidden: no outline to move
                stats[k].outline_vertices.append(0)
                stats[k].mean_step_px.append(0.0)
                continue
            cam_points = cams[k]
            outline, normals, steps, uv = _steps(cam_points, camera, k, index, passed.depth,
                                                 targets[k], cfg)
            stats[k].outline_vertices.append(int(outline.sum()))
            stats[k].mean_step_px.append(float(np.abs(steps[outline]).mean())
                                         if outline.any() else 0.0)
            if stats[k].first_steps is None:
                stats[k].first_steps = np.concatenate(
                    [uv[outline], steps[outline, None]], 1).astype(np.float32)
            if not outline.any():
                continue
            d = _displacement(laplacians[k], outline, normals, steps, cfg)
            z = cam_points[:, 2:3]
            cam_points[:, :2] += d * z / np.array([camera.fx, camera.fy])
            new[k] = ((cam_points - trans) @ rot).astype(np.float32)
        for k, v in new.items():
            vertices[k] = v
    for k in moved:
        before = start[k] @ rot.T + trans
        after = vertices[k].astype(np.float64) @ rot.T + trans
        shift = (after[:, :2] - before[:, :2]) / before[:, 2:3] * np.array([camera.fx, camera.fy])
        stats[k].max_shift_px = float(np.linalg.norm(shift, axis=1).max()) if len(shift) else 0.0
    return vertices, stats
