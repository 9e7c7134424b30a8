"""Parameters of the procedural garments, the ``Garment`` result and the named prototypes.

Every parameter is a continuous value in a documented range (``RANGES``); ``sample(rng)``
draws one uniformly from those ranges. The geometry each value controls is built in
``garment_fitted.py`` (body-hugging parts) and ``garment_hanging.py`` (hanging parts).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import ClassVar

import numpy as np

CLUSTERS = ("upper", "pants", "skirt", "hair", "shoes")
# The canonical pose each cluster's garments are modelled in (the official SMPLicit choice).
CLUSTER_POSE = {"upper": "t", "pants": "a", "skirt": "a", "hair": "t", "shoes": "t"}


def _check_ranges(params) -> None:
    for name, (lo, hi) in params.RANGES.items():
        value = getattr(params, name)
        if not lo <= value <= hi:
            raise ValueError(f"{type(params).__name__}.{name} must be in [{lo}, {hi}], got {value}")


def _uniform(cls, rng: np.random.Generator) -> dict[str, float]:
    return {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in cls.RANGES.items()}


@dataclass(frozen=True)
class UpperParams:
    """Upper-body garment (top, T-shirt, long sleeves, jacket), modelled in the T-pose."""

    sleeve_length: float = 0.45
    """Fraction of the arm covered, from the shoulder joint (0: sleeveless) to the wrist (1)."""
    torso_length: float = 0.45
    """Hem height: 0 = natural waist, 1 = mid-thigh. Below the crotch the garment hangs as
    one tube around both legs instead of following each thigh."""
    neckline_depth: float = 0.15
    """Depth of the front neckline: 0 = crew neck at the base of the neck, 1 = a scoop
    about 15 cm deeper (and a little wider)."""
    looseness: float = 0.3
    """0 = tight (~1 cm off the body everywhere), 1 = loose (about 5 cm more at the hem,
    2 cm more at the cuffs); looseness grows from the chest toward the hem."""
    open_front: bool = False
    """An open jacket: the front is split down the midline by ``front_gap``."""
    front_gap: float = 0.05
    """Width in metres of the front split when ``open_front`` (ignored otherwise)."""

    cluster: ClassVar[str] = "upper"
    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "sleeve_length": (0.0, 1.0),
        "torso_length": (0.0, 1.0),
        "neckline_depth": (0.0, 1.0),
        "looseness": (0.0, 1.0),
        "front_gap": (0.03, 0.10),
    }
    OPEN_FRONT_PROBABILITY: ClassVar[float] = 0.25

    def __post_init__(self):
        _check_ranges(self)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> UpperParams:
        values = _uniform(cls, rng)
        return cls(**values, open_front=bool(rng.uniform() < cls.OPEN_FRONT_PROBABILITY))


@dataclass(frozen=True)
class PantsParams:
    """Trousers (shorts to long pants), modelled in the A-pose."""

    length: float = 0.95
    """Fraction of the leg covered, hip joint (0) to ankle joint (1); 0.2 = short shorts."""
    looseness: float = 0.3
    """0 = tight (~7 mm off the legs), 1 = loose (4 cm more from the upper thigh down);
    the waistband stays snug."""

    cluster: ClassVar[str] = "pants"
    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "length": (0.2, 1.0),
        "looseness": (0.0, 1.0),
    }

    def __post_init__(self):
        _check_ranges(self)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> PantsParams:
        return cls(**_uniform(cls, rng))


@dataclass(frozen=True)
class SkirtParams:
    """A skirt hanging from the waist, modelled in the A-pose."""

    length: float = 0.3
    """Hem height: 0 = mini (10 cm below the crotch), 1 = long (just above the ankles)."""
    flare: float = 0.3
    """0 = straight (hangs down from the widest point of hips and legs), 1 = flared (the
    radius grows by tan(35 deg) per metre below the hips)."""

    cluster: ClassVar[str] = "skirt"
    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "length": (0.0, 1.0),
        "flare": (0.0, 1.0),
    }

    def __post_init__(self):
        _check_ranges(self)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> SkirtParams:
        return cls(**_uniform(cls, rng))


@dataclass(frozen=True)
class ShoeParams:
    """A pair of shoes (one mesh, parts ``left`` and ``right``), modelled in the T-pose."""

    height: float = 0.0
    """Height of the opening: 0 = low shoe (below the ankle bone), 1 = ankle boot (a quarter
    of the way up the shin)."""

    cluster: ClassVar[str] = "shoes"
    RANGES: ClassVar[dict[str, tuple[float, float]]] = {"height": (0.0, 1.0)}

    def __post_init__(self):
        _check_ranges(self)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> ShoeParams:
        return cls(**_uniform(cls, rng))


@dataclass(frozen=True)
class HairParams:
    """Hair: a cap on the scalp, plus a sheet hanging behind the head for longer hair (T-pose)."""

    length: float = 0.0
    """0 = short cap ending at the nape, 1 = a sheet falling behind the back to mid-back."""
    volume: float = 0.3
    """0 = thin (~5 mm off the scalp), 1 = voluminous (~3 cm at the crown, the sheet spreads
    sideways and stands further off the back)."""

    cluster: ClassVar[str] = "hair"
    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "length": (0.0, 1.0),
        "volume": (0.0, 1.0),
    }

    def __post_init__(self):
        _check_ranges(self)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> HairParams:
        return cls(**_uniform(cls, rng))


GarmentParams = UpperParams | PantsParams | SkirtParams | ShoeParams | HairParams
PARAMS_OF_CLUSTER: dict[str, type] = {
    p.cluster: p for p in (UpperParams, PantsParams, SkirtParams, ShoeParams, HairParams)
}

PROTOTYPES: dict[str, GarmentParams] = {
    "t-shirt": UpperParams(sleeve_length=0.45, torso_length=0.45, neckline_depth=0.1,
                           looseness=0.3),
    "top": UpperParams(sleeve_length=0.0, torso_length=0.25, neckline_depth=0.5,
                       looseness=0.1),
    "long-sleeves": UpperParams(sleeve_length=1.0, torso_length=0.5, neckline_depth=0.1,
                                looseness=0.35),
    "open-jacket": UpperParams(sleeve_length=1.0, torso_length=0.8, neckline_depth=0.6,
                               looseness=0.6, open_front=True, front_gap=0.06),
    "shorts": PantsParams(length=0.3, looseness=0.4),
    "long-pants": PantsParams(length=0.95, looseness=0.3),
    "mini-skirt": SkirtParams(length=0.0, flare=0.3),
    "long-skirt": SkirtParams(length=0.9, flare=0.6),
    "short-hair": HairParams(length=0.0, volume=0.3),
    "long-hair": HairParams(length=0.9, volume=0.5),
    "shoe": ShoeParams(height=0.0),
    "boot": ShoeParams(height=1.0),
}  # fmt: skip


def garment_kind(params: GarmentParams) -> str:
    """A readable name for a parameter set (``t-shirt``, ``open-jacket``, ``long-pants``...)."""
    if isinstance(params, UpperParams):
        if params.open_front:
            return "open-jacket" if params.sleeve_length >= 0.15 else "open-vest"
        if params.sleeve_length < 0.15:
            return "top"
        return "t-shirt" if params.sleeve_length < 0.7 else "long-sleeves"
    if isinstance(params, PantsParams):
        if params.length < 0.45:
            return "shorts"
        return "capri-pants" if params.length < 0.75 else "long-pants"
    if isinstance(params, SkirtParams):
        if params.length < 0.35:
            return "mini-skirt"
        return "midi-skirt" if params.length < 0.65 else "long-skirt"
    if isinstance(params, ShoeParams):
        return "shoe" if params.height < 0.5 else "boot"
    if isinstance(params, HairParams):
        return "short-hair" if params.length < 0.3 else "long-hair"
    raise TypeError(f"not a garment parameter set: {type(params).__name__}")


@dataclass(frozen=True, eq=False)
class Garment:
    """One procedural garment: a single open triangle surface in its canonical pose.

    vertices: (V, 3) float32, canonical frame (Y up, +Z front, +X the body's left), metres,
        posed in ``canonical_pose`` (``"t"`` or ``"a"``).
    faces: (F, 3) int64, outward-facing (counter-clockwise seen from outside the body).
    covered_body_vertices: (K,) int64 indices of the body vertices the garment covers
        (for the body-occlusion image U).
    parts: names of the separate pieces (``("left", "right")`` for shoes, else ``("all",)``);
    vertex_part: (V,) int64 index into ``parts`` of every vertex.
    """

    cluster: str
    kind: str
    params: GarmentParams
    vertices: np.ndarray
    faces: np.ndarray
    canonical_pose: str
    covered_body_vertices: np.ndarray
    parts: tuple[str, ...] = ("all",)
    vertex_part: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        if self.cluster not in CLUSTERS:
            raise ValueError(f"cluster must be one of {CLUSTERS}, got {self.cluster!r}")
        v, f = self.vertices, self.faces
        if v.ndim != 2 or v.shape[1] != 3 or v.dtype != np.float32:
            raise ValueError(f"vertices must be (V, 3) float32, got {v.shape} {v.dtype}")
        if f.ndim != 2 or f.shape[1] != 3 or f.dtype != np.int64:
            raise ValueError(f"faces must be (F, 3) int64, got {f.shape} {f.dtype}")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("faces index outside the vertex array")
        if self.vertex_part is None:
            object.__setattr__(self, "vertex_part", np.zeros(len(v), dtype=np.int64))
        if self.vertex_part.shape != (len(v),):
            raise ValueError(f"vertex_part must be ({len(v)},), got {self.vertex_part.shape}")

    def part_mesh(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (V', 3) and faces (F', 3) of one part (e.g. the ``left`` shoe), reindexed."""
        if name not in self.parts:
            raise ValueError(f"{self.kind} has parts {self.parts}, not {name!r}")
        keep = self.vertex_part == self.parts.index(name)
        new_index = np.cumsum(keep) - 1
        faces = self.faces[keep[self.faces].all(1)]
        return self.vertices[keep], new_index[faces].astype(np.int64)


def params_dict(params: GarmentParams) -> dict[str, float | bool]:
    """The parameter values as a plain dict (for configs, hashing and logs)."""
    return {f.name: getattr(params, f.name) for f in fields(params)}
