"""The search step of the body fit (``scan.body``): where does the person face, how
do the arms hang, which leg is forward?

A scan says nothing about that, and nearest-point fitting only refines a start. So starts
are fitted side by side, on a few hundred body vertices of the start shape, with a
truncated Chamfer distance to the scan, in three rounds: ``turns`` global turns about the
vertical axis with the arms half raised (first rigidly, then with the joints free); the
best turns with every pair of arm starts (``ARM_STARTS``, as ``synth.poses`` draws arms);
the best of those with each leg start (``LEG_STARTS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from scipy.spatial import cKDTree

from smplicit.body import BodyModel
from smplicit.body.joints import JOINT
from smplicit.body.lbs import axis_angle_to_matrix, linear_blend_skinning

if TYPE_CHECKING:
    from smplicit.scan.body import BodyFitConfig


ARM_STARTS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "down": ((0.0, 0.0, -1.15), (0.0, -0.2, 0.0)),
    "raised": ((0.0, 0.0, 0.45), (0.0, -0.4, 0.0)),
    "bent": ((0.0, -0.25, -1.0), (0.0, -1.4, 0.0)),
    "akimbo": ((0.0, 0.3, -0.75), (0.0, -1.55, 0.0)),
}
"""Left shoulder and elbow axis-angle of each arm start (the middle of ``synth.poses``'s
ranges); the right arm is the mirror image (y and z negated)."""
LEG_STARTS: dict[str, dict[str, tuple[float, float, float]]] = {
    "stand": {},
    "left-forward": {"left_hip": (-0.35, 0.0, 0.0), "right_hip": (0.21, 0.0, 0.0),
                     "right_knee": (0.4, 0.0, 0.0)},
    "right-forward": {"right_hip": (-0.35, 0.0, 0.0), "left_hip": (0.21, 0.0, 0.0),
                      "left_knee": (0.4, 0.0, 0.0)},
    "apart": {"left_hip": (0.0, 0.0, 0.15), "right_hip": (0.0, 0.0, -0.15)},
}
"""Hip and knee axis-angle of each leg start (``synth.poses``'s stances, mid-range): a leg
swung forward under a skirt is too far from a straight one for nearest points to find."""
TURN_ARMS = ((0.0, 0.0, -0.5), (0.0, -0.3, 0.0))
"""Shoulder and elbow of both arms while the search looks for the turn: halfway between
down and raised, so that no arm start is far from it."""


def turn_starts(turns: int) -> tuple[torch.Tensor, list[str]]:
    """(H, 24, 3) start poses: ``turns`` turns about +Y, both arms at ``TURN_ARMS``."""
    poses, names = [], []
    for k in range(turns):
        angle = 2 * math.pi * k / turns
        pose = torch.zeros(24, 3)
        for side, mirror in (("left", 1.0), ("right", -1.0)):
            flip = torch.tensor([1.0, mirror, mirror])
            pose[JOINT[f"{side}_shoulder"]] = torch.tensor(TURN_ARMS[0]) * flip
            pose[JOINT[f"{side}_elbow"]] = torch.tensor(TURN_ARMS[1]) * flip
        pose[0, 1] = angle
        poses.append(pose)
        names.append(f"turn {math.degrees(angle):.0f} deg")
    return torch.stack(poses), names


def with_arms(pose: torch.Tensor, left: str, right: str) -> torch.Tensor:
    """A copy of pose (24, 3) with the shoulders and elbows of the arm starts ``left`` and
    ``right`` (``ARM_STARTS``; the right arm mirrored)."""
    out = pose.clone()
    for side, style, mirror in (("left", left, 1.0), ("right", right, -1.0)):
        if style not in ARM_STARTS:
            raise ValueError(f"unknown arm start {style!r}; expected one of {tuple(ARM_STARTS)}")
        shoulder, elbow = ARM_STARTS[style]
        flip = torch.tensor([1.0, mirror, mirror])
        out[JOINT[f"{side}_shoulder"]] = torch.tensor(shoulder) * flip
        out[JOINT[f"{side}_elbow"]] = torch.tensor(elbow) * flip
    return out


def _nearest_chamfer(model: torch.Tensor, scan: torch.Tensor, scan_tree: cKDTree,
                     body_reach: float, scan_reach: float) -> torch.Tensor:
    """Truncated Chamfer (B,) between posed vertex subsets model (B, M, 3) and scan points
    scan (P, 3) (``scan_tree`` their tree), metres: body-to-scan distances truncated at
    ``body_reach`` (short: a body vertex under a skirt must not be pulled out to it),
    scan-to-body ones at ``scan_reach``. Nearest points come from KD-trees without gradient,
    one thread each (small queries: thread start-up dominates)."""
    B, M, _ = model.shape
    m_np = model.detach().numpy()
    _, i = scan_tree.query(m_np.reshape(-1, 3), workers=1)
    to_scan = (model - scan[torch.from_numpy(i).reshape(B, M)]).norm(dim=2)
    to_scan = to_scan.clamp_max(body_reach).mean(1)
    # All B subsets in one tree, each moved 1 km along x so that no query finds another's.
    shift = (1000.0 * np.arange(B))[:, None, None] * np.array([1.0, 0.0, 0.0])
    _, j = cKDTree((m_np + shift).reshape(-1, 3)).query(
        (scan.numpy()[None] + shift).reshape(-1, 3), workers=1)
    near = model.reshape(-1, 3)[torch.from_numpy(j)].reshape(B, -1, 3)
    to_model = (scan[None] - near).norm(dim=2).clamp_max(scan_reach).mean(1)
    return to_scan + to_model


@dataclass
class SearchResult:
    """Search starts after fitting, best first: poses (H, 24, 3), transl (H, 3), Chamfer
    (H,) metres, names."""

    pose: torch.Tensor
    transl: torch.Tensor
    loss: torch.Tensor
    names: list[str]


def search_body(body: BodyModel, points: np.ndarray, cfg: BodyFitConfig,
                shape: torch.Tensor) -> SearchResult:
    """The search step, on a vertex subset of ``shape`` and a subset of the scan (N, 3)
    world metres, in two rounds of starts fitted side by side: ``turns`` turns with the
    arms half raised, then the ``search_turns_kept`` best turns with every pair of
    ``arm_styles`` (the arms set anew, the rest as the first round left it), then the
    ``search_keep`` best of those with each leg start (``LEG_STARTS``; "stand" keeps the
    legs as they are)."""
    rng = np.random.default_rng(cfg.seed)
    scan = torch.from_numpy(points[rng.choice(len(points), min(cfg.search_points, len(points)),
                                              replace=False)].astype(np.float32))
    tree = cKDTree(scan.numpy())
    from smplicit.scan.body import limit_penalty

    with torch.no_grad():
        rest = body.rest(shape)
    idx = body.spread_vertices(cfg.search_vertices)
    weights = body.weights[idx]

    def posed(pose, transl):
        H = pose.shape[0]
        v, _, _ = linear_blend_skinning(rest.vertices[:, idx].expand(H, -1, -1),
                                        rest.joints.expand(H, -1, -1), weights,
                                        axis_angle_to_matrix(pose), list(body.parents))
        return v + transl[:, None]

    def run(pose0, transl0, iterations, rigid):
        pose = pose0.clone().requires_grad_(True)
        transl = transl0.clone().requires_grad_(True)
        opt = torch.optim.Adam([pose, transl], lr=cfg.search_lr)
        for it in range(iterations + 1):
            loss = _nearest_chamfer(posed(pose, transl), scan, tree, cfg.coverage_reach, 0.1)
            if it == iterations:
                break
            opt.zero_grad()
            (loss.sum() + cfg.limit_weight * limit_penalty(pose).sum()).backward()
            if it < rigid:
                pose.grad[:, 1:] = 0.0
            opt.step()
        order = torch.argsort(loss.detach())
        return pose.detach()[order], transl.detach()[order], loss.detach()[order], order

    pose0, names = turn_starts(cfg.turns)
    with torch.no_grad():
        transl0 = scan.mean(0) - posed(pose0, torch.zeros(len(pose0), 3)).mean(1)
    pose, transl, loss, order = run(pose0, transl0, cfg.search_iterations,
                                    cfg.search_iterations // 2)
    names = [names[i] for i in order.tolist()]
    starts, transls, arm_names = [], [], []
    for k in range(min(cfg.search_turns_kept, len(names))):
        for left in cfg.arm_styles:
            for right in cfg.arm_styles:
                starts.append(with_arms(pose[k], left, right))
                transls.append(transl[k])
                arm_names.append(f"{names[k]}, arms {left}/{right}")
    pose, transl, loss, order = run(torch.stack(starts), torch.stack(transls),
                                    cfg.search_iterations, 0)
    names = [arm_names[i] for i in order.tolist()]
    starts, transls, leg_names = [], [], []
    for k in range(min(cfg.search_keep, len(names))):
        for legs, joints in LEG_STARTS.items():
            start = pose[k].clone()
            for joint, value in joints.items():
                start[JOINT[joint]] = torch.tensor(value)
            if not joints:  # standing: the legs as the arm round left them
                start = pose[k].clone()
            starts.append(start)
            transls.append(transl[k])
            leg_names.append(f"{names[k]}, legs {legs}")
    pose, transl, loss, order = run(torch.stack(starts), torch.stack(transls),
                                    cfg.search_iterations, 0)
    return SearchResult(pose, transl, loss, [leg_names[i] for i in order.tolist()])
