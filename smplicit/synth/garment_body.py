"""The canonical body a garment is built on: vertices, landmarks and distance queries."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from smplicit.body import BodyModel, BodyOutput
from smplicit.body.joints import JOINT
from smplicit.core.meshing import vertex_adjacency
from smplicit.geometry.layers import vertex_normals

# Garment vertices closer to the skin than this are pushed out to PUSH_CLEARANCE.
MIN_CLEARANCE = 0.004
PUSH_CLEARANCE = 0.006


@dataclass
class BodyContext:
    """One body shape in one canonical pose, as numpy, with a distance-query scene.

    vertices (V, 3) float64 canonical frame, metres; faces (F, 3) int64; joints (24, 3);
    skin_faces: the faces of the skin only (Anny also has eyes and a mouth interior);
    arm_mask: (V,) bool, the vertices of the arms and hands;
    output: the torch ``BodyOutput`` (for skinning garments later).
    """

    output: BodyOutput
    pose_kind: str
    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    skin_faces: np.ndarray
    arm_mask: np.ndarray

    def joint(self, name: str) -> np.ndarray:
        return self.joints[JOINT[name]]

    @cached_property
    def normals(self) -> np.ndarray:
        """(V, 3) unit outward vertex normals of the body."""
        return vertex_normals(self.vertices, self.faces)

    @cached_property
    def _scene(self):
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(self.vertices.astype(np.float32)),
            o3d.core.Tensor(self.faces.astype(np.uint32)),
        )
        return scene

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distance in metres of points (N, 3) to the body (negative inside)."""
        import open3d as o3d

        query = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
        return self._scene.compute_signed_distance(query, nsamples=3).numpy().astype(np.float64)

    def push_outside(
        self,
        points: np.ndarray,
        directions: np.ndarray | None = None,
        clearance: float = PUSH_CLEARANCE,
        min_clearance: float = MIN_CLEARANCE,
    ) -> np.ndarray:
        """Move points (N, 3) that are inside the body or closer than ``min_clearance`` to its
        surface out to ``clearance`` from their closest surface point.

        A point pushed into another body part (between toes or thighs) gets a second and
        third try; what is still too close then walks along ``directions (N, 3)`` (unit, e.g.
        the garment's normals) until it is clear, or, without directions, is pushed again a
        little further each round.
        """
        import open3d as o3d

        points = points.copy()
        for round_ in range(8):
            sd = self.signed_distance(points)
            bad = np.flatnonzero(sd < min_clearance)
            if len(bad) == 0:
                break
            if round_ >= 3 and directions is not None:
                points[bad] = self._walk_out(points[bad], directions[bad], clearance)
                continue
            query = o3d.core.Tensor(points[bad].astype(np.float32))
            closest = self._scene.compute_closest_points(query)
            foot = closest["points"].numpy().astype(np.float64)
            away = points[bad] - foot
            length = np.linalg.norm(away, axis=1, keepdims=True)
            face_normal = closest["primitive_normals"].numpy().astype(np.float64)
            direction = np.where(
                (sd[bad, None] > 1e-4) & (length > 1e-6),
                away / np.maximum(length, 1e-12),
                face_normal,
            )
            grow = 1.0 if directions is not None else 1.0 + 0.5 * max(round_ - 2, 0)
            points[bad] = foot + clearance * grow * direction
        return points

    def clear_faces(
        self, points: np.ndarray, faces: np.ndarray, clearance: float = 0.002, rounds: int = 5
    ) -> np.ndarray:
        """Lift the vertices of triangles (F, 3) whose centre is closer than ``clearance`` to
        the body (a long triangle can dip into it between vertices that are clear), away
        from the body's surface at that centre. Returns the moved points (N, 3)."""
        import open3d as o3d

        points = points.copy()
        for _ in range(rounds):
            centres = points[faces].mean(1)
            sd = self.signed_distance(centres)
            bad = np.flatnonzero(sd < clearance)
            if len(bad) == 0:
                break
            closest = self._scene.compute_closest_points(
                o3d.core.Tensor(centres[bad].astype(np.float32))
            )
            away = closest["primitive_normals"].numpy().astype(np.float64)
            lift = (clearance - sd[bad] + 0.001)[:, None] * away  # (B, 3)
            move = np.zeros_like(points)
            count = np.zeros(len(points))
            for k in range(3):
                np.add.at(move, faces[bad, k], lift)
                np.add.at(count, faces[bad, k], 1.0)
            points += move / np.maximum(count, 1.0)[:, None]
        return points

    def _walk_out(self, points, directions, clearance, step=0.002, max_steps=40):
        """Step points along directions until they are ``clearance`` outside the body."""
        for _ in range(max_steps):
            sd = self.signed_distance(points)
            bad = sd < clearance
            if not bad.any():
                break
            points[bad] += step * directions[bad]
        return points


_SKIN_CACHE: dict[int, np.ndarray] = {}
_CONTEXT_CACHE: OrderedDict = OrderedDict()
_CONTEXT_CACHE_SIZE = 8


def _skin_faces(body: BodyModel, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces of the largest connected component (the skin), cached per body model."""
    key = id(body)
    if key not in _SKIN_CACHE:
        from scipy.sparse.csgraph import connected_components

        _, label = connected_components(vertex_adjacency(len(vertices), faces), directed=False)
        main = np.bincount(label).argmax()
        _SKIN_CACHE[key] = faces[label[faces[:, 0]] == main]
    return _SKIN_CACHE[key]


def body_context(body: BodyModel, shape: torch.Tensor, pose_kind: str) -> BodyContext:
    """The canonical body (``"t"`` or ``"a"`` pose) of one shape (1, S); the last few are
    cached, since building several garments on one body is the common case."""
    if shape.dim() != 2 or shape.shape[0] != 1:
        raise ValueError(f"shape must be (1, {body.num_shape_params}), got {tuple(shape.shape)}")
    shape = shape.detach().to(torch.float32).cpu()
    key = (id(body), pose_kind, shape.numpy().tobytes())
    if key in _CONTEXT_CACHE:
        _CONTEXT_CACHE.move_to_end(key)
        return _CONTEXT_CACHE[key]
    with torch.no_grad():
        out = body.canonical(shape, pose_kind)
    vertices = out.vertices[0].double().numpy()
    faces = out.faces.cpu().numpy().astype(np.int64)
    ctx = BodyContext(
        output=out,
        pose_kind=pose_kind,
        vertices=vertices,
        faces=faces,
        joints=out.joints[0].double().numpy(),
        skin_faces=_skin_faces(body, vertices, faces),
        arm_mask=body.region_mask(("arms", "hands")).cpu().numpy(),
    )
    _CONTEXT_CACHE[key] = ctx
    if len(_CONTEXT_CACHE) > _CONTEXT_CACHE_SIZE:
        _CONTEXT_CACHE.popitem(last=False)
    return ctx
