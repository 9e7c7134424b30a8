"""Fitting the body model to a clothed scan: the first step of ``scan.fit``.

Two steps, both Adam on the body's parameters with nearest-point correspondences recomputed
every iteration (KD-trees; indices carry no gradient, distances do):

1. **Search** (``scan.search``): turns, arm and leg starts fitted side by side on a
   vertex subset with a truncated Chamfer distance to the scan.
2. **Refinement** of the ``search_keep`` best (raced for ``race_iterations``, the best goes
   on), with the shape free, on the whole body (``BodyObjective``)::

       L = skin_weight   * mean_skin  rho(|d_i|, skin_reach)        point-to-plane, skin points
         + inside_weight * mean_cloth relu(-d_i)                    clothed points not inside
         + pull_weight   * mean_cloth min(relu(d_i), pull_reach)    ... but the body close under
         + coverage_weight * mean_v min(|v - nn_scan(v)|, coverage_reach)
         + joint_weight * mean_k |J_k - J*_k|                       (with joints)
         + pose_prior |theta - theta_0|^2 + shape_prior |beta - beta_0|^2 + limits

   d_i is the offset of scan point i along the normal of its nearest body vertex (positive
   outside the body); rho(d, r) = r log(1 + d / r) is robust and never flat. Unlabelled
   points are kept out of the body as clothed ones; near the head, hands and feet they
   pull it as skin does (``unknown_pull_weight``), elsewhere as clothes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from smplicit.body import BodyModel
from smplicit.geometry.layers import vertex_normals
from smplicit.scan.search import ARM_STARTS, search_body


@dataclass(frozen=True)
class BodyFitConfig:
    """Fitting the body's shape, pose and translation to a scan."""

    turns: int = 8
    """Global turns about the vertical axis tried by the search, evenly over 360 degrees."""
    arm_styles: tuple[str, ...] = tuple(ARM_STARTS)
    """Arm starts tried by the search, every left/right pair (``ARM_STARTS``)."""
    search_iterations: int = 20
    """Adam iterations of each search round (half of the first round rigid)."""
    search_vertices: int = 400
    """Body vertices (farthest-point subset) the search compares with the scan."""
    search_points: int = 1500
    """Scan points (random subset) the search compares with the body."""
    search_lr: float = 0.04
    """Adam learning rate of the search (radians, metres)."""
    search_turns_kept: int = 3
    """Best turns of the first search round whose arm starts the second round tries."""
    search_keep: int = 2
    """Best search starts that are refined for ``race_iterations``; the best of them goes
    on alone."""
    race_iterations: int = 15
    """Refinement iterations of the ``search_keep`` best starts side by side."""
    iterations: int = 100
    """Adam iterations of the refinement (``race_iterations`` of them for each kept start)."""
    points: int = 6000
    """Scan points (random subset) of the refinement."""
    coverage_vertices: int = 1500
    """Body vertices (farthest-point subset) of the coverage term."""
    lr: float = 0.03
    """Adam learning rate of the refinement's pose (radians) and translation (metres)."""
    shape_lr_factor: float = 5.0
    """The shape's learning rate is this times ``lr`` (Anny: on the phenotypes' logits)."""
    final_lr_ratio: float = 0.1
    """The learning rates decay exponentially to this share of theirs by the last iteration
    (Adam at a fixed rate keeps jittering around the optimum)."""
    skin_weight: float = 1.0
    """Weight of the skin points' point-to-plane distance."""
    skin_reach: float = 0.01
    """Metres beyond which a skin point's distance grows only logarithmically (outliers,
    wrong labels; ``_robust``): a wrong limb still costs more the farther it is."""
    inside_weight: float = 2.0
    """Weight of clothed points inside the body (a body never pokes through its clothes)."""
    pull_weight: float = 0.05
    """Weight of clothed points' distance outside the body: the body sits just under the
    clothes, weakly, since loose clothes stand off it."""
    pull_reach: float = 0.05
    """Metres beyond which the pull stops growing (a skirt stands far off the legs)."""
    unknown_pull_weight: float = 1.0
    """Weight of the robust distance (``rho`` as the skin's) outside the body of unlabelled
    points nearest the head, hands and feet, which are mostly bare: they hold the body's
    size. Elsewhere unlabelled points pull as clothed ones. With the clothes' weak pull
    everywhere the body shrank (9 in 10 head points more than 8 mm off it on the tuning
    scans); with the strong one everywhere it swelled onto tight clothes, which the
    labelling then took for skin."""
    coverage_weight: float = 0.2
    """Weight of the body vertices' distance to the scan (limbs must stay on the scan)."""
    coverage_reach: float = 0.03
    """Metres beyond which a body vertex's distance to the scan stops growing (holes,
    unseen soles, legs under a skirt); the search's body-to-scan term too."""
    joint_weight: float = 1.0
    """Weight of the mean 3D joint distance, metres (only with joints)."""
    pose_prior: float = 1e-4
    """Weight of |pose - start pose|^2 over the body joints (radians^2): weak, the start
    is the search's rough guess."""
    shape_prior: float = 1e-3
    """Weight of |shape - start shape|^2."""
    limit_weight: float = 1.0
    """Weight of the squared excess over the joint limits (``synth.poses.limits_array``)."""
    seed: int = 0
    """Seed of the point subsets."""


