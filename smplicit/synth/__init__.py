"""Procedural synthetic data: garments on the canonical body (see ``garments.py``)."""

from __future__ import annotations

from smplicit.synth.garment_params import (
    CLUSTER_POSE,
    CLUSTERS,
    PARAMS_OF_CLUSTER,
    PROTOTYPES,
    Garment,
    GarmentParams,
    HairParams,
    PantsParams,
    ShoeParams,
    SkirtParams,
    UpperParams,
    garment_kind,
    params_dict,
)
from smplicit.synth.garments import garment_to_posed, make_garment, sample_garment

__all__ = [
    "CLUSTERS",
    "CLUSTER_POSE",
    "PARAMS_OF_CLUSTER",
    "PROTOTYPES",
    "Garment",
    "GarmentParams",
    "HairParams",
    "PantsParams",
    "ShoeParams",
    "SkirtParams",
    "UpperParams",
    "garment_kind",
    "garment_to_posed",
    "make_garment",
    "params_dict",
    "sample_garment",
]
