"""The body-model interface every later stage talks to.

A backend provides only its rest (T-pose) mesh for given shape parameters, its skinning
weights and, optionally, pose correctives; posing, canonical poses, point skinning and
vertex clusters are shared here so that both backends behave identically.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from smplicit.body import skinning
from smplicit.body.joints import (
    JOINT,
    JOINT_TO_PART,
    NUM_JOINTS,
    PART,
    SMPL_PARENTS,
    resolve_parts,
)
from smplicit.body.lbs import axis_angle_to_matrix, linear_blend_skinning, translate_transforms

CANONICAL_POSES = ("t", "a")
# The official SMPLicit A-pose for pants and skirts: hips opened by 0.04 rad about z.
A_POSE_HIP_ANGLE = 0.04
# Moderate adult Anny phenotypes (gender, age, muscle, weight, height, proportions): the
# bodies the garment models are trained on, and where a body without an estimate starts.
SHAPE_LO = np.array([0.0, 0.45, 0.2, 0.2, 0.2, 0.3])
SHAPE_HI = np.array([1.0, 0.9, 0.8, 0.8, 0.9, 0.7])


def random_shape(rng: np.random.Generator) -> torch.Tensor:
    """(1, 6) float32 Anny phenotypes drawn uniformly between ``SHAPE_LO`` and ``SHAPE_HI``."""
    return torch.from_numpy(rng.uniform(SHAPE_LO, SHAPE_HI)[None]).float()


@dataclass
class RestBody:
    """A body in its rest (T-) pose, canonical frame.

    vertices: (B, V, 3); joints: (B, 24, 3).
    """

    vertices: torch.Tensor
    joints: torch.Tensor


@dataclass
class BodyOutput:
    """A posed (or canonical) body.

    vertices: (B, V, 3) metres; joints: (B, 24, 3);
    transforms: (B, 24, 4, 4) per-joint transforms from the T-pose canonical frame to this
        pose (translation included); faces: (F, 3) int64.
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    transforms: torch.Tensor
    faces: torch.Tensor


def canonical_pose(kind: str, batch_size: int = 1, dtype=torch.float32) -> torch.Tensor:
    """Pose parameters (B, 24, 3) of a canonical pose: ``"t"`` (zero) or ``"a"`` (hips open)."""
    if kind not in CANONICAL_POSES:
        raise ValueError(f"canonical pose must be one of {CANONICAL_POSES}, got {kind!r}")
    pose = torch.zeros(batch_size, NUM_JOINTS, 3, dtype=dtype)
    if kind == "a":
        pose[:, JOINT["left_hip"], 2] = A_POSE_HIP_ANGLE
        pose[:, JOINT["right_hip"], 2] = -A_POSE_HIP_ANGLE
    return pose


def farthest_point_sampling(points: np.ndarray, k: int) -> np.ndarray:
    """Deterministic farthest-point sampling.

    Args:
        points: (N, 3) float array.
        k: number of samples, <= N.
    Returns:
        (k,) int64 indices into ``points``; the first is the point farthest from the centroid.
    """
    if k > len(points):
        raise ValueError(f"cannot pick {k} points out of {len(points)}")
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = int(np.argmax(((points - points.mean(0)) ** 2).sum(1)))
    dist = ((points - points[chosen[0]]) ** 2).sum(1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, ((points - points[chosen[i]]) ** 2).sum(1))
    return chosen


