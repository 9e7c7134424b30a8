"""Triangle-mesh surfaces: checked (vertices, faces), uniform samples over the area, and exact
unsigned point-to-surface distances (open3d's ``RaycastingScene``)."""

from __future__ import annotations

import numpy as np

__all__ = ["as_mesh", "distance_scene", "point_to_surface_mm", "sample_surface"]


def as_mesh(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), faces (F, 3)) from a tuple or anything with .vertices and .faces."""
    vertices, faces = (mesh.vertices, mesh.faces) if hasattr(mesh, "faces") else mesh
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"mesh vertices must be (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"mesh faces must be (F, 3) with F > 0, got {faces.shape}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError("mesh faces index outside its vertices")
    return vertices, faces


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator | int = 0
) -> np.ndarray:
    """(n, 3) points uniformly distributed over a triangle mesh's area."""
    vertices, faces = as_mesh((vertices, faces))
    rng = np.random.default_rng(rng)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        raise ValueError("the mesh has zero area")
    face = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)  # uniform barycentric coordinates on a triangle
    weights = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    return np.einsum("nk,nkd->nd", weights, tri[face])


def distance_scene(vertices: np.ndarray, faces: np.ndarray):
    """An open3d ``RaycastingScene`` of one triangle mesh (vertices (V, 3), faces (F, 3))."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32))
    )
    return scene


def point_to_surface_mm(
    points: np.ndarray, mesh_vertices: np.ndarray, mesh_faces: np.ndarray
) -> np.ndarray:
    """Exact (unsigned) distance of each point to a triangle mesh.

    Args:
        points: (N, 3) metres; mesh_vertices: (V, 3) metres, same frame; mesh_faces: (F, 3).
    Returns:
        (N,) float64 millimetres (float32 precision: ~1e-4 mm at 1 m from the origin).
    """
    import open3d as o3d

    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    scene = distance_scene(*as_mesh((mesh_vertices, mesh_faces)))
    query = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
    return scene.compute_distance(query).numpy().astype(np.float64) * 1000.0
