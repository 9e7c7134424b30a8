"""The five garment clusters of SMPLicit and what each needs: canonical pose, the body
vertices it is encoded on (P_beta), the box where its field is sampled and meshed, and the
decoder sizes.

Boxes are not fixed numbers: a box is the bounding box of a body region of *this* body in the
cluster's canonical pose, grown by per-side margins, so the meshing grid stays tight around
tall and short bodies alike. (The official SMPL boxes are kept for official checkpoints.)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from smplicit.core.network import DecoderConfig

CLUSTERS = ("upper", "pants", "skirt", "hair", "shoes")

GARMENT_CLASSES: tuple[str, ...] = ("upper", "coat", "pants", "skirt", "hair", "shoes")
"""Garment classes of a cloth segmentation, in the order of ``GarmentMasks.masks``."""
GARMENT_MODELS: dict[str, str] = {"upper": "upper", "coat": "upper", "pants": "pants",
                                  "skirt": "skirt", "hair": "hair", "shoes": "shoes"}
"""Garment class -> the SMPLicit model that fits it (a coat: upper body, from the open jacket)."""


@dataclass(frozen=True)
class ClusterSpec:
    """Everything cluster-specific about one garment model."""

    name: str
    """Cluster name: upper, pants, skirt, hair or shoes."""
    canonical_pose: str
    """Body pose the garment lives in: 't' (T-pose) or 'a' (legs opened)."""
    encode_region: tuple[str, ...]
    """Body parts whose vertices give the K cluster vertices of P_beta."""
    num_clusters: int
    """K, the number of body vertices in P_beta."""
    box_region: tuple[str, ...]
    """Body parts whose bounding box, grown by the margins, is the sampling/meshing box."""
    margin_lo: tuple[float, float, float]
    """Box growth below the region's minimum corner (x, y, z), metres."""
    margin_hi: tuple[float, float, float]
    """Box growth above the region's maximum corner (x, y, z), metres."""
    iso_mm: float = 3.0
    """Level of the unsigned distance field that is meshed, millimetres (above the learned
    field's floor on the surface, ~2 mm for the shipped weights; raised to half the grid
    cell when the grid is coarser)."""
    band_dilate: tuple[int, ...] = (0,)
    """Rings of cells added around the surface cells at each refinement level of the
    meshing's narrow band (``meshing.UDFMeshing.dilate``; the last value repeats). The
    band's truncation rule can miss surface in large or flat cells; the last level's surface
    tracking recovers every piece connected to surface the band found, so no rings are
    needed: (0,) gave the dense 128^3 mesh face for face on every prototype and sample
    checked. Check: ``python benchmarks/bench_mesh_garments.py --compare-band 6``."""
    grid_divisor: int = 1
    """The cluster's meshing grid has ``resolution // grid_divisor`` cells per axis (never
    under 32): shoes' box is a fifth of the others', and at the common 128 its cells would
    be 1.2-2.5 mm, 4x the vertices for 0.04 mm of Chamfer (against 256^3)."""
    fixed_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    """A box that does not follow the body (official checkpoints): (min, max), metres; its
    level ``iso_mm`` is then used as it is."""

    @property
    def decoder(self) -> DecoderConfig:
        return DecoderConfig.preset(self.name)


SPECS: dict[str, ClusterSpec] = {
    "upper": ClusterSpec("upper", "t", ("torso", "arms"), 500, ("torso", "arms"),
                         (0.06, 0.32, 0.12), (0.06, 0.06, 0.12)),
    "pants": ClusterSpec("pants", "a", ("torso", "legs"), 500, ("legs",),
                         (0.10, 0.04, 0.12), (0.10, 0.32, 0.12)),
    "skirt": ClusterSpec("skirt", "a", ("torso", "legs"), 500, ("legs",),
                         (0.28, 0.04, 0.30), (0.28, 0.32, 0.30)),
    "hair": ClusterSpec("hair", "t", ("head", "torso"), 500, ("head",),
                        (0.10, 0.45, 0.14), (0.10, 0.06, 0.10)),
    "shoes": ClusterSpec("shoes", "t", ("left_foot",), 100, ("left_foot",),
                         (0.03, 0.03, 0.04), (0.03, 0.06, 0.04), grid_divisor=2),
}  # fmt: skip


def get_spec(name: str) -> ClusterSpec:
    if name not in SPECS:
        raise ValueError(f"unknown garment cluster {name!r}; expected one of {CLUSTERS}")
    return SPECS[name]


def cluster_box(
    spec: ClusterSpec, vertices: torch.Tensor, region_mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sampling/meshing box of a cluster on one body.

    Args:
        spec: the cluster (with a ``fixed_box``, that box is returned).
        vertices: (V, 3) body vertices in the cluster's canonical pose.
        region_mask: (V,) bool mask of ``spec.box_region``.
    Returns:
        box_min (3,), box_max (3,) metres, canonical frame.
    """
    if spec.fixed_box is not None:
        return (vertices.new_tensor(spec.fixed_box[0]), vertices.new_tensor(spec.fixed_box[1]))
    region = vertices[region_mask]
    lo = region.min(0).values - region.new_tensor(spec.margin_lo)
    hi = region.max(0).values + region.new_tensor(spec.margin_hi)
    return lo, hi
