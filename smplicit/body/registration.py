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

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from smplicit.body.base import BodyModel
from smplicit.geometry.surfaces import point_to_surface_mm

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
        from smplicit.body.base import SHAPE_HI, SHAPE_LO

        mid = torch.tensor((SHAPE_LO + SHAPE_HI) / 2, dtype=torch.float32)
        return mid.expand(batch_size, -1).clone()
    return body.default_shape(batch_size)


def _shape_parametrisation(body: BodyModel):
    """(to_shape, from_shape): Anny's phenotypes live in [0, 1], so they are optimised as
    logits; SMPL betas are unbounded."""
    if body.name == "anny":
        return torch.sigmoid, lambda s: torch.logit(s.clamp(1e-3, 1 - 1e-3))
    return (lambda u: u), (lambda s: s)


@dataclass
class _PersonTerms:
    """One person's fixed targets, as the objective compares them."""

    joints: torch.Tensor
    """(J, 3) float32 target joints, metres."""
    joint_index: torch.Tensor
    """(J,) int64 body-model joint of each target joint."""
    surface_sample: torch.Tensor | None = None
    """(N', 3) float32: the fixed random subset of target points compared each iteration."""
    surface: torch.Tensor | None = None
    """(N, 3) float32: all target points (nearest neighbours of the model vertices)."""
    tree: cKDTree | None = None
    """KD-tree of ``surface``, built once."""

    @classmethod
    def build(cls, target: RegistrationTarget, rng: np.random.Generator,
              target_points: int) -> _PersonTerms:
        terms = cls(torch.tensor(target.joints, dtype=torch.float32),
                    torch.as_tensor(target.joint_index, dtype=torch.long))
        if target.vertices is not None:
            v = np.asarray(target.vertices, dtype=np.float32)
            pick = rng.choice(len(v), size=min(target_points, len(v)), replace=False)
            terms.surface_sample = torch.from_numpy(v[pick])
            terms.surface = torch.from_numpy(v)
            terms.tree = cKDTree(v)
        return terms

    def add_to(self, loss, model: torch.Tensor, joints: torch.Tensor, joint_weight: float):
        """``loss`` plus this person's surface and joint terms (in that order of addition).
        model: (M, 3) model vertices; joints: (24, 3) model joints, metres."""
        jw = 1.0
        if self.surface_sample is not None:
            _, nn = self.tree.query(model.detach().numpy())
            d_mt = (model - self.surface[torch.from_numpy(nn)]).norm(dim=-1).mean()
            _, nn2 = cKDTree(model.detach().numpy()).query(self.surface_sample.numpy())
            d_tm = (self.surface_sample - model[torch.from_numpy(nn2)]).norm(dim=-1).mean()
            loss = loss + d_mt + d_tm
            jw = joint_weight
        return loss + jw * self.joint_distance(joints)

    def joint_distance(self, joints: torch.Tensor) -> torch.Tensor:
        """Mean distance of the model's joints (24, 3) to the targets, metres."""
        return (joints[self.joint_index] - self.joints).norm(dim=-1).mean()


@dataclass
class _Unknowns:
    """What the registration optimises for B bodies, and where it started."""

    u: torch.Tensor
    """(B, S) the shape as optimised (Anny: the phenotypes' logits)."""
    pose: torch.Tensor
    """(B, 24, 3) axis-angle."""
    transl: torch.Tensor
    """(B, 3) metres."""
    shape0: torch.Tensor
    """(B, S) start shape, what the shape prior pulls towards."""
    pose0: torch.Tensor
    """(B, 24, 3) start pose, what the pose prior pulls towards."""
    to_shape: Callable[[torch.Tensor], torch.Tensor]
    """``u`` -> shape parameters."""


