"""Register a body model to another estimator's body: a target surface and/or 3D joints.

Used for FrankMocap predictions when the pipeline's body model is Anny: FrankMocap gives SMPL
vertices (a surface with another topology) and joints; we fit Anny's phenotypes, pose and
translation to them. No correspondences are assumed: the surface term is a symmetric
nearest-point distance (model vertices to the target cloud and back), recomputed every
iteration with KD-trees (the indices carry no gradient, the distances do).

Objective per person (all people of an image are fitted together, in one batch)::

    L = mean_i |m_i - nn_T(m_i)| + mean_j |t_j - nn_M(t_j)|         (surface, metres)
      + joint_weight * mean_k |J_k - J*_k|                            (joints, metres)
      + pose_prior * |theta - theta_0|^2 + shape_prior * |beta - beta_0|^2

The first ``rigid_iterations`` move only the global orientation and the translation (a good
start for the rest). Residuals are reported in millimetres: the exact distance of the target
points to the registered mesh (open3d), and the mean joint distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from smplicit.body.base import BodyModel, farthest_point_sampling
from smplicit.metrics import point_to_surface_mm

__all__ = ["Registration", "RegistrationConfig", "RegistrationTarget", "register_bodies"]


@dataclass(frozen=True)
class RegistrationConfig:
    """How a body model is fitted to a target body."""

    iterations: int = 100
    """Adam iterations in all (the first ``rigid_iterations`` of them rigid)."""
    rigid_iterations: int = 15
    """Iterations at the start that move only the global orientation and translation."""
    lr: float = 0.02
    """Adam learning rate of the pose (radians) and translation (metres)."""
    shape_lr_factor: float = 5.0
    """The shape's learning rate is this times ``lr`` (Anny: on the phenotypes' logits)."""
    model_points: int = 2000
    """Body vertices (farthest-point subset) compared with the target surface."""
    target_points: int = 3000
    """Target surface points used per iteration (a fixed random subset)."""
    joint_weight: float = 0.5
    """Weight of the joint term when a target surface is given (joints alone: 1)."""
    pose_prior: float = 0.002
    """Weight of |pose - initial pose|^2 (radians^2): keeps unseen joints where they were."""
    shape_prior: float = 0.002
    """Weight of |shape - start shape|^2 (Anny: an average adult)."""
    seed: int = 0


@dataclass
class RegistrationTarget:
    """What one person's body is fitted to, in the frame the result should live in."""

    joints: np.ndarray
    """(J, 3) target joint positions, metres."""
    joint_index: np.ndarray
    """(J,) int: the body model's joint (SMPL-24 layout) each target joint corresponds to."""
    init_pose: np.ndarray
    """(24, 3) axis-angle, SMPL layout, joint 0 = global orientation: the starting pose."""
    vertices: np.ndarray | None = None
    """(N, 3) points of the target surface, metres; None: fit to the joints alone."""
    init_transl: np.ndarray | None = None
    """(3,) starting translation; None: put the body's mean joint on the targets' mean."""


@dataclass
class Registration:
    """The fitted body of one person and how well it fits."""

    shape: np.ndarray
    """(S,) shape parameters of the body model."""
    pose: np.ndarray
    """(24, 3) axis-angle."""
    transl: np.ndarray
    """(3,) metres."""
    surface_residual_mm: float | None
    """Mean exact distance of the target surface points to the fitted mesh; None without one."""
    joint_residual_mm: float
    """Mean distance of the fitted joints to the target joints."""

    def to_dict(self) -> dict:
        return {"surface_residual_mm": self.surface_residual_mm,
                "joint_residual_mm": self.joint_residual_mm}


def _start_shape(body: BodyModel, batch_size: int) -> torch.Tensor:
    """Where the shape starts (and what its prior pulls towards): for Anny, the middle of the
    adult shapes the garment models are trained on (Anny's all-0.5 default is a teenager,
    ~20 % shorter than a typical adult, which costs many iterations); otherwise the model's
    default."""
    if body.name == "anny":
        from smplicit.train_data import SHAPE_HI, SHAPE_LO

        mid = torch.tensor((SHAPE_LO + SHAPE_HI) / 2, dtype=torch.float32)
        return mid.expand(batch_size, -1).clone()
    return body.default_shape(batch_size)


def _shape_parametrisation(body: BodyModel):
    """(to_shape, from_shape): Anny's phenotypes live in [0, 1], so they are optimised as
    logits; SMPL betas are unbounded."""
    if body.name == "anny":
        return torch.sigmoid, lambda s: torch.logit(s.clamp(1e-3, 1 - 1e-3))
    return (lambda u: u), (lambda s: s)


