"""Refine a body estimate so that its projection agrees with the person's segmentation.

Body estimators are a few degrees off per joint; along a kinematic chain that moves feet
and head by centimetres, which costs small garments (shoes, hair) most of their overlap.
This fit moves the pose and translation (not the shape) with image terms, all in pixels and
differentiable through the projection of the body's vertices:

- outside: every vertex projected onto a background pixel pays that pixel's distance to the
  nearest non-background pixel (a distance transform, sampled bilinearly). Pixels of other
  people and unowned labelled pixels are not background: the body may be hidden there; nor
  is what lies beyond the frame, which is unseen.
- cover: every "cover" pixel (the person's skin and body-hugging garments: loose ones, a
  skirt, a coat, hair, may stand off the body) pays its distance to the nearest projected
  vertex (KD-tree in 2D; the index carries no gradient, the distance does).
- parts (optional): the segmentation also says where some parts of the body are (the face,
  the arms' and legs' skin, shoes): each such pixel pays its distance to the nearest
  projected vertex of that part's region (the head, the arms and hands, ...). The whole-body
  cover term lets any vertex reach a pixel, so a hand could stay on the shirt while the
  forearm covered the arm's pixels; this pulls the hand (and feet, head) themselves.

All terms are divided by the person's height in the image / 100 (pixels of the cover
mask's extent), so they are in "percent of the person" and the priors mean the same at every
resolution: ``pose_prior * |theta - theta_0|^2`` and ``transl_prior * |t - t_0|^2`` (depth is
barely observable in one image, so the translation is held more firmly along the camera axis).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree

from smplicit.body.base import BodyModel
from smplicit.body.lbs import axis_angle_to_matrix
from smplicit.geometry.camera import Camera, project_points
from smplicit.geometry.image_ops import distance_to_zero

__all__ = ["SilhouetteFitConfig", "SilhouetteFitResult", "SilhouetteTargets",
           "refine_to_silhouette"]

_MIN_PART_PIXELS = 10  # a body part seen on fewer pixels says too little to pull on


@dataclass(frozen=True)
class SilhouetteFitConfig:
    """How a body is moved onto its silhouette."""

    iterations: int = 100
    """Adam iterations (0 turns the refinement off)."""
    lr: float = 0.01
    """Adam learning rate (radians; the translation's is ``lr`` metres)."""
    outside_weight: float = 1.0
    """Weight of the outside term (mean distance, % of the person's height)."""
    cover_weight: float = 1.0
    """Weight of the cover term (mean distance, % of the person's height)."""
    cover_pixels: int = 3000
    """Cover pixels drawn once per person."""
    part_weight: float = 1.0
    """Weight of each body part's term (mean distance, % of the person's height; 0 turns the
    parts off)."""
    part_pixels: int = 500
    """Pixels drawn once per person and body part."""
    part_gate: float = 1.0
    """A part is refined only when 90 % of its pixels are not within this much (% of the
    person's height) of its vertices at the start: a part already in place is left alone
    (ungated, the parts pulled exact bodies off their place)."""
    pose_prior: float = 2.0
    """Weight of |pose - estimate|^2 (radians^2, summed over joints)."""
    transl_prior: float = 30.0
    """Weight of |transl - estimate|^2 across the image plane (metres^2).

    ``iterations``, ``pose_prior`` and this were tuned together on the mean 2D vertex
    error to the true bodies, on noisy estimates and on exact ones (where every pixel moved
    is drift): weaker priors fit noisy bodies a little better and pull exact ones off."""
    depth_prior: float = 2000.0
    """Weight of the squared translation change along the camera axis (metres^2)."""
    upright_prior: float = 50.0
    """Weight of the squared tilt (radians^2) of the body's up axis (the root's +Y) from the
    scene's up, where the caller gives one: a lean towards the camera barely changes the
    silhouette, so without it the estimate's lean stays (0 turns it off). People stand
    upright; against ``pose_prior`` 2 this keeps 4 % of an estimate's lean that the image
    does not correct. A person bending over or lying down is pulled up too: turn it off for
    such images."""
    seed: int = 0


@dataclass
class SilhouetteFitResult:
    """The refined parameters and the image terms before and after (mean pixels)."""

    pose: torch.Tensor
    """(1, 24, 3)."""
    transl: torch.Tensor
    """(1, 3)."""
    outside_px: tuple[float, float]
    cover_px: tuple[float, float]
    parts_px: tuple[float, float] = (0.0, 0.0)
    """Summed over the parts refined."""
    parts_refined: int = 0
    """Parts out of place at the start (the others were gated off)."""


def _sample(image: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of an (H, W) image at pixel positions uv (N, 2) (x, y; centres at
    +0.5), zero outside the image: what lies beyond the frame is unseen, not background."""
    H, W = image.shape
    grid = torch.stack([uv[:, 0] / W * 2 - 1, uv[:, 1] / H * 2 - 1], -1)[None, None]
    inside = ((uv[:, 0] >= 0) & (uv[:, 0] <= W) & (uv[:, 1] >= 0) & (uv[:, 1] <= H)).float()
    return F.grid_sample(image[None, None], grid, align_corners=False, padding_mode="border")[
        0, 0, 0] * inside


@dataclass
class SilhouetteTargets:
    """What one person's body should agree with in the image."""

    background: np.ndarray
    """(H, W) bool: pixels where no body may project."""
    cover: np.ndarray
    """(H, W) bool: pixels the body should reach."""
    parts: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    """[(pixels (H, W) bool, vertices (V,) bool)]: pixels that those vertices (a body region)
    should reach, e.g. the face and the head, shoes and the feet; a part on fewer than 10
    pixels, or already in place (``SilhouetteFitConfig.part_gate``), is skipped."""


def _gated_parts(parts: list[tuple[np.ndarray, np.ndarray]], uv0: torch.Tensor,
                 per_cent: float, cfg: SilhouetteFitConfig, rng: np.random.Generator,
                 ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(pixel positions (n, 2), vertex indices (m,)) of the parts out of place at the start
    (``uv0`` (V, 2): the estimate's projected vertices)."""
    terms = []
    for pixels, vertices in parts:
        py, px = np.nonzero(pixels)
        index = np.flatnonzero(vertices)
        if len(px) < _MIN_PART_PIXELS or len(index) == 0:
            continue
        part_uv = np.stack([px + 0.5, py + 0.5], 1).astype(np.float32)
        # A part already in place is left to the whole-body terms: at the true body 90 % of
        # a part's pixels lie within 0.3-0.7 % of the height of its vertices, and pulling
        # them closer still only moves the body off (see ``part_gate``).
        reach, _ = cKDTree(uv0[index].numpy()).query(part_uv, workers=-1)
        if np.percentile(reach, 90) < cfg.part_gate * per_cent:
            continue
        take = rng.choice(len(px), size=min(cfg.part_pixels, len(px)), replace=False)
        terms.append((torch.from_numpy(part_uv[take]), torch.from_numpy(index)))
    return terms


def _reach(pixels_uv: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Mean smoothed distance (pixels) from each of ``pixels_uv`` (n, 2) to the nearest of
    ``uv`` (m, 2); the nearest is found without gradient, the distance carries it."""
    _, nn = cKDTree(uv.detach().numpy()).query(pixels_uv.numpy(), workers=-1)
    d = (pixels_uv - uv[torch.from_numpy(nn)]).norm(dim=-1)
    return torch.sqrt(d**2 + 1.0).mean() - 1.0


def tilt_squared(pose: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """Squared tilt (radians^2, small-angle: 2 (1 - cos)) of the body's up axis, the root
    rotation of ``pose`` (1, 24, 3) applied to +Y, from ``up`` (3,) (unit)."""
    return 2.0 * (1.0 - axis_angle_to_matrix(pose[0, 0])[:, 1] @ up)


def refine_to_silhouette(body: BodyModel, shape: torch.Tensor, pose: torch.Tensor,
                         transl: torch.Tensor, camera: Camera, targets: SilhouetteTargets,
                         cfg: SilhouetteFitConfig | None = None,
                         up: torch.Tensor | None = None) -> SilhouetteFitResult:
    """Refine one person's pose and translation against the image (see the module doc).

    Args:
        body: the body model; shape (1, S), pose (1, 24, 3), transl (1, 3): the estimate.
        camera: the image's camera.
        targets: the person's background, cover pixels and body parts.
        cfg: settings.
        up: (3,) unit world up the body should stand along (``cfg.upright_prior``); None:
            no upright term.
    Returns:
        The refined parameters (the estimate itself when there is nothing to fit).
    """
    cfg = cfg or SilhouetteFitConfig()
    pose0, transl0 = pose.detach().clone(), transl.detach().clone()
    ys, xs = np.nonzero(targets.cover)
    if cfg.iterations <= 0 or len(xs) < 20:
        return SilhouetteFitResult(pose0, transl0, (0.0, 0.0), (0.0, 0.0))
    outside = torch.from_numpy(distance_to_zero(targets.background).astype(np.float32))
    rng = np.random.default_rng(cfg.seed)
    pick = rng.choice(len(xs), size=min(cfg.cover_pixels, len(xs)), replace=False)
    cover_uv = torch.from_numpy(np.stack([xs[pick] + 0.5, ys[pick] + 0.5], 1).astype(
        np.float32))
    axis = torch.tensor(camera.R_array[2], dtype=torch.float32)  # the camera's depth axis
    per_cent = max(float(ys.max() - ys.min() + 1), 1.0) / 100.0  # pixels per % of the height
    part_terms = []
    if targets.parts:
        with torch.no_grad():
            uv0 = project_points(body(shape.detach(), pose0, transl0).vertices, camera)[0][0]
        part_terms = _gated_parts(targets.parts, uv0, per_cent, cfg, rng)
    pose_p = pose0.clone().requires_grad_(True)
    transl_p = transl0.clone().requires_grad_(True)
    opt = torch.optim.Adam([pose_p, transl_p], lr=cfg.lr)
    shape = shape.detach()  # the shape is not refined
    history = []
    for it in range(cfg.iterations + 1):
        uv = project_points(body(shape, pose_p, transl_p).vertices, camera)[0][0]
        out_px, cov_px = _sample(outside, uv).mean(), _reach(cover_uv, uv)
        part_px = torch.zeros(())
        for part_uv, index in part_terms:
            part_px = part_px + _reach(part_uv, uv[index])
        history.append((float(out_px.detach()), float(cov_px.detach()),
                        float(part_px.detach())))
        if it == cfg.iterations:
            break
        dt = transl_p - transl0
        along = (dt @ axis) ** 2
        loss = ((cfg.outside_weight * out_px + cfg.cover_weight * cov_px
                 + cfg.part_weight * part_px) / per_cent
                + cfg.pose_prior * ((pose_p - pose0) ** 2).sum()
                + cfg.transl_prior * ((dt**2).sum() - along.sum()) + cfg.depth_prior * along.sum())
        if up is not None and cfg.upright_prior > 0:
            loss = loss + cfg.upright_prior * tilt_squared(pose_p, up)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return SilhouetteFitResult(pose_p.detach(), transl_p.detach(),
                               (history[0][0], history[-1][0]), (history[0][1], history[-1][1]),
                               (history[0][2], history[-1][2]), len(part_terms))
