"""What is checked on a garment mesh: body coverage, connected components, and the raw and
delivered meshes of ``SMPLicit.mesh_canonical``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from smplicit.body import BodyModel
from smplicit.core.clusters import ClusterSpec
from smplicit.core.meshing import drop_nested_sheets, face_components, sheets_along_largest
from smplicit.core.model import CanonicalMeshing, GarmentCode, SMPLicit
from smplicit.geometry.surfaces import point_to_surface_mm

__all__ = ["Coverage", "coverage", "delivered_mesh", "largest_component_fraction", "mesh_raw",
           "shell_fraction"]


@dataclass(frozen=True)
class Coverage:
    """How much of the body a garment mesh covers (canonical pose of its cluster)."""

    arms: float
    """Fraction of arm vertices within the cover radius of the garment."""
    legs: float
    """Fraction of leg vertices within the cover radius."""
    min_y: float
    """Lowest point of the garment, metres (canonical frame; NaN for an empty mesh)."""


def coverage(body: BodyModel, spec: ClusterSpec, shape: torch.Tensor, vertices: np.ndarray,
             faces: np.ndarray, radius: float) -> Coverage:
    """Coverage of the body of ``shape`` (1, S) by a mesh (V, 3)/(F, 3) in the cluster's pose."""
    if len(faces) == 0:
        return Coverage(0.0, 0.0, float("nan"))
    with torch.no_grad():
        bv = body.canonical(shape, spec.canonical_pose).vertices[0].numpy()
    out = {}
    for region in ("arms", "legs"):
        d_mm = point_to_surface_mm(bv[body.region_mask(region).numpy()], vertices, faces)
        out[region] = float(np.mean(d_mm < radius * 1000))
    return Coverage(out["arms"], out["legs"], float(vertices[:, 1].min()))


def largest_component_fraction(faces: np.ndarray, n_vertices: int) -> tuple[int, float]:
    """(number of connected components, fraction of faces in the largest); faces (F, 3)."""
    if len(faces) == 0:
        return 0, 0.0
    n, face_labels = face_components(faces, n_vertices)
    return n, float(np.bincount(face_labels).max() / len(faces))


def shell_fraction(vertices: np.ndarray, faces: np.ndarray, gap: float) -> float:
    """Fraction of faces in the largest component plus the components lying along it.

    The meshed shell of a nearly closed garment (a shoe whose opening the iso level closes)
    is two nested sheets, ~2 iso apart and not connected: one surface, two components. A
    component whose median vertex lies within ``gap`` metres of the largest is counted with
    it (``meshing.sheets_along_largest``). vertices (V, 3), faces (F, 3)."""
    if len(faces) == 0:
        return 0.0
    face_labels, along = sheets_along_largest(vertices, faces, gap)
    return float(along[face_labels].mean())


def mesh_raw(model: SMPLicit, code: GarmentCode, shape: torch.Tensor,
             resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """``SMPLicit.mesh_canonical`` without its component filters: (V, 3), (F, 3).

    ``delivered_mesh(model, code.cluster, shape, resolution, v, f)`` of the result is what
    mesh_canonical returns (tests/test_model.py checks it), so one meshing serves both the
    raw validity test and the delivered mesh."""
    mesh = model.mesh_canonical(code, shape, resolution,
                                CanonicalMeshing(min_component_ratio=0.0, drop_sheets=False))
    return mesh.vertices, mesh.faces


def delivered_mesh(model: SMPLicit, cluster: str, shape: torch.Tensor, resolution: int,
                   vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filters of ``mesh_canonical`` on a ``mesh_raw`` mesh: components under 5 % of the
    largest dropped, then the sheets nested along it."""
    return drop_nested_sheets(vertices, faces, model.sheet_gap(cluster, shape, resolution),
                              min_ratio=0.05)
