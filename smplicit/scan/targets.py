"""What a scan says about one garment's distance field: targets for ``scan.garment``.

The paper's scan term asks the decoder's distance at a query q (pulled back to the
cluster's canonical pose) to equal the unsigned distance from q to that garment's scan
points. A scan is not a surface, so three rules make that distance what it should be:

1. **Points as discs.** The distance to the nearest garment point p, with normal n, is
   taken to a disc of radius ``spacing`` around p in its tangent plane,
   ``sqrt(((q - p).n)^2 + max(0, |tangential| - spacing)^2)``: on the surface between two
   points it is ~0, not half their spacing.
2. **Nothing is known under another layer.** A query nearer to a point of a class that may
   lie over the garment (``COVERED_BY``: the pants' waistband under a top) than to the
   garment itself says nothing about the garment there: it is dropped.
3. **Holes are not empty space.** A query farther than the cut-off from the garment is a
   negative (no garment here) when it lies inside the body, or when the garment lies on
   one side of it (beyond a hem, a sleeve's end, the edge of an open front). When the
   garment lies all around it, across the nearest point's normal (``surrounded``), it is
   in a hole of the scan or in a shadow no camera saw: dropped.

All in the posed (world) frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from smplicit.synth.scans import SCAN_LABELS

COVERED_BY: dict[str, tuple[str, ...]] = {
    "upper": ("coat", "hair"), "coat": ("hair",), "pants": ("upper", "coat", "skirt"),
    "skirt": ("upper", "coat"), "hair": (), "shoes": ("pants", "skirt")}
"""Garment class -> the classes that may lie over it in a scan (tops over bottoms, a coat
over the top, long hair over the back, trousers over the shoes)."""


@dataclass(frozen=True)
class TargetConfig:
    """How the distances a scan gives one garment are made."""

    cutoff: float = 0.01
    """Metres at which targets saturate: the decoder's training truncation
    (``network.UDF_CUTOFF_METRES``)."""
    hole_gap_deg: float = 100.0
    """A far query whose surrounding garment leaves no angular gap this wide is in a hole
    (rule 3, ``surrounded``)."""
    hole_directions: int = 8
    """Directions probed around a far query."""
    hole_radius: float = 0.1
    """Farthest probe, metres: holes wider than twice this count as empty space."""
    hole_points: int = 4000
    """Garment points (random subset) of the hole test."""
    inside_body: float = 0.003
    """Metres inside the body surface beyond which a query is surely empty (rule 3)."""


@dataclass(frozen=True, eq=False)
class GarmentPoints:
    """One garment's scan points and what is needed to measure distances to them."""

    points: np.ndarray
    """(G, 3) float64 world metres."""
    normals: np.ndarray
    """(G, 3) unit normals (either sign)."""
    spacing: float
    """Median distance between neighbouring points, metres."""
    tree: cKDTree
    hole_tree: cKDTree
    """Tree of a random subset of the points (``hole_points``) for the hole test."""
    hole_subset: np.ndarray
    """(H, 3) that subset."""


def estimate_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """(N, 3) unit normals of a point cloud (N, 3): the least principal axis of each
    point's k nearest neighbours (sign arbitrary)."""
    tree = cKDTree(points)
    _, idx = tree.query(points, k=min(k, len(points)), workers=1)
    nb = points[idx] - points[idx].mean(1, keepdims=True)  # (N, k, 3)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    return vecs[:, :, 0]


def garment_points(points: np.ndarray, normals: np.ndarray | None, cfg: TargetConfig,
                   seed: int = 0) -> GarmentPoints:
    """Index one garment's points (G, 3) world metres; normals (G, 3) or None (estimated)."""
    points = np.asarray(points, np.float64)
    if len(points) < 20:
        raise ValueError(f"a garment needs at least 20 scan points, got {len(points)}")
    normals = estimate_normals(points) if normals is None else np.asarray(normals, np.float64)
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    tree = cKDTree(points)
    d, _ = tree.query(points, k=2, workers=1)
    rng = np.random.default_rng(seed)
    sub = points[rng.choice(len(points), min(cfg.hole_points, len(points)), replace=False)]
    return GarmentPoints(points, normals, float(np.median(d[:, 1])), tree, cKDTree(sub), sub)


def disc_distance(queries: np.ndarray, garment: GarmentPoints) -> np.ndarray:
    """(M,) distance of queries (M, 3) to the garment's points taken as discs (rule 1)."""
    _, i = garment.tree.query(queries, workers=1)
    off = queries - garment.points[i]
    normal = np.abs(np.einsum("ij,ij->i", off, garment.normals[i]))
    tangent = np.sqrt(np.maximum((off**2).sum(1) - normal**2, 0.0))
    return np.sqrt(normal**2 + np.maximum(tangent - garment.spacing, 0.0) ** 2)


