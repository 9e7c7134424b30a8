"""A reconstruction being edited: its people (``EditPerson``) and the settings it was meshed
with (``EditScene``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from smplicit.body import BodyConfig, build_body_model
from smplicit.core.dressing import DressConfig
from smplicit.core.model import GarmentModelConfig, SMPLicit, build_garment_model
from smplicit.geometry.camera import Camera
from smplicit.geometry.layers import LAYERS

PARAMETERS_FORMAT = "smplicit-mesh-parameters/1"



@dataclass
class EditPerson:
    """One person of a reconstruction."""

    id: int
    shape: torch.Tensor
    """(1, S) body shape parameters."""
    pose: torch.Tensor
    """(1, 24, 3) axis-angle, SMPL joint layout."""
    transl: torch.Tensor
    """(1, 3) metres."""
    garments: dict[str, dict[str, Any]]
    """layer -> garment record (``class``, ``cluster``, ``z_cut``, ``z_style``, ``offset``)."""
    layers: dict[str, tuple[np.ndarray, np.ndarray]]
    """layer -> posed (vertices (V, 3) float32 world metres, faces (F, 3) int32); ``body``
    included."""
    colors: dict[str, np.ndarray] = field(default_factory=dict)
    """layer -> (V, 3) uint8 sRGB vertex colours, where the reconstruction has them; a
    garment that replaces another takes its colours (nearest vertex)."""
    bind: dict[str, tuple[np.ndarray, str]] = field(default_factory=dict)
    """Garment layer -> (canonical vertices, pose kind) of the layers meshed since loading
    (``PersonLayers.canonical``); layers read back from disk are known posed only."""


@dataclass
class EditScene:
    """A reconstruction being edited: its people and the settings it was meshed with."""

    parameters: dict[str, Any]
    """The ``parameters`` json it was loaded from (camera, body model, meshing settings)."""
    people: dict[int, EditPerson]
    dress: DressConfig
    body_config: BodyConfig
    garment_config: GarmentModelConfig
    history: list[dict[str, Any]] = field(default_factory=list)
    """The edits applied so far, oldest first (earlier edit runs included)."""

    @property
    def camera(self) -> Camera:
        return Camera.from_dict(self.parameters["camera"])

    def person(self, pid: int) -> EditPerson:
        if pid not in self.people:
            raise ValueError(f"no person {pid} in this reconstruction; people: "
                             f"{sorted(self.people)}")
        return self.people[pid]


def scene_model(scene: EditScene) -> SMPLicit:
    """The garment model (and body) the reconstruction was meshed with."""
    return build_garment_model(build_body_model(scene.body_config), scene.garment_config)


def in_layer_order(layers: dict[str, Any]) -> dict[str, Any]:
    """The same dict, its keys in ``LAYERS`` order (inner to outer)."""
    return {la: layers[la] for la in LAYERS if la in layers}

