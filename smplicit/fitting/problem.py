"""The ray problem of one garment: rays through its pixels and negative pixels near the person,
sampled in depth and pulled back to the canonical pose (``build_problem``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from smplicit.body import BodyOutput
from smplicit.core.model import SMPLicit
from smplicit.fitting.config import FitConfig
from smplicit.fitting.decoder import point_branch, point_branch_features
from smplicit.geometry.camera import Camera, canonical_depth_axis

# How far from the canonical body a garment's surface can be, metres (skirts flare, hair hangs).
REACH = {"upper": 0.12, "pants": 0.12, "skirt": 0.35, "hair": 0.25, "shoes": 0.06}


@dataclass
class GarmentTarget:
    """What the image says about one garment of one person.

    positive, negative: (H, W) bool; pixels in neither are unknown. person_negative
    (H, W) bool or None: the negative pixels that belong to the person (other classes, skin),
    sampled apart with ``FitConfig.person_fraction``.
    """

    garment_class: str
    cluster: str
    positive: np.ndarray
    negative: np.ndarray
    person_negative: np.ndarray | None = None


@dataclass
class BodyDepth:
    """The bodies as the camera sees them, per pixel of the image.

    depth: (H, W) camera-z of the nearest body surface per pixel (inf where none);
    visible: (H, W) bool pixels where this person's body is the nearest surface.
    """

    depth: np.ndarray
    visible: np.ndarray


@dataclass
class FitProblem:
    target: GarmentTarget
    canon_points: torch.Tensor  # (N, 3)
    pixel: torch.Tensor  # (N,) int64 flat pixel index
    is_positive: torch.Tensor  # (N,) bool
    features: torch.Tensor  # (N, 312) z-independent part of fc0
    cluster_verts: torch.Tensor  # (1, K, 3)
    uv: np.ndarray  # (N, 2) for debug pictures
    iso_mm: float  # the level this garment is meshed at
    point_mlp: tuple[torch.Tensor, ...]  # the point branch (``point_branch``)
    mirrored: torch.Tensor  # (N,) bool: points read at their mirror image (the right shoe)
    depth_axis: torch.Tensor  # (3,) the camera's axis in the canonical frame: offsets avoid it


def pixel_rays(camera: Camera, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame origin (3,) and unit directions (n, 3) of rays through pixel centres."""
    K_inv = np.linalg.inv(camera.K)
    pix = np.stack([cols + 0.5, rows + 0.5, np.ones(len(rows))], 1)  # (n, 3)
    d_cam = pix @ K_inv.T
    R, t = camera.R_array, camera.t_array
    d_world = d_cam @ R  # R^T d
    d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
    return -R.T @ t, d_world


def reference_depth(depth: np.ndarray, body_visible: np.ndarray) -> np.ndarray:
    """Per pixel, this person's body depth there, or at the nearest pixel of their body."""
    from scipy.ndimage import distance_transform_edt

    if not body_visible.any():
        return np.full(depth.shape, np.nan)
    _, (iy, ix) = distance_transform_edt(~body_visible, return_indices=True)
    return depth[iy, ix]