class BodyModel(torch.nn.Module):
    """Base class: subclasses implement ``rest``, ``default_shape`` and set the buffers.

    Subclasses must register buffers ``faces (F, 3) int64`` and ``weights (V, 24) float32``
    and set ``name`` and ``num_shape_params``.
    """

    name: str = "body"
    num_shape_params: int = 0
    parents: tuple[int, ...] = SMPL_PARENTS

    # -- to implement ----------------------------------------------------------------------
    def rest(self, shape: torch.Tensor) -> RestBody:
        """Rest (T-pose) body for shape parameters (B, S), canonical frame."""
        raise NotImplementedError

    def default_shape(self, batch_size: int = 1) -> torch.Tensor:
        """Average shape parameters (B, S)."""
        raise NotImplementedError

    def pose_correctives(self, rest: RestBody, rotmats: torch.Tensor) -> torch.Tensor | None:
        """Optional per-vertex offsets (B, V, 3) added before skinning (SMPL pose blendshapes)."""
        return None

    def rest_subset(self, shape: torch.Tensor, vertex_index: torch.Tensor) -> RestBody:
        """``rest`` of the vertices ``vertex_index`` (K,) only: vertices (B, K, 3), all joints.
        Backends that can compute just those vertices override it (Anny)."""
        rest = self.rest(shape)
        return RestBody(rest.vertices[:, vertex_index], rest.joints)

    # -- shared ----------------------------------------------------------------------------
    @property
    def num_vertices(self) -> int:
        return int(self.weights.shape[0])

    def check_shape(self, shape: torch.Tensor) -> torch.Tensor:
        if shape.dim() != 2 or shape.shape[1] != self.num_shape_params:
            raise ValueError(
                f"{self.name}: shape parameters must be (B, {self.num_shape_params}), "
                f"got {tuple(shape.shape)}"
            )
        return shape

    def forward(
        self,
        shape: torch.Tensor,
        pose: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
        vertex_index: torch.Tensor | None = None,
    ) -> BodyOutput:
        """Pose the body.

        Args:
            shape: (B, S) shape parameters of this backend.
            pose: (B, 24, 3) axis-angle, SMPL layout, joint 0 = global orientation about the
                pelvis; None = T-pose.
            transl: (B, 3) metres, added after the global rotation; None = zero.
            vertex_index: (K,) int64, pose only these vertices (cheaper where the backend
                computes only them: an objective over a vertex subset); None = all.
        Returns:
            BodyOutput in the posed frame; with ``vertex_index`` its vertices are (B, K, 3)
            and its faces still the whole mesh's.
        """
        shape = self.check_shape(shape)
        B = shape.shape[0]
        if pose is None:
            pose = shape.new_zeros(B, NUM_JOINTS, 3)
        if pose.shape != (B, NUM_JOINTS, 3):
            raise ValueError(f"pose must be ({B}, {NUM_JOINTS}, 3), got {tuple(pose.shape)}")
        rotmats = axis_angle_to_matrix(pose)
        if vertex_index is None:
            rest, weights = self.rest(shape), self.weights
        else:
            rest, weights = self.rest_subset(shape, vertex_index), self.weights[vertex_index]
        offsets = self.pose_correctives(rest, rotmats)  # (B, V, 3): every vertex's, or None
        if offsets is not None and vertex_index is not None:
            offsets = offsets[:, vertex_index]
        vertices, joints, transforms = linear_blend_skinning(
            rest.vertices, rest.joints, weights, rotmats, list(self.parents), offsets)
        if transl is not None:
            if transl.shape != (B, 3):
                raise ValueError(f"transl must be ({B}, 3), got {tuple(transl.shape)}")
            vertices = vertices + transl[:, None]
            joints = joints + transl[:, None]
            transforms = translate_transforms(transforms, transl)
        return BodyOutput(vertices, joints, transforms, self.faces)

    def canonical(self, shape: torch.Tensor, kind: str = "t") -> BodyOutput:
        """The body in a canonical pose: ``"t"`` (upper body, hair, shoes) or ``"a"`` (lower)."""
        pose = canonical_pose(kind, shape.shape[0], shape.dtype).to(shape.device)
        return self.forward(shape, pose)

    def skin_points(
        self, points: torch.Tensor, source: BodyOutput, target: BodyOutput, k: int = 1
    ) -> torch.Tensor:
        """Move points (B, N, 3) that live with the ``source`` body onto the ``target`` body.

        Each point takes the skinning of its closest ``source`` vertex (k > 1 blends the k
        nearest by inverse distance). Differentiable w.r.t. points, shape and pose.
        """
        return skinning.skin_points(
            points, source.vertices, source.transforms, target.transforms, self.weights, k
        )

    def unskin_points(
        self, points: torch.Tensor, source: BodyOutput, target: BodyOutput, k: int = 1
    ) -> torch.Tensor:
        """Inverse of :meth:`skin_points`: points (B, N, 3) on ``target`` back to ``source``."""
        return skinning.unskin_points(
            points,
            source.vertices,
            target.vertices,
            source.transforms,
            target.transforms,
            self.weights,
            k,
        )

    @cached_property
    def part_labels(self) -> torch.Tensor:
        """(V,) int64 body-part index (``joints.PART_NAMES``) of every vertex."""
        joint_part = torch.tensor([PART[p] for p in JOINT_TO_PART])
        return joint_part[self.weights.argmax(dim=1).cpu()]

    def region_mask(self, region) -> torch.Tensor:
        """(V,) bool mask of the vertices of a region (part names or aliases)."""
        parts = torch.tensor([PART[p] for p in resolve_parts(region)])
        return torch.isin(self.part_labels, parts)

    def spread_vertices(self, k: int) -> torch.Tensor:
        """(k,) int64 vertices spread evenly over the average rest body (farthest-point
        sampling; Anny's face alone holds a third of its vertices, so a random subset would
        crowd there). Cached per body model: objectives over a vertex subset reuse it."""
        cache = self.__dict__.setdefault("_spread_cache", {})
        if k not in cache:
            with torch.no_grad():
                rest = self.rest(self.default_shape(1)).vertices[0].cpu().numpy()
            cache[k] = torch.from_numpy(farthest_point_sampling(rest, min(k, len(rest))))
        return cache[k]

    def vertex_clusters(self, region, k: int) -> torch.Tensor:
        """K vertex indices spread uniformly over a region of the average T-pose body.

        Deterministic (farthest-point sampling from the vertex farthest from the region's
        centroid). These are the vertices v_k of the body-relative encoding P_beta.
        Returns (k,) int64.
        """
        key = (resolve_parts(region), k)
        cache = self.__dict__.setdefault("_cluster_cache", {})
        if key not in cache:
            with torch.no_grad():
                verts = self.rest(self.default_shape(1)).vertices[0].cpu().numpy()
            candidates = np.flatnonzero(self.region_mask(region).numpy())
            cache[key] = torch.from_numpy(candidates[farthest_point_sampling(verts[candidates], k)])
        return cache[key]
