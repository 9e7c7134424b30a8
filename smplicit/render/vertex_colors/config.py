"""What ``sample_vertex_colors`` is configured with and what it returns: the layers it
knows, ``VertexColorConfig``, and the per-layer ``LayerColorRecord``s of a ``VertexColoring``."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from smplicit.core.clusters import GARMENT_CLASSES

BODY_LAYER = "body"
COLOR_LAYERS: tuple[str, ...] = (BODY_LAYER, *GARMENT_CLASSES)
"""Layers this module knows, in the order of ``stages.mesh_export.LAYERS``."""
VISIBILITY_METHODS = ("zbuffer", "raycast")
BACKFACE_RULES = ("auto", "cull", "two_sided")
FILL_METHODS = ("none", "nearest", "class_median", "default", "uncoloured", "empty")
"""``records[p][layer].fill``: every vertex visible; hidden ones from the nearest visible;
nothing visible and the class's labelled pixels' median; nothing visible, default colour;
body with nothing visible, left out; a layer without faces (default colour)."""


@dataclass(frozen=True)
class VertexColorConfig:
    """Configures ``sample_vertex_colors``."""

    visibility: str = "zbuffer"
    """"zbuffer" (one index pass of all layers) or "raycast" (one ray per vertex, the
    reference). zbuffer: the edge erosion comes free with it; raycast needs the index pass
    for that too and took 1.5-2x as long (200k vertices, 512-2048 px wide;
    ``python tests/test_vertex_colors.py``)."""
    footprint_px: int = 1
    """Median over (2r+1)^2 bilinear taps, one camera pixel apart; 0 = one bilinear tap."""
    edge_erosion_px: int = 2
    """Vertices within this many camera pixels of their layer's rendered region's edge (and
    of their class's labelled region's edge) are not sampled. 2: pixels an edge crosses mix
    both sides and a bilinear tap reads one pixel further, so 1 still bled (tests)."""
    depth_tolerance_m: float = 0.002
    """A surface more than this in front of a vertex hides it, metres; under the 3 mm layer
    clearance of mesh_layers, so a garment hides the body right under it."""
    min_facing_cos: float = 0.1
    """Vertices seen at a more grazing angle (|cos| of normal vs line of sight) are not
    sampled: their pixel mixes the surface with what lies beyond its silhouette."""
    backface: str = "auto"
    """"cull": skip vertices whose normal faces away; "two_sided": use |cos| (open garment
    sheets have no reliable outside); "auto": cull on closed meshes, two-sided on open."""
    smooth_iterations: int = 10
    """Rounds of neighbour averaging of the filled (hidden) vertices after the nearest fill."""
    min_visible_vertices: int = 10
    """A layer with fewer visible vertices is coloured as if none were visible."""
    default_color: tuple[int, int, int] = (128, 128, 128)
    """sRGB of a garment layer with nothing visible and no labelled pixels: neutral grey."""

    def __post_init__(self) -> None:
        if self.visibility not in VISIBILITY_METHODS:
            raise ValueError(f"VertexColorConfig.visibility: expected one of "
                             f"{VISIBILITY_METHODS}, got {self.visibility!r}")
        if self.backface not in BACKFACE_RULES:
            raise ValueError(f"VertexColorConfig.backface: expected one of {BACKFACE_RULES}, "
                             f"got {self.backface!r}")
        for name in ("footprint_px", "edge_erosion_px", "smooth_iterations",
                     "min_visible_vertices"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(f"VertexColorConfig.{name}: expected an integer >= 0, "
                                 f"got {value!r}")
        if not (np.isfinite(self.depth_tolerance_m) and self.depth_tolerance_m >= 0):
            raise ValueError(f"VertexColorConfig.depth_tolerance_m: expected >= 0 metres, "
                             f"got {self.depth_tolerance_m!r}")
        if not 0.0 <= self.min_facing_cos < 1.0:
            raise ValueError(f"VertexColorConfig.min_facing_cos: expected [0, 1), "
                             f"got {self.min_facing_cos!r}")
        color = np.asarray(self.default_color)
        if color.shape != (3,) or not np.all((color >= 0) & (color <= 255)):
            raise ValueError(f"VertexColorConfig.default_color: expected 3 integers 0..255, "
                             f"got {self.default_color!r}")


@dataclass(frozen=True)
class LayerColorRecord:
    """How one layer was coloured."""

    vertices: int
    """V, the layer's vertex count."""
    visible: int
    """Vertices sampled from the image."""
    fill: str
    """One of ``FILL_METHODS``."""
    median_color: tuple[int, int, int] | None
    """sRGB median of the layer's final colours; None when left uncoloured."""

    @property
    def visible_fraction(self) -> float:
        return self.visible / self.vertices if self.vertices else 0.0


@dataclass(frozen=True, eq=False)
class VertexColoring:
    """Result of ``sample_vertex_colors``."""

    colors: dict[int, dict[str, np.ndarray]]
    """person id -> layer -> (V, 3) uint8 sRGB per vertex; an uncoloured body is absent."""
    records: dict[int, dict[str, LayerColorRecord]]
    """person id -> layer -> how it was coloured (every input layer)."""
    visibility: str
    """The visibility method used."""

    def records_json(self) -> dict[str, Any]:
        """Plain JSON-able records: {str(person): {layer: {..., visible_fraction}}}."""
        return {str(p): {la: {**asdict(r), "visible_fraction": round(r.visible_fraction, 6)}
                         for la, r in layers.items()} for p, layers in self.records.items()}

