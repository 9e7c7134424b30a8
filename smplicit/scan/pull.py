"""The Chamfer pull of ``scan.garment``: surface the code lacks, reached through its mesh.

The clipped L1 of the code fit has no gradient where the decoder's field is saturated
(beyond its 1 cm truncation), so a hem too short never grows. Each meshing of the current
code gives the scan-to-mesh Chamfer distance a gradient in z instead (``SurfacePull``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from smplicit.core.model import GarmentCode
from smplicit.core.network import UDF_UNITS_PER_METRE
from smplicit.core.udf_eval import FoldedDecoder
from smplicit.scan.garment import TrunkConstants, point_features


@dataclass(frozen=True, eq=False)
class SurfacePull:
    """A linear surrogate of the scan-to-mesh Chamfer distance in z (MeshSDF's rule).

    A vertex x of the level set C(x, z) = c moves by -dC / |grad C| along the unit gradient
    n when z changes C there by dC; so d(Chamfer)/dz = sum_j w_j dC(x_j)/dz with
    w_j = -(dL/dx_j . n_j) / |grad C(x_j)|, held fixed until the next meshing."""

    features: torch.Tensor
    """(J, 312) point features of the vertices."""
    weight: torch.Tensor
    """(J,) w_j, network units per network unit."""


def surface_pull(net, const: TrunkConstants, code: GarmentCode, cluster_verts: torch.Tensor,
                 vertices: np.ndarray, scan_points: np.ndarray, max_vertices: int,
                 rng: np.random.Generator) -> SurfacePull | None:
    """The pull (``SurfacePull``) on a mesh's canonical vertices (V, 3) of the L1 Chamfer
    mean_p |p - nearest vertex| (network units) from the garment's canonical scan points
    (G, 3)."""
    from scipy.spatial import cKDTree

    if len(vertices) == 0 or len(scan_points) == 0:
        return None
    _, j = cKDTree(vertices).query(scan_points, workers=1)
    diff = vertices[j] - scan_points  # (G, 3): dL/dv direction, one per scan point
    unit = diff / np.maximum(np.linalg.norm(diff, axis=1, keepdims=True), 1e-9)
    grad = np.zeros_like(vertices)
    np.add.at(grad, j, unit * UDF_UNITS_PER_METRE / len(scan_points))
    used = np.unique(j)
    if len(used) > max_vertices:  # a random share, scaled to the same expectation
        scale = len(used) / max_vertices
        used = rng.choice(used, max_vertices, replace=False)
    else:
        scale = 1.0
    pts = torch.from_numpy(vertices[used]).float()
    folded = FoldedDecoder.from_network(net, cluster_verts, None if code.z_cut is None
                                        else code.z_cut[None], code.z_style[None])
    _, g = folded.udf_grad(pts[None])
    g = g[0].double().numpy()  # (J, 3) network units per metre
    norm = np.maximum(np.linalg.norm(g, axis=1), 1e-6)
    weight = -np.einsum("ij,ij->i", grad[used], g / norm[:, None]) / norm * scale
    return SurfacePull(point_features(const, pts), torch.from_numpy(weight).float())
