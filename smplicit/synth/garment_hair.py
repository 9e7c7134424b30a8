"""Hair: a cap on the scalp above a hairline, and for longer hair a sheet hung from the back
of the hairline that falls behind the neck and back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from smplicit.synth.garment_body import BodyContext
from smplicit.synth.garment_fitted import FittedSurface, FittedSurfaceConfig, fitted_surface
from smplicit.synth.garment_hanging import RING_SPACING, trunk_points
from smplicit.synth.garment_mesh import boundary_loops, clamp01
from smplicit.synth.garment_params import HairParams


@dataclass
class HeadFrame:
    """Hairline landmarks of a T-posed head (metres): crown height, head centre z, the
    hairline heights at the front (forehead), sides (above the ears) and back (nape)."""

    y_top: float
    z_center: float
    y_front: float
    y_side: float
    y_back: float

    @classmethod
    def of(cls, ctx: BodyContext) -> HeadFrame:
        v = ctx.vertices[np.unique(ctx.skin_faces)]
        y_head = float(ctx.joint("head")[1])
        y_top = float(v[:, 1].max())
        y_eye = y_head + 0.3 * (y_top - y_head)
        slab = v[np.abs(v[:, 1] - y_eye) < 0.01]
        return cls(
            y_top=y_top,
            z_center=float(0.5 * (slab[:, 2].min() + slab[:, 2].max())),
            y_front=y_eye + 0.55 * (y_top - y_eye),
            y_side=y_eye + 0.2 * (y_top - y_eye),
            y_back=y_head - 0.1 * (y_top - y_head),
        )

    def azimuth(self, points: np.ndarray) -> np.ndarray:
        """Angle about the head's vertical axis: 0 at the face, +-pi at the back."""
        return np.arctan2(points[:, 0], points[:, 2] - self.z_center)

    def hairline(self, points: np.ndarray) -> np.ndarray:
        """Hairline height above each point: a + b cos(phi) + c cos(2 phi) through the front,
        side and back heights."""
        b = 0.5 * (self.y_front - self.y_back)
        mean_front_back = 0.5 * (self.y_front + self.y_back)
        a = 0.5 * (mean_front_back + self.y_side)
        c = 0.5 * (mean_front_back - self.y_side)
        phi = self.azimuth(points)
        return a + b * np.cos(phi) + c * np.cos(2 * phi)


def hair_cap_surface(ctx: BodyContext, p: HairParams) -> tuple[HeadFrame, FittedSurface]:
    """The scalp above the hairline, thicker toward the crown with ``volume``."""
    head = HeadFrame.of(ctx)

    def keep(points: np.ndarray) -> np.ndarray:
        return points[:, 1] - head.hairline(points)

    def offset(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        line = head.hairline(points)
        up = clamp01((points[:, 1] - line) / max(head.y_top - line.min(), 1e-3))
        return 0.005 + p.volume * 0.025 * (0.4 + 0.6 * up)

    seed = ctx.vertices[np.argmax(ctx.vertices[:, 1])][None]
    return head, fitted_surface(ctx, keep, seed, offset, FittedSurfaceConfig(smooth_rounds=3))


def _back_run(loop: np.ndarray, azimuth: np.ndarray, min_angle: float) -> np.ndarray:
    """The longest contiguous stretch of a closed loop with |azimuth| > min_angle."""
    back = np.abs(azimuth) > min_angle
    if back.all() or not back.any():
        return loop[back]
    start = int(np.argmin(back))  # rotate so the loop starts outside the back stretch
    loop, back = np.roll(loop, -start), np.roll(back, -start)
    edges = np.diff(np.concatenate([[0], back.astype(int), [0]]))
    begins, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    longest = int(np.argmax(ends - begins))
    return loop[begins[longest] : ends[longest]]


def _back_envelope(points: np.ndarray, reach: float = 0.015, radius: float = 0.04):
    """A lookup of how far back (z) something hanging at (x, y) must stay to pass behind the
    body: the lower envelope of paraboloids ``z_i + (d / reach)^2 * 1 cm`` over the body
    points i within ``radius`` (d: distance in x-y), which is continuous in (x, y), unlike
    the backmost z of a grid cell. inf where no body point is near."""
    tree = cKDTree(points[:, :2])
    scale = 0.01 / reach**2

    def lookup(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        queries = np.stack([x.ravel(), y.ravel()], 1)
        near = cKDTree(queries).sparse_distance_matrix(tree, radius, output_type="coo_matrix")
        out = np.full(len(queries), np.inf)
        np.minimum.at(out, near.row, points[near.col, 2] + scale * near.data**2)
        return out.reshape(x.shape)

    return lookup


def hair_sheet(
    ctx: BodyContext, head: HeadFrame, cap: FittedSurface, p: HairParams, slope: float = 0.8
) -> tuple[np.ndarray, np.ndarray]:
    """Columns (C,) of cap vertices on the back of the hairline and the rows (K, C, 3) of a
    sheet falling from them by ``length`` times the nape-to-mid-back height. Each column goes
    straight down and leans back ahead of any body part below it (by ``slope`` dz/dy),
    staying behind it by a margin that grows with ``volume``."""
    loop = max(boundary_loops(cap.faces), key=len)
    columns = _back_run(loop, head.azimuth(cap.vertices[loop]), np.deg2rad(100.0))
    start = cap.vertices[columns]
    # Every column falls by the same length: from the nape to mid-back when length = 1.
    drop = p.length * (head.y_back - float(ctx.joint("spine2")[1]))
    num_rows = max(int(np.ceil(drop / RING_SPACING)), 1)
    t = np.linspace(0.0, 1.0, num_rows + 1)[:, None]  # (K+1, 1), row 0 = the hairline
    y = start[None, :, 1] - drop * t
    x = start[None, :, 0] * (1 + 0.3 * p.volume * t)
    margin = 0.01 + 0.02 * p.volume
    required = _back_envelope(trunk_points(ctx))(x, y) - margin  # (K+1, C)
    # The clipped hairline zigzags a little in z; the rows below follow a smoothed copy.
    start_z = start[:, 2].copy()
    for _ in range(4):
        start_z[1:-1] = 0.25 * start_z[:-2] + 0.5 * start_z[1:-1] + 0.25 * start_z[2:]
    required[0] = start_z
    # z_k <= required_j for every row j above k, and <= required_j + slope (y_k - y_j) below.
    below = required[None, :, :] + slope * (y[:, None, :] - y[None, :, :])  # [k, j, c]
    rows_k, rows_j = np.meshgrid(np.arange(num_rows + 1), np.arange(num_rows + 1), indexing="ij")
    bound = np.where((rows_j <= rows_k)[..., None], required[None, :, :], below)
    z = np.minimum(start_z[None], bound.min(1))
    return columns, np.stack([x, y, z], -1)[1:]
