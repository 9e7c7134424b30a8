"""Linear blend skinning kernels shared by every body backend.

Pure functions, no state. Frames and units follow ``docs/conventions.md``: canonical frame,
metres, float32. ``J`` is the number of joints (24 for the SMPL layout).
"""

from __future__ import annotations

import torch


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula.

    Args:
        rotvec: (..., 3) axis-angle vectors, radians.
    Returns:
        (..., 3, 3) rotation matrices.
    """
    # The epsilon inside the sqrt keeps the gradient finite at zero rotation, where the
    # Taylor limits (sin t / t -> 1) make the formula exact anyway.
    angle = torch.sqrt((rotvec * rotvec).sum(-1, keepdim=True) + 1e-12)  # (..., 1)
    axis = rotvec / angle
    cos, sin = torch.cos(angle)[..., None], torch.sin(angle)[..., None]  # (..., 1, 1)
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1)
    skew = skew.reshape(*rotvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(skew)
    return eye + sin * skew + (1.0 - cos) * (skew @ skew)


def rotation_between(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """Smallest rotation taking direction ``src`` onto direction ``dst``.

    Args:
        src, dst: (..., 3) non-zero vectors (need not be unit); not antiparallel.
    Returns:
        (..., 3, 3) rotation matrices R with R @ src/|src| = dst/|dst|.
    """
    a = src / src.norm(dim=-1, keepdim=True)
    b = dst / dst.norm(dim=-1, keepdim=True)
    axis = torch.cross(a, b, dim=-1)
    sin = axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    cos = (a * b).sum(-1, keepdim=True).clamp(-1.0, 1.0)
    angle = torch.atan2(sin, cos)
    return axis_angle_to_matrix(axis / sin * angle)


def forward_kinematics(
    rest_joints: torch.Tensor, rotmats: torch.Tensor, parents: list[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose a kinematic tree whose rest frames are aligned with the canonical axes.

    Args:
        rest_joints: (B, J, 3) joint positions in the rest pose.
        rotmats: (B, J, 3, 3) local rotations, joint 0 global (about joint 0).
        parents: length-J list, ``parents[0] == -1``, each parent before its children.
    Returns:
        posed_joints: (B, J, 3).
        transforms: (B, J, 4, 4) per-joint skinning transforms taking rest-pose points to
            posed points (the ``A`` matrices of SMPL).
    """
    B, J = rest_joints.shape[:2]
    # 1. Joint offsets from their parents (the root keeps its absolute position).
    offsets = rest_joints.clone()
    offsets[:, 1:] = rest_joints[:, 1:] - rest_joints[:, parents[1:]]
    # 2. Local rigid transforms [R_j | offset_j].                     (B, J, 4, 4)
    local = torch.zeros(B, J, 4, 4, dtype=rotmats.dtype, device=rotmats.device)
    local[..., :3, :3] = rotmats
    local[..., :3, 3] = offsets
    local[..., 3, 3] = 1.0
    # 3. Chain them from the root.
    world = [local[:, 0]]
    for j in range(1, J):
        world.append(world[parents[j]] @ local[:, j])
    world = torch.stack(world, dim=1)  # (B, J, 4, 4)
    posed_joints = world[..., :3, 3]
    # 4. Remove the rest position so that a transform maps rest points, not joint-local ones.
    rest_in_world = (world[..., :3, :3] @ rest_joints[..., None])[..., 0]  # (B, J, 3)
    transforms = world.clone()
    transforms[..., :3, 3] = posed_joints - rest_in_world
    return posed_joints, transforms


def blend_transforms(weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Per-point blended transform sum_j w_j T_j.

    Args:
        weights: (B, N, J) or (N, J) skinning weights, rows summing to 1.
        transforms: (B, J, 4, 4).
    Returns:
        (B, N, 4, 4).
    """
    B, J = transforms.shape[:2]
    if weights.dim() == 2:
        weights = weights.expand(B, -1, -1)
    return (weights @ transforms.reshape(B, J, 16)).reshape(B, -1, 4, 4)


def apply_transforms(points: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Apply per-point 4x4 transforms.

    Args:
        points: (B, N, 3).
        transforms: (B, N, 4, 4).
    Returns:
        (B, N, 3).
    """
    return (transforms[..., :3, :3] @ points[..., None])[..., 0] + transforms[..., :3, 3]


def linear_blend_skinning(
    rest_vertices: torch.Tensor,
    rest_joints: torch.Tensor,
    weights: torch.Tensor,
    rotmats: torch.Tensor,
    parents: list[int],
    vertex_offsets: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pose a mesh.

    Args:
        rest_vertices: (B, V, 3) rest-pose vertices.
        rest_joints: (B, J, 3).
        weights: (V, J) skinning weights.
        rotmats: (B, J, 3, 3) local rotations.
        parents: length-J parent list.
        vertex_offsets: optional (B, V, 3) pose-corrective offsets added before skinning
            (SMPL's pose blend shapes); ``None`` for models without them.
    Returns:
        vertices (B, V, 3), joints (B, J, 3), transforms (B, J, 4, 4).
    """
    joints, transforms = forward_kinematics(rest_joints, rotmats, parents)
    shaped = rest_vertices if vertex_offsets is None else rest_vertices + vertex_offsets
    vertices = apply_transforms(shaped, blend_transforms(weights, transforms))
    return vertices, joints, transforms


def translate_transforms(transforms: torch.Tensor, transl: torch.Tensor) -> torch.Tensor:
    """Add a global translation (B, 3) to every transform (B, J, 4, 4)."""
    out = transforms.clone()
    out[..., :3, 3] = out[..., :3, 3] + transl[:, None, :]
    return out
