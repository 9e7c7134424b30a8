"""Small analytic meshes and a demo scene, shared by tests, benchmarks and debug scripts."""

from __future__ import annotations

import math

import numpy as np
import trimesh

from smplicit.geometry.camera import Camera
from smplicit.render.scene import RenderMesh


def box_mesh(name: str, center=(0.0, 0.0, 0.0), extents=(1.0, 1.0, 1.0),
             color=(0.7, 0.7, 0.7), yaw_deg: float = 0.0) -> RenderMesh:
    """Axis-aligned box (12 triangles) of `extents` (3,) metres at `center` (3,) world,
    turned by `yaw_deg` about world Y."""
    box = trimesh.creation.box(extents=extents)
    a = math.radians(yaw_deg)
    rot = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    verts = box.vertices @ rot.T + np.asarray(center, np.float64)
    return RenderMesh(name, verts.astype(np.float32), box.faces, color, smooth=False)


def sphere_mesh(name: str, center=(0.0, 0.0, 0.0), radius: float = 0.5,
                color=(0.7, 0.7, 0.7), rings: int = 32, segments: int = 64) -> RenderMesh:
    """UV sphere with about 2 * rings * segments triangles."""
    sphere = trimesh.creation.uv_sphere(radius=radius, count=[rings, segments])
    verts = sphere.vertices + np.asarray(center, np.float64)
    return RenderMesh(name, verts.astype(np.float32), sphere.faces, color)


def open_cylinder_mesh(name: str, center=(0.0, 0.0, 0.0), radius: float = 0.2,
                       height: float = 0.6, color=(0.7, 0.7, 0.7), sections: int = 128,
                       rows: int = 40) -> RenderMesh:
    """Open tube along world Y (no caps), like a garment: about 2 * sections * rows
    triangles; shows that back faces shade (two-sided BSDF)."""
    ang = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    ys = np.linspace(-0.5 * height, 0.5 * height, rows + 1)
    verts = np.stack([np.cos(ang)[None].repeat(rows + 1, 0) * radius,
                      ys[:, None].repeat(sections, 1),
                      np.sin(ang)[None].repeat(rows + 1, 0) * radius], -1).reshape(-1, 3)
    r, s = np.meshgrid(np.arange(rows), np.arange(sections), indexing="ij")
    a, b = r * sections + s, r * sections + (s + 1) % sections
    c, d = a + sections, b + sections
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([b, d, c], -1)]).reshape(-1, 3)
    return RenderMesh(name, (verts + np.asarray(center)).astype(np.float32), faces, color)


def demo_scene(width: int = 512, height: int = 384) -> tuple[list[RenderMesh], Camera]:
    """Four meshes, about 30k triangles, standing on y = 0, and a camera looking at them."""
    meshes = [
        sphere_mesh("head", (0.0, 1.55, 0.0), 0.12, (0.85, 0.65, 0.5), 48, 96),  # ~9k
        open_cylinder_mesh("shirt", (0.0, 1.2, 0.0), 0.2, 0.5, (0.2, 0.35, 0.8), 128, 40),
        open_cylinder_mesh("skirt", (0.0, 0.75, 0.0), 0.26, 0.4, (0.8, 0.25, 0.2), 128, 30),
        box_mesh("shoes", (0.0, 0.05, 0.05), (0.3, 0.1, 0.25), (0.15, 0.15, 0.15), 15.0),
    ]
    camera = Camera.look_at((0.8, 1.3, 2.6), (0.0, 0.85, 0.0), fov_y_deg=40.0,
                            width=width, height=height)
    return meshes, camera
