"""Triangle-mesh operations the procedural garments are made of (pure numpy/scipy).

Meshes are ``vertices (V, 3) float64`` and ``faces (F, 3) int64``, any frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, cKDTree

from smplicit.core.meshing import vertex_adjacency


@dataclass
class ClippedMesh:
    """The part of a mesh where a scalar field is >= 0, cut exactly along the zero level.

    vertices (N, 3), faces (M, 3); every new vertex is ``weight * v[src[:, 0]] +
    (1 - weight) * v[src[:, 1]]`` of the input vertices (kept vertices: src = (i, i), 1).
    """

    vertices: np.ndarray
    faces: np.ndarray
    src: np.ndarray
    weight: np.ndarray

    def interpolate(self, attribute: np.ndarray) -> np.ndarray:
        """Carry a per-input-vertex attribute (V, ...) onto the clipped vertices."""
        w = self.weight.reshape((-1,) + (1,) * (attribute.ndim - 1))
        return w * attribute[self.src[:, 0]] + (1.0 - w) * attribute[self.src[:, 1]]


def clamp01(x: np.ndarray) -> np.ndarray:
    """Clip to [0, 1] (the ramps the garment fields are built from)."""
    return np.clip(x, 0.0, 1.0)


def _rotate_first(faces: np.ndarray, first: np.ndarray) -> np.ndarray:
    """Cyclically rotate each face (orientation kept) so the column marked in ``first`` leads."""
    k = first.argmax(1)
    return np.take_along_axis(faces, (k[:, None] + np.arange(3)) % 3, 1)


def clip_mesh(vertices: np.ndarray, faces: np.ndarray, field: np.ndarray) -> ClippedMesh:
    """Keep where ``field (V,) >= 0``; triangles crossing the zero level are split along it.

    The cut is linear in each triangle, so the new boundary is an open polyline on the
    surface (nothing is capped). Orientation is preserved.
    """
    if field.shape != (len(vertices),):
        raise ValueError(f"field must be ({len(vertices)},), got {field.shape}")
    f = np.where(np.abs(field) < 1e-9, 1e-9, field)  # no vertex exactly on the cut
    inside = f > 0
    count = inside[faces].sum(1)
    full = faces[count == 3]
    one = _rotate_first(faces[count == 1], inside[faces[count == 1]])  # a in; b, c out
    two = _rotate_first(faces[count == 2], ~inside[faces[count == 2]])  # a out; b, c in
    edges = np.concatenate([one[:, [0, 1]], one[:, [0, 2]], two[:, [0, 1]], two[:, [0, 2]]])
    n = len(vertices)
    lo, hi = edges.min(1), edges.max(1)
    keys, inverse = np.unique(lo * n + hi, return_inverse=True)
    ea, eb = keys // n, keys % n
    t = f[ea] / (f[ea] - f[eb])  # zero crossing: (1 - t) a + t b
    new_vertices = (1 - t)[:, None] * vertices[ea] + t[:, None] * vertices[eb]
    ids = n + inverse
    n1, n2 = len(one), len(two)
    ab1, ac1 = ids[:n1], ids[n1 : 2 * n1]
    ab2, ac2 = ids[2 * n1 : 2 * n1 + n2], ids[2 * n1 + n2 :]
    tris = np.concatenate([
        full,
        np.stack([one[:, 0], ab1, ac1], 1),
        np.stack([ab2, two[:, 1], two[:, 2]], 1),
        np.stack([ab2, two[:, 2], ac2], 1),
    ])  # fmt: skip
    all_vertices = np.concatenate([vertices, new_vertices])
    src = np.concatenate([np.stack([np.arange(n)] * 2, 1), np.stack([ea, eb], 1)])
    weight = np.concatenate([np.ones(n), 1 - t])
    used = np.unique(tris)
    remap = np.full(len(all_vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return ClippedMesh(all_vertices[used], remap[tris], src[used], weight[used])


def compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop unused vertices. Returns vertices, faces, and (V',) old index of each vertex."""
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces], used


