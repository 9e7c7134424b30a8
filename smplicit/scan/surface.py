"""After the codes: an optional non-rigid step onto the scan, and the distances reported.

The model's surface alone does not reach the millimetre on a garment it never saw.
``surface_step`` moves the posed mesh's vertices onto the scan: each iteration, every vertex
takes the mean offset, along the normals, of the garment's scan points near it (within
``reach``, its ``neighbours`` nearest, weighted by a Gaussian of their distance); the
offsets are smoothed over the mesh weighted by that support (so vertices without scan
points near them, in holes or never seen, follow their neighbours), clipped to
``max_step`` and applied, the total clipped to ``max_total``.
Moving along the normals only keeps the vertices' spacing, but cannot reach scan points
beyond the mesh's rim (a hem fitted 5 cm short): with ``stretch`` each such point also pulls
its nearest vertex towards it in 3D, the pulls smoothed over the mesh so that the rim and
its neighbours move together (then the total is clipped to ``stretch_total``).

Distances are always reported both ways, from the codes' mesh and after the step, so that
one is never taken for the other (``scan.fit.GarmentResult``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from smplicit.core.meshing import vertex_adjacency
from smplicit.geometry.layers import vertex_normals
from smplicit.geometry.surfaces import point_to_surface_mm, sample_surface
from smplicit.scan.targets import GarmentPoints


@dataclass(frozen=True)
class SurfaceStepConfig:
    """The non-rigid step of the posed garment meshes onto the scan."""

    enabled: bool = True
    """Run it (the distances of the codes' meshes are reported either way)."""
    iterations: int = 8
    """Pull-and-smooth rounds."""
    neighbours: int = 8
    """Scan points averaged per vertex (its nearest ones within ``reach``)."""
    reach: float = 0.02
    """Metres: scan points farther from a vertex do not pull it."""
    sigma: float = 0.004
    """Metres: a scan point's pull is weighted by a Gaussian of its distance with this
    spread (at least the scan's point spacing); a vertex whose weights sum to less than one
    takes its neighbours' offsets in that proportion."""
    smoothing: int = 4
    """Laplacian smoothing passes of the offsets per round."""
    max_step: float = 0.005
    """Largest move of a vertex per round, metres."""
    max_total: float = 0.03
    """Largest total move of a vertex, metres."""
    stretch: bool = True
    """Also pull the mesh over scan points it does not reach (a hem or a sleeve fitted too
    short): each scan point farther than ``uncovered`` from every vertex pulls its nearest
    vertex towards it, in 3D; those pulls are smoothed over the mesh (``stretch_smoothing``
    passes) so that the rim's neighbours follow, and clipped to ``stretch_step`` a round."""
    uncovered: float = 0.004
    """Metres: a scan point this far from every vertex is not covered by the mesh. Under
    half the edge of a 128 mesh (8.9 mm mean on a fitted top), so points between vertices
    pull too, from all sides alike."""
    stretch_step: float = 0.01
    """Largest stretch of a vertex per round, metres."""
    stretch_smoothing: int = 8
    """Smoothing passes of the stretch per round."""
    stretch_total: float = 0.1
    """Largest total move of a vertex when stretching, metres (``max_total`` otherwise)."""


def _mean_operator(num_vertices: int, faces: np.ndarray) -> sparse.csr_matrix:
    """Row-normalised adjacency (each vertex and its neighbours, equally weighted)."""
    adj = vertex_adjacency(num_vertices, faces) + sparse.identity(num_vertices, format="csr")
    degree = np.asarray(adj.sum(axis=1)).ravel()
    return sparse.diags(1.0 / np.maximum(degree, 1.0)) @ adj


def surface_step(vertices: np.ndarray, faces: np.ndarray, garment: GarmentPoints,
                 cfg: SurfaceStepConfig) -> np.ndarray:
    """Move posed garment vertices (V, 3) world metres, faces (F, 3), onto the garment's
    scan points (see the module doc). Returns (V, 3) float32."""
    v0 = np.asarray(vertices, np.float64)
    if len(v0) == 0 or not cfg.enabled:
        return v0.astype(np.float32)
    mean = _mean_operator(len(v0), faces)
    v = v0.copy()
    k = min(cfg.neighbours, len(garment.points))
    sigma = max(cfg.sigma, garment.spacing)
    for _ in range(cfg.iterations):
        n = vertex_normals(v, faces)
        d, idx = garment.tree.query(v, k=k, distance_upper_bound=cfg.reach, workers=1)
        d, idx = d.reshape(len(v), k), idx.reshape(len(v), k)
        near = np.isfinite(d)
        safe = np.minimum(idx, len(garment.points) - 1)
        diff = garment.points[safe] - v[:, None]  # (V, k, 3)
        # Half along the vertex's normal, half along the point's (sign-aligned): on a curved
        # surface the first is biased inward by the tangential distance^2 / 2 radius and the
        # second outward by as much.
        n_p = garment.normals[safe]
        n_p = n_p * np.sign(np.einsum("vkj,vj->vk", n_p, n))[..., None]
        along = 0.5 * (np.einsum("vkj,vj->vk", diff, n) + np.einsum("vkj,vkj->vk", diff, n_p))
        # Gaussian weights in the distance: far neighbours (across a hole's rim) count little.
        w = np.where(near, np.exp(-0.5 * (np.where(near, d, 0.0) / sigma) ** 2), 0.0)
        support = w.sum(1)
        offset = (w * np.where(near, along, 0.0)).sum(1) / np.maximum(support, 1e-12)
        weight = np.minimum(support, 1.0)
        # Smooth the offsets weighted by support: unsupported vertices take their neighbours'.
        num, den = offset * weight, weight
        for _ in range(cfg.smoothing):
            num, den = mean @ num, mean @ den
        offset = np.where(den > 1e-9, num / np.maximum(den, 1e-9), 0.0)
        v = v + np.clip(offset, -cfg.max_step, cfg.max_step)[:, None] * n
        if cfg.stretch:
            v = v + _stretch(v, garment, mean, cfg)
        moved = v - v0
        length = np.linalg.norm(moved, axis=1, keepdims=True)
        total = cfg.stretch_total if cfg.stretch else cfg.max_total
        v = v0 + moved * np.minimum(1.0, total / np.maximum(length, 1e-12))
    return v.astype(np.float32)


def _stretch(v: np.ndarray, garment: GarmentPoints, mean: sparse.csr_matrix,
             cfg: SurfaceStepConfig) -> np.ndarray:
    """(V, 3) moves of the vertices (V, 3) towards the scan points no vertex reaches."""
    d, nearest = cKDTree(v).query(garment.points, workers=1)
    far = d > cfg.uncovered
    if not far.any():
        return np.zeros_like(v)
    pull = np.zeros_like(v)
    np.add.at(pull, nearest[far], garment.points[far] - v[nearest[far]])
    count = np.bincount(nearest[far], minlength=len(v)).astype(np.float64)
    num = pull / np.maximum(count, 1.0)[:, None]  # each pulled vertex: its points' mean
    den = np.minimum(count, 1.0)[:, None]
    for _ in range(cfg.stretch_smoothing):
        num, den = mean @ num, mean @ den
    # A vertex far from every pulled one (little support after smoothing) moves less.
    move = np.where(den > 1e-9, num / np.maximum(den, 1e-9), 0.0) * np.minimum(den * 4, 1.0)
    length = np.linalg.norm(move, axis=1, keepdims=True)
    return move * np.minimum(1.0, cfg.stretch_step / np.maximum(length, 1e-12))


def scan_to_mesh_mm(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> float:
    """Mean distance (mm) from scan points (N, 3) to a mesh (V, 3), (F, 3); nan without faces."""
    if len(faces) == 0 or len(points) == 0:
        return float("nan")
    return float(point_to_surface_mm(points, vertices, faces).mean())


def mesh_to_scan_mm(vertices: np.ndarray, faces: np.ndarray, garment: GarmentPoints,
                    n: int = 20_000, seed: int = 0) -> float:
    """Mean distance (mm) from points sampled on a mesh to the nearest scan point of the
    garment (the reverse direction; holes and unseen insides count against it)."""
    if len(faces) == 0:
        return float("nan")
    samples = sample_surface(vertices, faces, n, seed)
    d, _ = garment.tree.query(samples, workers=1)
    return float(d.mean() * 1000)