def _start_translation(joints: torch.Tensor, targets: list[RegistrationTarget]) -> torch.Tensor:
    """(B, 3) start translations: the target's own, or the one putting the body's mean joint
    (``joints`` (B, 24, 3), the start body) on the targets' mean."""
    transl0 = []
    for b, t in enumerate(targets):
        if t.init_transl is not None:
            transl0.append(torch.tensor(t.init_transl, dtype=torch.float32))
        else:
            model_j = joints[b, torch.as_tensor(t.joint_index)]
            transl0.append(torch.tensor(t.joints, dtype=torch.float32).mean(0) - model_j.mean(0))
    return torch.stack(transl0)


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
    to_shape, from_shape = _shape_parametrisation(body)
    shape0 = _start_shape(body, B)
    pose0 = torch.tensor(np.stack([t.init_pose for t in targets]), dtype=torch.float32)
    with torch.no_grad():
        start = body(shape0, pose0)
    unknowns = _Unknowns(from_shape(shape0).clone().requires_grad_(True),
                         pose0.clone().requires_grad_(True),
                         _start_translation(start.joints, targets).clone().requires_grad_(True),
                         shape0, pose0, to_shape)

    # Fixed subsets: model vertices by farthest-point sampling (even coverage), target points
    # at random, each person's from its own stream (no person's fit depends on who else is in
    # the batch); target trees are built once.
    model_idx = body.spread_vertices(cfg.model_points)
    people = [_PersonTerms.build(t, np.random.default_rng(cfg.seed), cfg.target_points)
              for t in targets]
    _optimise(body, unknowns, model_idx, people, cfg)
    return _registrations(body, unknowns, targets, people)


def _optimise(body: BodyModel, x: _Unknowns, model_idx: torch.Tensor,
              people: list[_PersonTerms], cfg: RegistrationConfig) -> None:
    """Adam on ``x`` (in place); the first ``cfg.rigid_iterations`` move only the global
    orientation and the translation. model_idx: (M,) body vertices compared."""
    B = len(people)
    body_pose_mask = torch.ones(1, 24, 1)
    body_pose_mask[:, 0] = 0.0
    opt = torch.optim.Adam([{"params": [x.u], "lr": cfg.lr * cfg.shape_lr_factor},
                            {"params": [x.pose, x.transl]}], lr=cfg.lr)
    for it in range(cfg.iterations):
        rigid = it < cfg.rigid_iterations
        opt.zero_grad()
        shape = x.to_shape(x.u)
        out = body(shape, x.pose, x.transl, vertex_index=model_idx)
        model = out.vertices  # (B, M, 3): only the compared vertices are posed
        loss = 0.0
        for b in range(B):
            loss = people[b].add_to(loss, model[b], out.joints[b], cfg.joint_weight)
        # A sum of per-person objectives: each person's fit is the one it would get alone
        # (Adam steps each parameter on its own gradient).
        loss = loss + cfg.pose_prior * ((x.pose - x.pose0) ** 2).sum()
        loss = loss + cfg.shape_prior * ((shape - x.shape0) ** 2).sum()
        loss.backward()
        if rigid:  # only the global orientation and the translation move
            x.u.grad = None
            x.pose.grad = x.pose.grad * (1.0 - body_pose_mask)
        opt.step()


def _registrations(body: BodyModel, x: _Unknowns, targets: list[RegistrationTarget],
                   people: list[_PersonTerms]) -> list[Registration]:
    """The fitted bodies and their residuals, one per target."""
    with torch.no_grad():
        shape = x.to_shape(x.u)
        out = body(shape, x.pose, x.transl)
    faces = out.faces.numpy()
    results = []
    for b, (t, terms) in enumerate(zip(targets, people, strict=True)):
        surface = None
        if t.vertices is not None:
            surface = float(point_to_surface_mm(t.vertices, out.vertices[b].numpy(), faces).mean())
        joints = float(terms.joint_distance(out.joints[b]) * 1000)
        results.append(Registration(shape[b].numpy().copy(), x.pose[b].detach().numpy().copy(),
                                    x.transl[b].detach().numpy().copy(), surface, joints))
    return results