def _ray_pixels(target: GarmentTarget, body_visible: np.ndarray, cfg: FitConfig,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Pixels of one garment's rays, rows and cols (n,), its own (positive) ones first, and
    how many of those there are; None without pixels. body_visible: (H, W) bool."""
    pos_r, pos_c = np.nonzero(target.positive)
    if len(pos_r) == 0:
        return None
    # Negative pixels worth looking at: near this person (the garment could plausibly be there).
    ys, xs = np.nonzero(target.positive | body_visible)
    pad = 25
    box = np.zeros_like(target.negative)
    box[max(ys.min() - pad, 0):ys.max() + pad, max(xs.min() - pad, 0):xs.max() + pad] = True
    # Negative rays: a share from a band around the garment's outline, where the silhouette
    # is decided; a share through the person's own other pixels (where a wrong sleeve or a
    # closed jacket shows); the rest anywhere near the person.
    from scipy.ndimage import binary_dilation

    band = binary_dilation(target.positive, iterations=cfg.boundary_band_px) & target.negative
    own = (np.zeros_like(band) if target.person_negative is None or cfg.person_fraction <= 0
           else target.person_negative & target.negative & ~band)
    pick = rng.permutation(len(pos_r))[: cfg.positive_rays]
    pos_r, pos_c = pos_r[pick], pos_c[pick]
    n_band = round(cfg.negative_rays * cfg.band_fraction)
    n_own = min(round(cfg.negative_rays * cfg.person_fraction), int(own.sum()))
    groups = ((band, n_band), (own, n_own),
              (target.negative & box & ~band & ~own, cfg.negative_rays - n_band - n_own))
    neg_r, neg_c = [], []
    for region, n in groups:
        rr, cc = np.nonzero(region)
        sel = rng.permutation(len(rr))[:max(n, 0)]
        neg_r.append(rr[sel])
        neg_c.append(cc[sel])
    neg_r, neg_c = np.concatenate(neg_r), np.concatenate(neg_c)
    return np.r_[pos_r, neg_r], np.r_[pos_c, neg_c], len(pos_r)


def _ray_samples(camera: Camera, bodies: BodyDepth, rows: np.ndarray, cols: np.ndarray,
                 reach: float, cfg: FitConfig, rng: np.random.Generator,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``cfg.samples_per_ray`` (S) stratified points on each of the n rays through pixels
    (rows, cols) (n,): world points (n, S, 3), their camera-z depth (n, S) and whether a body
    hides them (n, S) bool. The band runs from ``reach`` in front of the person's body to
    just behind its visible surface (off the body, around the nearest body pixel's depth)."""
    depth, body_visible = bodies.depth, bodies.visible
    n_rays, S = len(rows), cfg.samples_per_ray
    ref = reference_depth(depth, body_visible)[rows, cols]
    on_body = body_visible[rows, cols]
    near = ref - reach
    far = np.where(on_body, ref + cfg.depth_margin, ref + reach)
    t = (np.arange(S)[None] + rng.random((n_rays, S))) / S  # stratified in [0, 1)
    # On the body, garments hug it: samples are quadratically denser towards the body's
    # surface (sub-millimetre spacing there), so that the closest sample to a tight garment's
    # surface is close and min |C| can reach ~0 without fattening the field. Off the body the
    # garment could be anywhere in the band: uniform.
    t = np.where(on_body[:, None], 1.0 - (1.0 - t) ** 2, t)
    z = near[:, None] + t * (far - near)[:, None]  # camera-z depth of each sample
    origin, dirs = pixel_rays(camera, rows, cols)
    cos = dirs @ camera.R_array[2]  # camera z per unit length along the ray
    world = origin + dirs[:, None, :] * (z / cos[:, None])[..., None]  # (n_rays, S, 3)
    hidden = z > depth[rows, cols][:, None] + cfg.depth_margin
    return world, z, hidden


def build_problem(model: SMPLicit, shape, posed: BodyOutput, target: GarmentTarget,
                  camera: Camera, bodies: BodyDepth, cfg: FitConfig,
                  rng: np.random.Generator) -> FitProblem | None:
    """Ray samples of one garment, pulled back to the canonical pose; None without pixels.

    Rays go through up to ``cfg.positive_rays`` pixels of the garment and
    ``cfg.negative_rays`` negative pixels near the person; each carries
    ``cfg.samples_per_ray`` stratified points in a depth band around the person's body
    (from ``REACH`` in front of it to just behind its visible surface; off the body, around
    the nearest body pixel's depth). Points hidden by any body are dropped.
    """
    body = model.body
    pixels = _ray_pixels(target, bodies.visible, cfg, rng)
    if pixels is None:
        return None
    rows, cols, n_pos = pixels
    n_rays, S = len(rows), cfg.samples_per_ray
    world, z, hidden = _ray_samples(camera, bodies, rows, cols, REACH[target.cluster], cfg, rng)
    spec = model.spec(target.cluster)
    with torch.no_grad():
        canon = body.canonical(shape, spec.canonical_pose)
        pts = body.unskin_points(torch.from_numpy(world.reshape(1, -1, 3)).float(), canon,
                                 posed)[0]
    keep = torch.from_numpy(~hidden.reshape(-1) & np.isfinite(z).reshape(-1))
    ray = torch.arange(n_rays).repeat_interleave(S)
    is_pos = ray < n_pos
    pts, ray, is_pos = pts[keep], ray[keep], is_pos[keep]
    if not is_pos.any():
        return None
    # From the garment's own rays: the negative ones reach over the whole person.
    depth_axis = canonical_depth_axis(
        pts[is_pos], torch.from_numpy(world.reshape(-1, 3)).float()[keep][is_pos], camera)
    mirrored = torch.zeros(len(pts), dtype=torch.bool)
    if target.cluster == "shoes":  # right-foot points read the left shoe's field, mirrored
        mirrored = pts[:, 0] < 0
        pts = pts * torch.where(mirrored[:, None], torch.tensor([-1.0, 1, 1]), torch.ones(3))
    weights = model.cluster(target.cluster)
    cverts = model.cluster_verts(target.cluster, shape)
    uv = np.stack([cols, rows], 1)[ray.numpy()] + 0.5
    mlp = point_branch(weights.decoder, cverts)
    with torch.no_grad():
        features = point_branch_features(mlp, pts)
    return FitProblem(
        target=target, canon_points=pts, pixel=ray, is_positive=is_pos, features=features,
        cluster_verts=cverts, uv=uv,
        iso_mm=model.mesh_iso_mm(target.cluster, shape, cfg.mesh_resolution),
        point_mlp=mlp, mirrored=mirrored, depth_axis=depth_axis,
    )
