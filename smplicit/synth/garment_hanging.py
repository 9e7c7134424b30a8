"""Hanging garment surfaces: rings or rows of vertices that fall from an attachment line and
are kept outside the body by its cross-sections, rather than following the skin.

- skirts: rings from the waist down around both legs (convex hull of the body's
  cross-sections so far, plus a margin and the flare);
- the tube of an upper garment whose hem is below the crotch (the same rule, hung from the
  hip boundary of the body-hugging part);
- long hair: a sheet hung from the back of the hairline (``garment_hair.py``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from smplicit.synth.garment_body import BodyContext
from smplicit.synth.garment_mesh import cast_hits, hull_radius, strip_faces
from smplicit.synth.garment_params import SkirtParams

RING_SPACING = 0.015  # metres between rings / rows
FLARE_ANGLE = np.deg2rad(35.0)  # half-angle of a fully flared skirt


def trunk_points(ctx: BodyContext) -> np.ndarray:
    """Skin vertices without the arms and hands (which must not widen a skirt)."""
    on_skin = np.zeros(len(ctx.vertices), dtype=bool)
    on_skin[ctx.skin_faces] = True
    return ctx.vertices[on_skin & ~ctx.arm_mask]


class _RunningHull:
    """Convex hull (in x-z) of all the body cross-sections seen so far, going down."""

    def __init__(self, points: np.ndarray, initial_xz: np.ndarray | None = None):
        self.points = points
        self.hull = np.zeros((0, 2)) if initial_xz is None else initial_xz

    def slab(self, y: float) -> np.ndarray:
        """(N, 2) x-z of the body points within a ring spacing of height y."""
        return self.points[np.abs(self.points[:, 1] - y) <= RING_SPACING][:, [0, 2]]

    def extend(self, y: float) -> np.ndarray:
        union = np.concatenate([self.hull, self.slab(y)])
        if len(union) >= 3:
            union = union[ConvexHull(union).vertices]
        self.hull = union
        return union


def rings_to_faces(num_rings: int, ring_size: int) -> np.ndarray:
    """Faces of ``num_rings`` closed rings of ``ring_size`` vertices stored ring after ring."""
    ids = np.arange(num_rings * ring_size).reshape(num_rings, ring_size)
    return np.concatenate([strip_faces(ids[k], ids[k + 1], True) for k in range(num_rings - 1)])


def _orient_outward(vertices: np.ndarray, faces: np.ndarray, center_xz: np.ndarray):
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = tri.mean(1)[:, [0, 2]] - center_xz
    if np.sum(normal[:, [0, 2]] * outward) < 0:
        faces = faces[:, ::-1].copy()
    return faces


def covered_by(
    ctx: BodyContext,
    vertices: np.ndarray,
    faces: np.ndarray,
    y_range: tuple[float, float],
    max_distance: float,
) -> np.ndarray:
    """(K,) int64 skin vertices in a height range whose outward normal ray hits the surface."""
    index = np.unique(ctx.skin_faces)
    y = ctx.vertices[index, 1]
    index = index[(y >= y_range[0]) & (y <= y_range[1])]
    hit = cast_hits(ctx.vertices[index], ctx.normals[index], vertices, faces, max_distance)
    return index[hit].astype(np.int64)


def skirt_surface(ctx: BodyContext, p: SkirtParams, num_angles: int = 96):
    """Rings from the waist to the hem. Returns vertices (N, 3), faces (M, 3), covered (K,)."""
    trunk = trunk_points(ctx)
    y_waist = float(0.5 * (ctx.joint("spine1")[1] + ctx.joint("spine2")[1]))
    y_hip = float(ctx.joint("left_hip")[1])
    y_knee = float(ctx.joint("left_knee")[1])
    middle = trunk[(np.abs(trunk[:, 0]) < 0.01) & (trunk[:, 1] < y_hip) & (trunk[:, 1] > y_knee)]
    y_crotch = float(middle[:, 1].min()) if len(middle) else y_hip - 0.1
    y_hem = (1 - p.length) * (y_crotch - 0.10) + p.length * (ctx.joint("left_ankle")[1] + 0.06)
    num_rings = int(np.ceil((y_waist - y_hem) / RING_SPACING)) + 1
    heights = np.linspace(y_waist, y_hem, num_rings)
    waist = trunk[np.abs(trunk[:, 1] - y_waist) <= RING_SPACING]
    center = np.array([0.0, 0.5 * (waist[:, 2].min() + waist[:, 2].max())])
    angles = 2 * np.pi * np.arange(num_angles) / num_angles
    direction = np.stack([np.sin(angles), np.cos(angles)], 1)
    running = _RunningHull(trunk)
    rings = []
    for y in heights:
        radius = hull_radius(running.extend(y), center, angles)
        margin = 0.008 + 0.012 * np.clip((y_waist - y) / max(y_waist - y_hip, 1e-3), 0, 1)
        radius = radius + margin + p.flare * np.tan(FLARE_ANGLE) * max(0.0, y_hip - y)
        xz = center + radius[:, None] * direction
        rings.append(np.stack([xz[:, 0], np.full(num_angles, y), xz[:, 1]], 1))
    vertices = ctx.push_outside(np.concatenate(rings))
    faces = _orient_outward(vertices, rings_to_faces(num_rings, num_angles), center)
    covered = covered_by(ctx, vertices, faces, (y_hem, y_waist), 0.5)
    return vertices, faces, covered


def star_radius(
    points_2d: np.ndarray, center: np.ndarray, angles: np.ndarray, window: float = 0.09
) -> np.ndarray:
    """Largest distance from ``center`` of the points (N, 2) within ``window`` radians of
    each direction ``(sin a, cos a)`` (0 where there are none): the cross-section as seen
    from the centre, hollows included, where the convex hull would bridge them."""
    rel = points_2d - center
    phi = np.arctan2(rel[:, 0], rel[:, 1])
    rho = np.linalg.norm(rel, axis=1)
    near = np.abs(np.angle(np.exp(1j * (phi[None] - angles[:, None])))) < window  # (M, N)
    return np.where(near, rho[None], 0.0).max(1, initial=0.0)


def hanging_tube(
    ctx: BodyContext, loop_points: np.ndarray, y_hem: float, looseness, bridge_depth=0.1
) -> np.ndarray:
    """Rows (K, C, 3) of a tube hung from a closed loop (C, 3) down to ``y_hem``.

    Each loop vertex falls straight down and moves out where the body below needs more room
    (its cross-sections so far, plus ``looseness(y)`` metres: the offset profile the loop
    was built with, so the tube continues it); it never moves back in. Just under the loop
    the body's cross-section is taken as it is; over ``bridge_depth`` metres it blends into
    the convex hull, which spans the gap between the legs.
    """
    trunk = trunk_points(ctx)
    center = loop_points[:, [0, 2]].mean(0)
    rel = loop_points[:, [0, 2]] - center
    angles = np.arctan2(rel[:, 0], rel[:, 1])
    radius = np.linalg.norm(rel, axis=1)
    direction = rel / np.maximum(radius[:, None], 1e-9)
    y_top = float(loop_points[:, 1].mean())
    num_rows = max(int(np.ceil((y_top - y_hem) / RING_SPACING)), 1)
    running = _RunningHull(trunk)
    star = np.zeros(len(angles))
    rows = []
    for drop in np.linspace(0, y_top - y_hem, num_rows + 1)[1:]:
        y = y_top - drop
        star = np.maximum(star, star_radius(running.slab(y), center, angles))
        hull = hull_radius(running.extend(y), center, angles)
        w = min(drop / bridge_depth, 1.0)
        radius = np.maximum(radius, (1 - w) * star + w * hull + looseness(y))
        xz = center + radius[:, None] * direction
        rows.append(np.stack([xz[:, 0], loop_points[:, 1] - drop, xz[:, 1]], 1))
    return np.stack(rows)


def attach_rows(
    vertices: np.ndarray, faces: np.ndarray, top: np.ndarray, rows: np.ndarray, closed: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Append rows (K, C, 3) hanging under the vertex indices ``top (C,)`` of a mesh."""
    K, C, _ = rows.shape
    ids = len(vertices) + np.arange(K * C).reshape(K, C)
    chain = [top] + list(ids)
    new_faces = [strip_faces(chain[k], chain[k + 1], closed) for k in range(K)]
    return np.concatenate([vertices, rows.reshape(-1, 3)]), np.concatenate([faces] + new_faces)