def register_bodies(body: BodyModel, targets: list[RegistrationTarget],
                    cfg: RegistrationConfig | None = None) -> list[Registration]:
    """Fit ``body``'s shape, pose and translation to each target (one batch for all).

    Args:
        body: the body model to fit.
        targets: one per person.
        cfg: optimisation settings.
    Returns:
        One :class:`Registration` per target, in order.
    """
    cfg = cfg or RegistrationConfig()
    if not targets:
        return []
    B = len(targets)
    rng = np.random.default_rng(cfg.seed)
    to_shape, from_shape = _shape_parametrisation(body)
    shape0 = _start_shape(body, B)
    u = from_shape(shape0).clone().requires_grad_(True)
    pose0 = torch.tensor(np.stack([t.init_pose for t in targets]), dtype=torch.float32)
    pose = pose0.clone().requires_grad_(True)

    with torch.no_grad():
        start = body(shape0, pose0)
    transl0 = []
    for b, t in enumerate(targets):
        if t.init_transl is not None:
            transl0.append(torch.tensor(t.init_transl, dtype=torch.float32))
        else:
            model_j = start.joints[b, torch.as_tensor(t.joint_index)]
            transl0.append(torch.tensor(t.joints, dtype=torch.float32).mean(0) - model_j.mean(0))
    transl = torch.stack(transl0).clone().requires_grad_(True)

    # Fixed subsets: model vertices by farthest-point sampling (even coverage), target points
    # at random; target trees are built once.
    with torch.no_grad():
        rest = body(shape0[:1]).vertices[0].numpy()
    model_idx = torch.as_tensor(farthest_point_sampling(rest, min(cfg.model_points, len(rest))))
    target_pts, target_all, target_trees = [], [], []
    for t in targets:
        if t.vertices is None:
            target_pts.append(None)
            target_all.append(None)
            target_trees.append(None)
            continue
        v = np.asarray(t.vertices, dtype=np.float32)
        pick = rng.choice(len(v), size=min(cfg.target_points, len(v)), replace=False)
        target_pts.append(torch.from_numpy(v[pick]))
        target_all.append(torch.from_numpy(v))
        target_trees.append(cKDTree(v))
    joint_t = [torch.tensor(t.joints, dtype=torch.float32) for t in targets]
    joint_i = [torch.as_tensor(t.joint_index, dtype=torch.long) for t in targets]

    body_pose_mask = torch.ones(1, 24, 1)
    body_pose_mask[:, 0] = 0.0
    opt = torch.optim.Adam([{"params": [u], "lr": cfg.lr * cfg.shape_lr_factor},
                            {"params": [pose, transl]}], lr=cfg.lr)
    for it in range(cfg.iterations):
        rigid = it < cfg.rigid_iterations
        opt.zero_grad()
        shape = to_shape(u)
        out = body(shape, pose, transl)
        model = out.vertices[:, model_idx]  # (B, M, 3)
        loss = 0.0
        for b in range(B):
            jw = 1.0
            if target_pts[b] is not None:
                m = model[b]
                _, nn = target_trees[b].query(m.detach().numpy(), workers=-1)
                d_mt = (m - target_all[b][torch.from_numpy(nn)]).norm(dim=-1).mean()
                _, nn2 = cKDTree(m.detach().numpy()).query(target_pts[b].numpy(), workers=-1)
                d_tm = (target_pts[b] - m[torch.from_numpy(nn2)]).norm(dim=-1).mean()
                loss = loss + d_mt + d_tm
                jw = cfg.joint_weight
            d_j = (out.joints[b, joint_i[b]] - joint_t[b]).norm(dim=-1).mean()
            loss = loss + jw * d_j
        loss = loss + cfg.pose_prior * ((pose - pose0) ** 2).sum() / B
        loss = loss + cfg.shape_prior * ((shape - shape0) ** 2).sum() / B
        loss.backward()
        if rigid:  # only the global orientation and the translation move
            u.grad = None
            pose.grad = pose.grad * (1.0 - body_pose_mask)
        opt.step()

    with torch.no_grad():
        shape = to_shape(u)
        out = body(shape, pose, transl)
    faces = out.faces.numpy()
    results = []
    for b, t in enumerate(targets):
        surface = None
        if t.vertices is not None:
            surface = float(point_to_surface_mm(t.vertices, out.vertices[b].numpy(), faces).mean())
        joints = float((out.joints[b, joint_i[b]] - joint_t[b]).norm(dim=-1).mean() * 1000)
        results.append(Registration(shape[b].numpy().copy(), pose[b].detach().numpy().copy(),
                                    transl[b].detach().numpy().copy(), surface, joints))
    return results
