"""Body-hugging garment surfaces: a cut-out of the skin, offset outward along smoothed normals.

Each garment is described by a *keep field* on the body: a function of position, >= 0
where the garment is (built from planes along limbs, a neck cylinder, a hem height...).
:func:`fitted_surface` copies the skin triangles where it is >= 0, cuts them exactly along its
zero level (open hems, cuffs and necklines), lifts the copy off the skin by a
looseness-dependent distance, smooths it and pushes anything closer than a few millimetres
back outside the body.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from smplicit.geometry.layers import vertex_normals
from smplicit.synth.garment_body import BodyContext
from smplicit.synth.garment_mesh import (
    clamp01,
    clip_mesh,
    compact,
    keep_components,
    smooth_attribute,
    smoothing_operator,
    subdivide_midpoint,
    taubin_smooth,
)
from smplicit.synth.garment_params import PantsParams, ShoeParams, UpperParams

Field = Callable[[np.ndarray], np.ndarray]  # points (N, 3) -> (N,) metres, >= 0 inside

BASE_OFFSET = 0.007  # the tightest garment stands this far off the skin (metres)


@dataclass
class FittedSurface:
    """vertices (N, 3) of the garment, faces (M, 3); skin (N, 3): the skin point each vertex
    was lifted from; covered: (K,) int64 body vertices inside the cut-out."""

    vertices: np.ndarray
    faces: np.ndarray
    skin: np.ndarray
    covered: np.ndarray


@dataclass(frozen=True)
class FittedSurfaceConfig:
    """How ``fitted_surface`` refines, lifts and smooths the cut-out skin."""

    subdivisions: int = 1
    """Times each triangle is split into four before the lift (Anny's torso and legs have
    2-3 cm edges)."""
    normal_iterations: int = 8
    """Smoothing iterations of the normals the skin is lifted along."""
    smooth_rounds: int = 2
    """Rounds of smoothing after the lift, each ending with a push out of the body."""
    smooth_iterations: int = 3
    """Taubin smoothing iterations per round."""
    bridge_iterations: int = 0
    """Plain Laplacian iterations per round, before the Taubin ones: they shrink bumps and
    span hollows, as cloth spans the gaps between toes or the spine's groove."""
    skin_smoothing: int = 0
    """Laplacian iterations on the cut-out skin before the lift: they round off small detail
    (toes) that a garment would not follow."""
    refine_after_lift: bool = False
    """Subdivide once more after the first lift, where an envelope stretched triangles."""


