"""Who stands in front: the people's segmentation against their bodies' depths.

Where two people's bodies project onto the same pixels, the segmentation says whose pixels
they are, so who is in front there. A body estimate can have the order wrong (each person's
depth comes from their own size in the image, which a wrong height turns into a wrong
distance), and the silhouette fit cannot correct it: a silhouette barely constrains depth.
This moves people along the camera ray through their centroid (which keeps where they are
in the image) until every pair the pixels order is ordered that way by the bodies, with the
smallest move, shared by the two people of a pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from smplicit.geometry.camera import Camera, project_points

__all__ = ["DepthOrderConfig", "OrderedPair", "order_by_occlusion"]


@dataclass(frozen=True)
class DepthOrderConfig:
    """How the occlusion order moves people in depth."""

    enabled: bool = True
    """Correct a depth order the segmentation contradicts."""
    cell: int = 4
    """Size of the cells the bodies' depths are compared on, pixels (a body's projected
    vertices leave no holes at this size)."""
    min_cells: int = 12
    """Overlap cells one person must own before the pair counts as ordered."""
    dominance: float = 2.0
    """Front person's overlap cells over the other's, at least (an even split orders nothing)."""
    margin_m: float = 0.03
    """Depth lead of a corrected front person, metres (median over the overlap they own)."""
    rounds: int = 8
    """Passes over all pairs (a correction can upset another pair)."""


@dataclass(frozen=True)
class OrderedPair:
    """Two people the segmentation orders, and what the bodies said."""

    front: int
    """Index of the person in front (their pixels cover the overlap)."""
    behind: int
    """Index of the person behind."""
    cells: tuple[int, int]
    """Overlap cells owned by the front and by the behind person."""
    gap_m: float
    """Median depth of the behind body minus the front body's, over the front's cells, before
    any correction (negative: the bodies had the order wrong)."""


def _depth_cells(vertices: np.ndarray, camera: Camera, cell: int) -> np.ndarray:
    """Nearest depth of ``vertices`` (V, 3), world, per image cell: (H / cell, W / cell),
    inf where no vertex projects."""
    rows, cols = -(-camera.height // cell), -(-camera.width // cell)
    uv, z = project_points(torch.from_numpy(np.asarray(vertices, np.float64))[None], camera)
    uv, z = uv[0].numpy(), z[0].numpy()
    ok = z > 1e-6
    u, v = uv[ok, 0], uv[ok, 1]
    inside = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    r = (v[inside] // cell).astype(int)
    c = (u[inside] // cell).astype(int)
    depth = np.full(rows * cols, np.inf)
    np.minimum.at(depth, r * cols + c, z[ok][inside])
    return depth.reshape(rows, cols)


def _owned_cells(owned: np.ndarray, cell: int) -> np.ndarray:
    """(H, W) bool -> (H / cell, W / cell) bool: cells mostly owned."""
    h, w = owned.shape
    rows, cols = -(-h // cell), -(-w // cell)
    padded = np.zeros((rows * cell, cols * cell), bool)
    padded[:h, :w] = owned
    return padded.reshape(rows, cell, cols, cell).mean(axis=(1, 3)) > 0.5


def _pairs(depths: list[np.ndarray], owned: list[np.ndarray],
           cfg: DepthOrderConfig) -> list[tuple[int, int, np.ndarray, tuple[int, int]]]:
    """(front, behind, front's overlap cells, cell counts) of every pair the pixels order."""
    out = []
    for a in range(len(depths)):
        for b in range(a + 1, len(depths)):
            both = np.isfinite(depths[a]) & np.isfinite(depths[b])
            na, nb = int((both & owned[a]).sum()), int((both & owned[b]).sum())
            if max(na, nb) < cfg.min_cells or max(na, nb) < cfg.dominance * min(na, nb):
                continue
            front, behind, counts = (a, b, (na, nb)) if na > nb else (b, a, (nb, na))
            out.append((front, behind, both & owned[front], counts))
    return out


def order_by_occlusion(vertices: list[np.ndarray], camera: Camera, owned: list[np.ndarray],
                       cfg: DepthOrderConfig = DepthOrderConfig(),
                       ) -> tuple[np.ndarray, list[OrderedPair]]:
    """Depth moves that put the people in the order their pixels show.

    Args:
        vertices: per person, the posed body's vertices (V, 3), world coordinates.
        camera: the image's camera.
        owned: per person, the pixels that are theirs (H, W) bool.
    Returns:
        (N, 3) translation to add to each person (along the camera ray through the body's
        centroid; zero for people in order), and the pairs the pixels ordered.
    """
    n = len(vertices)
    shift = np.zeros((n, 3))
    if not cfg.enabled or n < 2:
        return shift, []
    axis = camera.R_array[2]
    rays = [(v.mean(0) - camera.center) / np.linalg.norm(v.mean(0) - camera.center)
            for v in vertices]
    per_metre = np.array([float(r @ axis) for r in rays])  # depth change per metre moved
    owned_cells = [_owned_cells(o, cfg.cell) for o in owned]
    depths = [_depth_cells(v, camera, cfg.cell) for v in vertices]
    pairs = _pairs(depths, owned_cells, cfg)
    ordered = [OrderedPair(f, b, counts, float(np.median(depths[b][m] - depths[f][m])))
               for f, b, m, counts in pairs]
    for _ in range(cfg.rounds):
        moved = False
        for front, behind, m, _counts in pairs:
            dz = shift @ axis  # each person's depth change so far (rigid: same for every vertex)
            gap = float(np.median(depths[behind][m] + dz[behind] - depths[front][m] - dz[front]))
            if gap >= 0.0:
                continue
            need = (cfg.margin_m - gap) / 2
            shift[front] -= rays[front] * need / per_metre[front]
            shift[behind] += rays[behind] * need / per_metre[behind]
            moved = True
        if not moved:
            break
    return shift, ordered