@dataclass
class BodyFit:
    """The fitted body and how it fits."""

    shape: torch.Tensor
    """(1, S) shape parameters."""
    pose: torch.Tensor
    """(1, 24, 3) axis-angle."""
    transl: torch.Tensor
    """(1, 3) metres."""
    loss: float
    """Final refinement objective."""
    start: str
    """The search start it came from, e.g. ``turn 45 deg, arms down/bent``."""
    skin_residual_mm: float | None
    """Mean |point-to-plane distance| of the skin points (None: no skin labels)."""
    inside_fraction: float
    """Share of the clothed and unlabelled points inside the body (beyond 3 mm)."""


@dataclass(frozen=True, eq=False)
class BodyStart:
    """Where one refinement starts from."""

    pose: torch.Tensor
    """(1, 24, 3) axis-angle: the start and the pose prior."""
    transl: torch.Tensor
    """(1, 3) metres."""
    name: str = ""
    """The search start it came from (``BodyFit.start``)."""
    shape: torch.Tensor | None = None
    """(1, S) start shape; None starts from the shape prior."""


def start_shape(body: BodyModel) -> torch.Tensor:
    """(1, S) where the shape starts and what its prior pulls to: for Anny the middle of
    the adult shapes the garment models are trained on; the model's default otherwise."""
    if body.name == "anny":
        from smplicit.body import SHAPE_HI, SHAPE_LO

        return torch.tensor((SHAPE_LO + SHAPE_HI) / 2, dtype=torch.float32)[None]
    return body.default_shape(1)


def shape_maps(body: BodyModel):
    """(to_shape, from_shape): Anny's phenotypes live in [0, 1] and are fitted as logits."""
    if body.name == "anny":
        return torch.sigmoid, lambda s: torch.logit(s.clamp(1e-3, 1 - 1e-3))
    return (lambda u: u), (lambda s: s)


def limit_penalty(pose: torch.Tensor) -> torch.Tensor:
    """(B,) summed squared excess of the body joints (B, 24, 3) over their limits."""
    from smplicit.synth.poses import limits_array

    lo, hi = (pose.new_tensor(np.nan_to_num(a, posinf=1e3, neginf=-1e3)) for a in limits_array())
    return (torch.relu(pose - hi) ** 2 + torch.relu(lo - pose) ** 2)[:, 1:].sum((1, 2))


def _robust(d: torch.Tensor, scale: float) -> torch.Tensor:
    """scale * log(1 + d / scale) of distances d >= 0: d near 0, slowly growing beyond."""
    return scale * torch.log1p(d / scale)