def surrounded(queries: np.ndarray, dist: np.ndarray, garment: GarmentPoints,
               cfg: TargetConfig) -> np.ndarray:
    """(M,) bool: the garment lies all around each query (M, 3), at distance dist (M,).

    In ``hole_directions`` directions of the plane across the nearest point's normal, probes
    go out to ``hole_radius`` metres (at ``dist`` + 1 cm, + 3 cm, 2 ``dist`` + 3 cm and
    ``hole_radius``); a direction reaches the garment when a probe is within ``cutoff`` of
    it. Surrounded: every run of directions that miss spans less than ``hole_gap_deg``.
    """
    if len(queries) == 0:
        return np.zeros(0, bool)
    _, nearest = garment.tree.query(queries, workers=1)
    n = garment.normals[nearest]  # (M, 3)
    a = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(n, a)
    k = cfg.hole_directions
    theta = 2 * np.pi * np.arange(k) / k
    dirs = np.cos(theta)[None, :, None] * a[:, None] + np.sin(theta)[None, :, None] * b[:, None]
    radii = np.stack([dist + 0.01, dist + 0.03, 2 * dist + 0.03,
                      np.full_like(dist, cfg.hole_radius)], 1).clip(max=cfg.hole_radius)
    probes = queries[:, None, None] + dirs[:, :, None] * radii[:, None, :, None]  # (M, k, 4, 3)
    d, _ = garment.hole_tree.query(probes.reshape(-1, 3), workers=1)
    reach = (d.reshape(len(queries), k, -1) < cfg.cutoff + garment.spacing).any(2)  # (M, k)
    # The longest run of missed directions, around the circle (doubled to wrap).
    miss = np.concatenate([~reach, ~reach], 1).astype(np.int64)
    run = np.zeros(len(queries), np.int64)
    longest = np.zeros(len(queries), np.int64)
    for i in range(2 * k):
        run = (run + 1) * miss[:, i]
        longest = np.maximum(longest, run)
    gap = np.minimum(longest, k) * 360.0 / k
    return gap < cfg.hole_gap_deg


@dataclass(frozen=True, eq=False)
class SceneIndex:
    """Every scan point with its label, and the body, for the rules that look beyond one
    garment (rules 2 and 3)."""

    tree: cKDTree
    """Tree of all scan points (world metres)."""
    labels: np.ndarray
    """(N,) int64 ids into ``SCAN_LABELS`` (-1 unlabelled)."""
    body_vertices: np.ndarray
    """(V, 3) the fitted posed body."""
    body_normals: np.ndarray
    """(V, 3) its outward unit vertex normals."""
    body_tree: cKDTree


def scene_index(points: np.ndarray, labels: np.ndarray, body_vertices: np.ndarray,
                body_normals: np.ndarray) -> SceneIndex:
    """Index a scan (N, 3) with labels (N,) and its fitted body (V, 3) + normals (V, 3)."""
    return SceneIndex(cKDTree(points), np.asarray(labels, np.int64),
                      np.asarray(body_vertices, np.float64), np.asarray(body_normals, np.float64),
                      cKDTree(body_vertices))


def garment_targets(queries: np.ndarray, garment_class: str, garment: GarmentPoints,
                    scene: SceneIndex, cfg: TargetConfig) -> tuple[np.ndarray, np.ndarray]:
    """Targets of posed queries (M, 3) world metres for one garment.

    Returns (M,) float32 target distances in metres, clipped at ``cutoff``, and (M,) bool:
    which queries the scan knows about (the rest are to be dropped; rules 2 and 3).
    """
    queries = np.asarray(queries, np.float64)
    dist = disc_distance(queries, garment)
    # Rule 2: nearer to a layer that may cover this garment than to the garment.
    d_any, i_any = scene.tree.query(queries, workers=1)
    over = [SCAN_LABELS.index(c) for c in COVERED_BY.get(garment_class, ())]
    covered = np.isin(scene.labels[i_any], over) & (d_any < dist)
    # Rule 3: far queries in the body are empty; elsewhere only if not in a hole.
    far = dist >= cfg.cutoff
    _, j = scene.body_tree.query(queries[far], workers=1)
    depth = np.einsum("ij,ij->i", queries[far] - scene.body_vertices[j], scene.body_normals[j])
    hole = np.zeros(len(queries), bool)
    maybe = np.flatnonzero(far)[depth > -cfg.inside_body]
    hole[maybe] = surrounded(queries[maybe], dist[maybe], garment, cfg)
    known = ~covered & ~hole
    return np.minimum(dist, cfg.cutoff).astype(np.float32), known