def fitted_surface(
    ctx: BodyContext,
    keep: Field,
    seeds: np.ndarray,
    offset: Callable[[np.ndarray, np.ndarray], np.ndarray],
    cfg: FittedSurfaceConfig = FittedSurfaceConfig(),
    envelope: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> FittedSurface:
    """Cut the skin where ``keep >= 0`` (the components nearest ``seeds (S, 3)``), refine it
    and lift it along smoothed normals by ``offset(points, normals) -> (N,)`` metres, then
    smooth it in rounds that each end pushing everything back out of the body (``cfg``).

    ``envelope(points, normals) -> points``, when given, runs after every push: a shape the
    garment must stay outside of besides the body (the convex hull of a foot for shoes).
    """
    body_field = keep(ctx.vertices)
    near = ctx.skin_faces[body_field[ctx.skin_faces].max(1) > -0.03]
    sub_v, sub_f, original = compact(ctx.vertices, near)
    dense_v, dense_f = subdivide_midpoint(sub_v, sub_f, cfg.subdivisions)
    clipped = clip_mesh(dense_v, dense_f, keep(dense_v))
    skin, faces, kept = keep_components(clipped.vertices, clipped.faces, seeds)
    src = clipped.src[kept]
    is_body_vertex = (src[:, 0] == src[:, 1]) & (src[:, 0] < len(sub_v))
    covered = np.unique(original[src[is_body_vertex, 0]])

    operator = smoothing_operator(len(skin), faces)
    base = taubin_smooth(skin, operator, cfg.skin_smoothing, lam=0.5, mu=0.0)
    normals = _unit(smooth_attribute(vertex_normals(base, faces), operator,
                                     cfg.normal_iterations))
    envelope = envelope or (lambda pts, n: pts)
    points = base + offset(base, normals)[:, None] * normals
    points = ctx.push_outside(envelope(points, normals), normals)
    if cfg.refine_after_lift:
        n = len(points)
        stacked, faces = subdivide_midpoint(np.concatenate([points, skin, normals], 1), faces, 1)
        points, skin, normals = stacked[:, :3], stacked[:, 3:6], _unit(stacked[:, 6:])
        points[n:] = ctx.push_outside(envelope(points[n:], normals[n:]), normals[n:])
        operator = smoothing_operator(len(points), faces)
    for _ in range(cfg.smooth_rounds):
        points = taubin_smooth(points, operator, cfg.bridge_iterations, lam=0.5, mu=0.0)
        points = taubin_smooth(points, operator, cfg.smooth_iterations)
        normals = _unit(vertex_normals(points, faces))
        points = ctx.push_outside(envelope(points, normals), normals)
    return FittedSurface(points, faces, skin, covered.astype(np.int64))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


# -- upper body ---------------------------------------------------------------------------


def slab_vertices(v: np.ndarray, y: float, half_x: float, half_y: float = 0.01,
                  fewest: int = 3) -> np.ndarray:
    """Vertices (n, 3) within ``half_y`` of height ``y`` and ``half_x`` of the midline; where
    fewer than ``fewest`` lie there (a body's vertices can straddle so thin a slab), the 8
    central vertices nearest that height."""
    central = v[np.abs(v[:, 0]) < half_x]
    dy = np.abs(central[:, 1] - y)
    inside = central[dy < half_y]
    return inside if len(inside) >= fewest else central[np.argsort(dy)[:8]]


@dataclass
class UpperFrame:
    """Landmarks of a T-posed body that the upper-garment fields use (metres)."""

    shoulder: dict[str, np.ndarray]
    wrist: dict[str, np.ndarray]
    arm_radius: float
    neck_center_z: float
    neck_half_x: float
    neck_half_z: float
    y_neck: float
    y_shoulder: float
    y_waist: float
    y_mid_thigh: float
    y_join: float
    z_mid: float

    @classmethod
    def of(cls, ctx: BodyContext) -> UpperFrame:
        v = ctx.vertices
        sh = {s: ctx.joint(f"{s}_shoulder") for s in ("left", "right")}
        wr = {s: ctx.joint(f"{s}_wrist") for s in ("left", "right")}
        s, r = _arm_coordinates(v, sh["left"], wr["left"])
        upper_arm = (s > 0.15) & (s < 0.35) & (r < 0.15)
        y_neck = float(ctx.joint("neck")[1])
        slab = slab_vertices(v, y_neck, 0.15)
        hip, knee = ctx.joint("left_hip")[1], ctx.joint("left_knee")[1]
        chest = slab_vertices(v, float(ctx.joint("spine3")[1]), 0.05)
        return cls(
            shoulder=sh,
            wrist=wr,
            arm_radius=float(np.percentile(r[upper_arm], 95)),
            neck_center_z=float(0.5 * (slab[:, 2].min() + slab[:, 2].max())),
            neck_half_x=float(np.abs(slab[:, 0]).max()),
            neck_half_z=float(0.5 * (slab[:, 2].max() - slab[:, 2].min())),
            y_neck=y_neck,
            y_shoulder=float(sh["left"][1]),
            y_waist=float(0.5 * (ctx.joint("spine2")[1] + ctx.joint("spine3")[1])),
            y_mid_thigh=float(0.5 * (hip + knee)),
            y_join=float(hip + 0.02),
            z_mid=float(0.5 * (chest[:, 2].min() + chest[:, 2].max())),
        )

    def hem_height(self, p: UpperParams) -> float:
        return self.y_waist + p.torso_length * (self.y_mid_thigh - self.y_waist)


def _arm_coordinates(points, shoulder, wrist) -> tuple[np.ndarray, np.ndarray]:
    """Fraction along the arm (0 shoulder, 1 wrist) and distance from the arm's axis."""
    axis = wrist - shoulder
    length = np.linalg.norm(axis)
    rel = points - shoulder
    along = rel @ axis / length
    radial = np.linalg.norm(rel - along[:, None] * (axis / length), axis=1)
    return along / length, radial


def upper_keep_field(frame: UpperFrame, p: UpperParams, y_cut: float) -> Field:
    """Sleeves to ``sleeve_length`` (armholes when 0), a neck hole, the body cut at ``y_cut``."""
    hole = frame.arm_radius + 0.035
    a = frame.neck_half_x + 0.015 + 0.03 * p.neckline_depth
    b = frame.neck_half_z + 0.015
    zn = frame.neck_center_z
    y_base = frame.y_neck - 0.35 * (frame.y_neck - frame.y_shoulder)
    depth = 0.15 * p.neckline_depth

    def keep(points: np.ndarray) -> np.ndarray:
        x, y, z = points.T
        sleeves = []
        for side in ("left", "right"):
            s, r = _arm_coordinates(points, frame.shoulder[side], frame.wrist[side])
            length = np.linalg.norm(frame.wrist[side] - frame.shoulder[side])
            sleeves.append(np.maximum((p.sleeve_length - s) * length, r - hole))
        rho = np.sqrt((x / a) ** 2 + (np.minimum(z - zn, 0.0) / b) ** 2)
        scoop = depth * clamp01(1 - (x / a) ** 2) * clamp01((z - zn) / 0.04)
        neck = np.maximum((rho - 1) * a, (y_base - scoop) - y)
        return np.minimum.reduce([sleeves[0], sleeves[1], neck, y - y_cut])

    return keep


def upper_offset(frame: UpperFrame, p: UpperParams, y_hem: float):
    """Offset (metres) of an upper garment at a skin point: grows toward the hem and cuffs."""
    y_chest = frame.y_shoulder - frame.arm_radius

    def distance(points: np.ndarray, y: np.ndarray | None = None) -> np.ndarray:
        y = points[:, 1] if y is None else y
        down = clamp01((y_chest - y) / max(y_chest - y_hem, 1e-3)) ** 1.5
        s = np.maximum(
            _arm_coordinates(points, frame.shoulder["left"], frame.wrist["left"])[0],
            _arm_coordinates(points, frame.shoulder["right"], frame.wrist["right"])[0],
        )
        return BASE_OFFSET + p.looseness * (0.008 + 0.045 * down + 0.02 * clamp01(s))

    return distance


def open_front_field(frame: UpperFrame, p: UpperParams) -> Field:
    """>= 0 except on the front within ``front_gap / 2`` of the midline."""

    def keep(points: np.ndarray) -> np.ndarray:
        return np.maximum(np.abs(points[:, 0]) - 0.5 * p.front_gap, frame.z_mid - points[:, 2])

    return keep


def upper_fitted(ctx: BodyContext, p: UpperParams) -> tuple[UpperFrame, FittedSurface, float]:
    """The body-hugging part of an upper garment, down to the hem or (for hems below the
    crotch) down to the hips, where a hanging tube takes over. Returns the cut height too."""
    frame = UpperFrame.of(ctx)
    y_hem = frame.hem_height(p)
    y_cut = max(y_hem, frame.y_join)
    offset = upper_offset(frame, p, y_hem)
    surface = fitted_surface(
        ctx,
        upper_keep_field(frame, p, y_cut),
        ctx.joint("spine3")[None],
        lambda pts, n: offset(pts),
        FittedSurfaceConfig(bridge_iterations=2),
    )
    return frame, surface, y_cut


# -- pants --------------------------------------------------------------------------------


def _leg_fraction(ctx: BodyContext, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fraction along the leg (0 hip joint, 1 ankle joint) of each point (its own side's leg)
    and the leg length."""
    out, lengths = np.empty(len(points)), np.empty(len(points))
    for side, on_side in (("left", points[:, 0] >= 0), ("right", points[:, 0] < 0)):
        hip, ankle = ctx.joint(f"{side}_hip"), ctx.joint(f"{side}_ankle")
        axis = ankle - hip
        out[on_side] = (points[on_side] - hip) @ axis / (axis @ axis)
        lengths[on_side] = np.linalg.norm(axis)
    return out, lengths


def pants_surface(ctx: BodyContext, p: PantsParams) -> FittedSurface:
    """From a waistband just above the pelvis down each leg to ``length`` of the leg."""
    y_top = float(ctx.joint("spine1")[1]) + 0.02

    def keep(points: np.ndarray) -> np.ndarray:
        fraction, length = _leg_fraction(ctx, points)
        return np.minimum(y_top - points[:, 1], (p.length - fraction) * length)

    def offset(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        fraction, _ = _leg_fraction(ctx, points)
        # Less looseness on the inner thighs, which face the other leg a few cm away.
        inward = clamp01(-np.sign(points[:, 0]) * normals[:, 0])
        loose = p.looseness * 0.04 * clamp01(fraction / 0.3) * (1 - 0.75 * inward)
        return BASE_OFFSET + loose

    return fitted_surface(
        ctx, keep, ctx.joint("pelvis")[None], offset,
        FittedSurfaceConfig(smooth_rounds=3, bridge_iterations=1),
    )


# -- shoes --------------------------------------------------------------------------------


def shoe_surface(ctx: BodyContext, p: ShoeParams, side: str) -> FittedSurface:
    """One shoe: the foot below an opening height, lifted off the skin and out of the convex
    hull of the foot (so it spans the toes and the arch as a shoe does), with a thicker sole
    and toe box."""
    sign = 1.0 if side == "left" else -1.0
    v = ctx.vertices
    ankle, knee, toe = (ctx.joint(f"{side}_{j}") for j in ("ankle", "knee", "foot"))
    foot = v[(sign * v[:, 0] > 0) & (v[:, 1] < ankle[1] + 0.05)]
    y_sole = float(foot[:, 1].min())
    ankle_height = ankle[1] - y_sole
    y_cut = (
        y_sole
        + (1 - p.height) * 0.75 * ankle_height
        + p.height * (ankle_height + 0.25 * (knee[1] - ankle[1]))
    )
    z_front = float(foot[:, 2].max())
    # The hull of the foot below the low-shoe opening: a boot's shaft above it follows the leg.
    y_hull = y_sole + 0.75 * ankle_height
    # Qhull's merged facets (C-0.001) leave foot points up to ~2.5 mm outside a third as
    # many planes; the 8 mm envelope margin covers that.
    hull = ConvexHull(v[(sign * v[:, 0] > 0) & (v[:, 1] <= y_hull)], qhull_options="C-0.001")
    plane_n, plane_b = hull.equations[:, :3], -hull.equations[:, 3]  # n . x <= b inside

    def keep(points: np.ndarray) -> np.ndarray:
        return np.minimum(y_cut - points[:, 1], sign * points[:, 0])

    def offset(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        sole = clamp01((-normals[:, 1] - 0.5) * 2.0)
        toe_box = clamp01((points[:, 2] - toe[2]) / max(z_front - toe[2], 1e-3))
        return 0.005 + 0.008 * sole + 0.004 * toe_box

    # The foot's axis (heel to toes, at mid-foot height): points inside the hull go out to
    # it along the ray from their nearest axis point, a fold-free map of the foot onto it.
    heel = np.array([ankle[0], y_sole + 0.4 * ankle_height, float(foot[:, 2].min()) + 0.03])
    tip = np.array([toe[0], y_sole + 0.35 * ankle_height, z_front - 0.04])

    def envelope(points: np.ndarray, normals: np.ndarray, margin: float = 0.008) -> np.ndarray:
        inside = np.flatnonzero((points @ plane_n.T - plane_b[None]).max(1) < margin)
        p, axis = points[inside], tip - heel
        u = np.clip((p - heel) @ axis / (axis @ axis), 0.0, 1.0)
        origin = heel + u[:, None] * axis
        ray = p - origin
        length = np.linalg.norm(ray, axis=1)
        ray = np.where(
            length[:, None] > 1e-9, ray / np.maximum(length, 1e-12)[:, None], normals[inside]
        )
        facing = ray @ plane_n.T
        gap = plane_b[None] + margin - origin @ plane_n.T  # > 0: the origin is inside
        with np.errstate(divide="ignore"):
            exit_t = np.where(facing > 1e-9, gap / facing, np.inf).min(1)
        out = points.copy()
        out[inside] = origin + np.maximum(exit_t, length)[:, None] * ray
        return out

    return fitted_surface(
        ctx,
        keep,
        toe[None],
        offset,
        FittedSurfaceConfig(
            subdivisions=0, smooth_rounds=2, skin_smoothing=4, refine_after_lift=True
        ),
        envelope=envelope,
    )