def _labels_or_unknown(labels: np.ndarray | None, n: int) -> np.ndarray:
    return np.full(n, -1, np.int64) if labels is None else np.asarray(labels, np.int64)


class BodyObjective:
    """The refinement objective (the module doc) of one scan, for any (shape, pose, transl).

    points (N, 3) world metres; labels (N,) ids (0 skin, > 0 garments, -1 unlabelled) or
    None; shape0 (1, S) and pose0 (1, 24, 3) the priors' centres; joints (24, 3) metres
    with NaN rows, or None.
    """

    def __init__(self, body: BodyModel, points: np.ndarray, labels: np.ndarray | None,
                 cfg: BodyFitConfig, shape0: torch.Tensor, pose0: torch.Tensor,
                 joints: np.ndarray | None = None):
        rng = np.random.default_rng(cfg.seed + 1)
        labels = _labels_or_unknown(labels, len(points))
        pick = rng.choice(len(points), min(cfg.points, len(points)), replace=False)
        self.body, self.cfg, self.shape0, self.pose0 = body, cfg, shape0, pose0
        self.points = points
        self.pts = torch.from_numpy(points[pick].astype(np.float32))
        lab = torch.from_numpy(labels[pick])
        self.skin, self.cloth, self.unknown = lab == 0, lab > 0, lab < 0
        self.scan_tree = cKDTree(points)
        from smplicit.body.joints import PART

        bare = [PART[p] for p in ("head", "left_hand", "right_hand", "left_foot", "right_foot")]
        self.bare_part = torch.isin(body.part_labels, torch.tensor(bare))  # (V,) bool
        self.cover_idx = body.spread_vertices(cfg.coverage_vertices)
        self.faces = body.faces.numpy()
        self.joint_t = self.joint_mask = None
        if joints is not None:
            self.joint_t = torch.from_numpy(np.nan_to_num(joints).astype(np.float32))
            self.joint_mask = torch.from_numpy(np.isfinite(joints).all(1))
        self.offset = torch.zeros(len(self.pts))
        """(P,) the last call's normal offsets of the point subset, metres."""

    def __call__(self, shape: torch.Tensor, pose: torch.Tensor, transl: torch.Tensor,
                 out=None) -> torch.Tensor:
        """Scalar objective of shape (1, S), pose (1, 24, 3), transl (1, 3); ``out`` the
        posed body when the caller has it already."""
        cfg, pts = self.cfg, self.pts
        out = self.body(shape, pose, transl) if out is None else out
        verts = out.vertices[0]
        v_np = verts.detach().numpy()
        normals = torch.from_numpy(vertex_normals(v_np, self.faces).astype(np.float32))
        _, nn = cKDTree(v_np).query(pts.numpy(), workers=1)
        nn = torch.from_numpy(nn)
        offset = ((pts - verts[nn]) * normals[nn]).sum(1)  # (P,) + outside
        self.offset = offset.detach()
        loss = pts.new_zeros(())
        if self.skin.any():
            loss = loss + cfg.skin_weight * _robust(offset[self.skin].abs(), cfg.skin_reach).mean()
        if self.cloth.any():
            d = offset[self.cloth]
            loss = loss + cfg.inside_weight * torch.relu(-d).mean()
            loss = loss + cfg.pull_weight * torch.relu(d).clamp_max(cfg.pull_reach).mean()
        if self.unknown.any():  # skin or clothes: kept out of the body, pulled as either
            d = offset[self.unknown]
            bare = self.bare_part[nn[self.unknown]]  # head, hands, feet: mostly bare
            loss = loss + cfg.inside_weight * torch.relu(-d).mean()
            pull = torch.where(bare, cfg.unknown_pull_weight * _robust(torch.relu(d),
                                                                     cfg.skin_reach),
                               cfg.pull_weight * torch.relu(d).clamp_max(cfg.pull_reach))
            loss = loss + pull.mean()
        cover = verts[self.cover_idx]
        _, nn_s = self.scan_tree.query(cover.detach().numpy(), workers=1)
        target = torch.from_numpy(self.points[nn_s].astype(np.float32))
        loss = loss + cfg.coverage_weight * (cover - target).norm(dim=1).clamp_max(
            cfg.coverage_reach).mean()
        if self.joint_t is not None:
            loss = loss + cfg.joint_weight * (out.joints[0, self.joint_mask]
                                              - self.joint_t[self.joint_mask]).norm(dim=1).mean()
        loss = loss + cfg.pose_prior * ((pose[:, 1:] - self.pose0[:, 1:]) ** 2).sum()
        loss = loss + cfg.shape_prior * ((shape - self.shape0) ** 2).sum()
        return loss + cfg.limit_weight * limit_penalty(pose).sum()

    def residuals(self) -> tuple[float | None, float]:
        """(mean |offset| of the skin points in mm or None, share of clothed points more
        than 3 mm inside the body) at the last call."""
        d = self.offset
        skin = float(d[self.skin].abs().mean() * 1000) if self.skin.any() else None
        clothed = self.cloth | self.unknown
        inside = float((d[clothed] < -0.003).float().mean()) if clothed.any() else 0.0
        return skin, inside


