"""Colours from the image and along the mesh: bilinear median taps at projected points, a
class's median colour over labelled pixels, and the fill of hidden vertices from the
visible ones (nearest along the edges, then neighbour smoothing)."""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from smplicit.core.meshing import vertex_adjacency
from smplicit.geometry.camera import Camera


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


def _resample_nearest(plane: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) array read at the pixel centres of an (h, w) grid over the same picture."""
    if plane.shape == shape:
        return plane
    rows = ((np.arange(shape[0]) + 0.5) * plane.shape[0] / shape[0]).astype(int)
    cols = ((np.arange(shape[1]) + 0.5) * plane.shape[1] / shape[1]).astype(int)
    return plane[np.minimum(rows, plane.shape[0] - 1)][:, np.minimum(cols, plane.shape[1] - 1)]


def class_median(image: np.ndarray, camera: Camera, class_region: np.ndarray,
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

