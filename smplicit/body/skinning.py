"""Move arbitrary points with the body: the SMPLicit rule (skinning of the closest body vertex).

Pure functions. The nearest-vertex search is a KD-tree query (no gradient is needed through a
discrete index); gradients flow through the points and through the body's transforms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from smplicit.body.lbs import apply_transforms, blend_transforms


def nearest_vertices(
    points: torch.Tensor, vertices: torch.Tensor, k: int = 1
) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices and distances of the k nearest vertices of each point.

    Args:
        points: (B, N, 3).
        vertices: (B, V, 3), same frame as ``points``.
        k: neighbours per point.
    Returns:
        index (B, N, k) int64, distance (B, N, k) float32 (no gradient).
    """
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    if vertices.dim() != 3 or vertices.shape[0] != points.shape[0]:
        raise ValueError(
            f"vertices must be (B, V, 3) with B={points.shape[0]}, got {tuple(vertices.shape)}"
        )
    index, dist = [], []
    for p, v in zip(points.detach().cpu().numpy(), vertices.detach().cpu().numpy()):
        # Large leaves and a sliding-midpoint build query 2x faster here on body-sized meshes.
        tree = cKDTree(v, leafsize=40, balanced_tree=False, compact_nodes=False)
        d, i = tree.query(p, k=k, workers=-1)
        index.append(i.reshape(len(p), k))
        dist.append(d.reshape(len(p), k))
    return (
        torch.from_numpy(np.stack(index)).to(points.device),
        torch.from_numpy(np.stack(dist).astype(np.float32)).to(points.device),
    )


def point_weights(
    points: torch.Tensor, vertices: torch.Tensor, weights: torch.Tensor, k: int = 1
) -> torch.Tensor:
    """Skinning weights of points: their nearest vertex's, or an inverse-distance blend of k.

    Args:
        points: (B, N, 3); vertices: (B, V, 3); weights: (V, J).
    Returns:
        (B, N, J).
    """
    index, dist = nearest_vertices(points, vertices, k)
    w = weights[index]  # (B, N, k, J)
    if k == 1:
        return w[:, :, 0]
    inv = 1.0 / dist.clamp_min(1e-6)
    inv = inv / inv.sum(-1, keepdim=True)
    return (w * inv[..., None]).sum(2)


def relative_transforms(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """Per-joint transforms taking points from the body pose of ``src`` to that of ``dst``.

    Args:
        src, dst: (B, J, 4, 4) skinning transforms from the T-pose to each pose.
    Returns:
        (B, J, 4, 4) ``dst @ inverse(src)``.
    """
    return dst @ torch.linalg.inv(src)


def skin_points(
    points: torch.Tensor,
    src_vertices: torch.Tensor,
    src_transforms: torch.Tensor,
    dst_transforms: torch.Tensor,
    weights: torch.Tensor,
    k: int = 1,
) -> torch.Tensor:
    """Move points from a source body pose to a destination pose.

    Args:
        points: (B, N, 3) points in the frame of the source body (usually canonical).
        src_vertices: (B, V, 3) body vertices in the source pose.
        src_transforms, dst_transforms: (B, J, 4, 4) T-pose-to-pose transforms of each pose.
        weights: (V, J) body skinning weights.
        k: 1 for the paper's rule (closest vertex); > 1 blends the k nearest.
    Returns:
        (B, N, 3) points in the destination pose.
    """
    w = point_weights(points, src_vertices, weights, k)
    rel = relative_transforms(src_transforms, dst_transforms)
    return apply_transforms(points, blend_transforms(w, rel))


@dataclass(frozen=True)
class PreimageSearch:
    """How ``unskin_points`` looks for the source-pose point a posed point came from."""

    iterations: int = 8
    """Fixed-point iterations ``p <- T(p)^-1 q`` (blended weights, k > 1)."""
    candidates: int = 16
    """Nearest posed vertices whose transforms are tried (closest-vertex rule, k = 1)."""


def unskin_points(
    points: torch.Tensor,
    src_vertices: torch.Tensor,
    dst_vertices: torch.Tensor,
    src_transforms: torch.Tensor,
    dst_transforms: torch.Tensor,
    weights: torch.Tensor,
    k: int = 1,
    search: PreimageSearch = PreimageSearch(),
) -> torch.Tensor:
    """Inverse of :func:`skin_points`: destination-pose points back to the source pose.

    Starts from the weights of the nearest destination-pose vertex. Each posed vertex c among
    the ``search.candidates`` nearest to q then proposes p = T_c^-1 q; p is a preimage when its
    nearest source vertex is c (the rule ``skin_points`` applies). Where several exist
    (skinning folds space near bent joints) the one nearest its vertex wins, which is the one
    ``skin_points`` started from. With k > 1 it iterates ``p <- T(p)^-1 q`` instead,
    ``search.iterations`` times. A point with no preimage keeps the nearest-posed-vertex guess.

    Args:
        points: (B, N, 3) posed points; src_vertices, dst_vertices: (B, V, 3);
        src_transforms, dst_transforms: (B, J, 4, 4); weights: (V, J).
    Returns:
        (B, N, 3) points in the source pose.
    """
    rel = relative_transforms(src_transforms, dst_transforms)  # src -> dst

    def pull_back(q: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        # Invert the blended forward transform itself: the blend of inverses is not its inverse.
        return apply_transforms(q, torch.linalg.inv(blend_transforms(w, rel)))

    estimate = pull_back(points, point_weights(points, dst_vertices, weights, k))
    if k > 1:  # blended weights: plain fixed-point iterations
        for _ in range(search.iterations):
            estimate = pull_back(points, point_weights(estimate, src_vertices, weights, k))
        return estimate

    # k = 1: p is a true preimage when its nearest source vertex is the vertex whose transform
    # produced it. Several preimages can exist (skinning folds space near bent joints); the one
    # skin_points came from is the one nearest to its own vertex, so among the ``candidates``
    # nearest posed vertices c we keep the self-consistent p = T_c^-1 q closest to v_c.
    out = torch.empty_like(estimate)
    for b in range(points.shape[0]):
        out[b] = _consistent_preimages(
            points[b : b + 1], estimate[b : b + 1], src_vertices[b : b + 1],
            dst_vertices[b : b + 1], rel[b : b + 1], weights, search.candidates,
        )[0]
    return out


def _consistent_preimages(q, fallback, src_vertices, dst_vertices, rel, weights, candidates):
    """For posed points q (1, M, 3), try the ``candidates`` nearest posed vertices c; among the
    p = T_c^-1 q whose nearest source vertex is c keep the one closest to v_c, else keep
    ``fallback`` (1, M, 3)."""
    cand, _ = nearest_vertices(q, dst_vertices, candidates)  # (1, M, C)
    M, C = cand.shape[1:]
    T = blend_transforms(weights[cand[0]].reshape(1, M * C, -1), rel)  # (1, M*C, 4, 4)
    q_rep = q[:, :, None].expand(1, M, C, 3).reshape(1, M * C, 3)
    p = apply_transforms(q_rep, torch.linalg.inv(T)).reshape(1, M, C, 3)
    nearest, dist = nearest_vertices(p.reshape(1, M * C, 3), src_vertices)
    ok = nearest.reshape(1, M, C) == cand
    dist = torch.where(ok, dist.reshape(1, M, C), torch.inf)
    best = dist.argmin(-1)  # (1, M)
    chosen = torch.gather(p, 2, best[..., None, None].expand(1, M, 1, 3))[:, :, 0]
    return torch.where(ok.any(-1)[..., None], chosen, fallback)