def keep_components(
    vertices: np.ndarray, faces: np.ndarray, seeds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep the connected components nearest to each seed point (S, 3).

    Returns vertices, faces and (V',) old index of each kept vertex.
    """
    _, label = connected_components(vertex_adjacency(len(vertices), faces), directed=False)
    _, nearest = cKDTree(vertices).query(np.atleast_2d(seeds))
    wanted = np.isin(label[faces[:, 0]], label[nearest])
    return compact(vertices, faces[wanted])


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) directed edges (as they run in their face) that belong to one face only."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    lo, hi = directed.min(1), directed.max(1)
    n = int(faces.max()) + 1
    _, inverse, counts = np.unique(lo * n + hi, return_inverse=True, return_counts=True)
    return directed[counts[inverse] == 1]


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Ordered vertex loops of the boundary, each running the way its edges run in the faces."""
    edges = boundary_edges(faces)
    following = dict(zip(edges[:, 0].tolist(), edges[:, 1].tolist()))
    loops, seen = [], set()
    for start in edges[:, 0].tolist():
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in following:
            seen.add(v)
            loop.append(v)
            v = following[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def smoothing_operator(num_vertices: int, faces: np.ndarray) -> sp.csr_matrix:
    """Row-stochastic uniform Laplacian averaging; boundary vertices average only along the
    boundary, so hems and cuffs stay where they are cut instead of shrinking into the surface."""
    adjacency = vertex_adjacency(num_vertices, faces)
    edges = boundary_edges(faces)
    on_boundary = np.unique(edges)
    if len(on_boundary):
        b = sp.coo_matrix(
            (np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=adjacency.shape
        ).tocsr()
        b = b + b.T
        keep_rows = np.ones(num_vertices, dtype=bool)
        keep_rows[on_boundary] = False
        adjacency = (
            sp.diags(keep_rows.astype(float)) @ adjacency + sp.diags((~keep_rows).astype(float)) @ b
        )
    adjacency = sp.csr_matrix(adjacency)
    adjacency.data[:] = 1.0
    degree = np.asarray(adjacency.sum(1)).ravel()
    return sp.diags(1.0 / np.maximum(degree, 1.0)) @ adjacency


def taubin_smooth(
    points: np.ndarray,
    operator: sp.csr_matrix,
    iterations: int,
    lam: float = 0.5,
    mu: float = -0.53,
) -> np.ndarray:
    """Taubin lambda/mu smoothing (low-pass without the shrinkage of plain Laplacian)."""
    p = points
    for _ in range(iterations):
        p = p + lam * (operator @ p - p)
        p = p + mu * (operator @ p - p)
    return p


def smooth_attribute(values: np.ndarray, operator: sp.csr_matrix, iterations: int) -> np.ndarray:
    """Plain averaging of a per-vertex attribute (e.g. normals) over the mesh."""
    for _ in range(iterations):
        values = 0.5 * (values + operator @ values)
    return values


def subdivide_midpoint(
    vertices: np.ndarray, faces: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle into four, ``iterations`` times; original vertices keep their index."""
    for _ in range(iterations):
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        n = len(vertices)
        lo, hi = edges.min(1), edges.max(1)
        keys, inverse = np.unique(lo * n + hi, return_inverse=True)
        mid = 0.5 * (vertices[keys // n] + vertices[keys % n])
        m = (n + inverse).reshape(3, -1).T  # midpoints of edges (01, 12, 20)
        a, b, c = faces.T
        faces = np.concatenate([
            np.stack([a, m[:, 0], m[:, 2]], 1),
            np.stack([b, m[:, 1], m[:, 0]], 1),
            np.stack([c, m[:, 2], m[:, 1]], 1),
            m,
        ])  # fmt: skip
        vertices = np.concatenate([vertices, mid])
    return vertices, faces


def strip_faces(top: np.ndarray, bottom: np.ndarray, closed: bool) -> np.ndarray:
    """Triangles joining two rows of vertex indices (C,). The top row's edges ``top[i] ->
    top[i+1]`` are used reversed, so a strip hung under a mesh boundary loop (ordered as
    :func:`boundary_loops` gives it) continues that mesh's orientation."""
    a, b = top, bottom
    if closed:
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
    else:
        a, b, a1, b1 = a[:-1], b[:-1], a[1:], b[1:]
    return np.concatenate([np.stack([a1, a, b], 1), np.stack([a1, b, b1], 1)])


def hull_radius(points_2d: np.ndarray, center: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Distance from ``center`` to the convex hull of ``points_2d (N, 2)`` along each direction
    ``(sin a, cos a)`` of ``angles (M,)``. The centre must lie inside the hull."""
    hull = ConvexHull(points_2d)
    normals, offsets = hull.equations[:, :2], -hull.equations[:, 2]  # n . p <= offset inside
    offsets = offsets - normals @ center
    if np.any(offsets <= 0):
        raise ValueError("the centre is not inside the convex hull of the cross-section")
    directions = np.stack([np.sin(angles), np.cos(angles)], 1)
    facing = directions @ normals.T  # (M, E)
    with np.errstate(divide="ignore"):
        ratio = np.where(facing > 1e-12, offsets[None] / facing, np.inf)
    return ratio.min(1)


def cast_hits(
    origins: np.ndarray,
    directions: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    max_distance: float,
) -> np.ndarray:
    """(N,) bool: does the ray from each origin along its direction hit the mesh within
    ``max_distance``?"""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32))
    )
    rays = np.concatenate([origins, directions], 1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return t_hit <= max_distance


def merge_meshes(meshes: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate meshes into one vertex and face array (faces reindexed)."""
    vertices, faces, offset = [], [], 0
    for v, f in meshes:
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.concatenate(vertices), np.concatenate(faces)
