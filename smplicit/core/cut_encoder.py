"""The cut encoder of SMPLicit: body-occlusion image U -> z_cut.

U says which parts of the body a garment covers. Here it is a two-view (front, back)
orthographic image of the average body in the cluster's canonical pose: each pixel holds the
fraction of the region's body vertices projecting there that the garment covers. Because it
is made from vertex *indices* on a fixed reference body, U depends on the cut of the garment
only, not on the body it was built on.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from smplicit.body import BodyModel
from smplicit.core.clusters import ClusterSpec

U_RESOLUTION = 32


class OcclusionImager:
    """Turns covered body-vertex indices into U (2, R, R) for one cluster."""

    def __init__(self, body: BodyModel, spec: ClusterSpec, resolution: int = U_RESOLUTION):
        with torch.no_grad():
            canon = body.canonical(body.default_shape(1), spec.canonical_pose)
        verts = canon.vertices[0].numpy()
        faces = body.faces.numpy()
        normals = np.zeros_like(verts)
        tri = verts[faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        for k in range(3):
            np.add.at(normals, faces[:, k], fn)
        region = np.flatnonzero(body.region_mask(spec.box_region + spec.encode_region).numpy())
        xy = verts[region][:, :2]
        lo, hi = xy.min(0), xy.max(0)
        scale = (resolution - 1) / np.maximum(hi - lo, 1e-6).max()
        col = np.clip(((xy[:, 0] - lo[0]) * scale).round().astype(int), 0, resolution - 1)
        row = np.clip(((hi[1] - xy[:, 1]) * scale).round().astype(int), 0, resolution - 1)
        view = (normals[region, 2] < 0).astype(int)  # 0 front, 1 back
        self.region = region
        self.cell = (view * resolution + row) * resolution + col  # flat (2, R, R) index
        self.resolution = resolution
        self.count = np.bincount(self.cell, minlength=2 * resolution**2).astype(np.float32)
        self.num_vertices = len(verts)

    def __call__(self, covered: np.ndarray) -> np.ndarray:
        """covered (K,) int64 body-vertex indices -> U (2, R, R) float32 in [0, 1]."""
        mask = np.zeros(self.num_vertices, bool)
        mask[np.asarray(covered, dtype=np.int64)] = True
        hits = np.bincount(self.cell, weights=mask[self.region],
                           minlength=2 * self.resolution**2).astype(np.float32)
        u = np.where(self.count > 0, hits / np.maximum(self.count, 1), 0.0)
        return u.reshape(2, self.resolution, self.resolution).astype(np.float32)


class CutEncoder(nn.Module):
    """Small CNN f(U) -> z_cut. U (B, 2, 32, 32) -> (B, n_z_cut)."""

    def __init__(self, n_z_cut: int, resolution: int = U_RESOLUTION):
        super().__init__()
        self.n_z_cut = n_z_cut
        self.features = nn.Sequential(
            nn.Conv2d(2, 16, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
        )  # fmt: skip
        self.head = nn.Linear(64 * (resolution // 8) ** 2, n_z_cut)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        if u.dim() != 4 or u.shape[1] != 2:
            raise ValueError(f"U must be (B, 2, R, R), got {tuple(u.shape)}")
        return self.head(self.features(u).flatten(1))