def refine_body(body: BodyModel, points: np.ndarray, labels: np.ndarray | None,
                cfg: BodyFitConfig, shape0: torch.Tensor, start: BodyStart,
                joints: np.ndarray | None = None, iterations: int | None = None) -> BodyFit:
    """The refinement step (``BodyObjective``, see the module doc) from one start: shape0
    (1, S) the shape prior (and start, unless ``start.shape``); ``iterations`` None runs
    ``cfg.iterations``."""
    objective = BodyObjective(body, points, labels, cfg, shape0, start.pose, joints)
    to_shape, from_shape = shape_maps(body)
    u = from_shape(shape0 if start.shape is None else start.shape).clone().requires_grad_(True)
    pose = start.pose.clone().requires_grad_(True)
    transl = start.transl.clone().requires_grad_(True)
    opt = torch.optim.Adam([{"params": [u], "lr": cfg.lr * cfg.shape_lr_factor},
                            {"params": [pose, transl]}], lr=cfg.lr)
    n_iter = cfg.iterations if iterations is None else iterations
    base_lrs = [g["lr"] for g in opt.param_groups]
    for it in range(n_iter + 1):
        for g, base in zip(opt.param_groups, base_lrs):  # exponential decay to final_lr_ratio
            g["lr"] = base * cfg.final_lr_ratio ** (it / max(n_iter, 1))
        loss = objective(to_shape(u), pose, transl)
        if it == n_iter:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    skin, inside = objective.residuals()
    return BodyFit(to_shape(u).detach(), pose.detach(), transl.detach(), float(loss.detach()),
                   start.name, skin, inside)


def fit_body(body: BodyModel, points: np.ndarray, labels: np.ndarray | None = None,
             cfg: BodyFitConfig | None = None, joints: np.ndarray | None = None) -> BodyFit:
    """Search, then refine the ``search_keep`` best starts; the lowest loss wins.

    points (N, 3) world metres (Y up); labels (N,) or None; joints (24, 3) or None.
    """
    cfg = cfg or BodyFitConfig()
    shape0 = start_shape(body)
    found = search_body(body, points, cfg, shape0)
    race = min(cfg.race_iterations, cfg.iterations)
    fits = [refine_body(body, points, labels, cfg, shape0,
                        BodyStart(found.pose[k:k + 1], found.transl[k:k + 1], found.names[k]),
                        joints, iterations=race)
            for k in range(min(cfg.search_keep, len(found.names)))]
    best = min(fits, key=lambda f: f.loss)
    if cfg.iterations <= race:
        return best
    # The rest of the schedule from where the race left it (the priors still pull to the start).
    return refine_body(body, points, labels, cfg, shape0,
                       BodyStart(best.pose, best.transl, best.start, best.shape), joints,
                       iterations=cfg.iterations - race)
