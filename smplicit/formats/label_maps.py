"""Cloth-segmentation label maps: one import for the schemes, the maps and the garment masks.

The parts live in modules of their own:

- ``label_schemes``: what each value of a parser's map means (``LabelScheme``, shipped and
  custom scheme files, palettes).
- ``label_images``: reading maps by index, checking their values against a scheme, colour
  previews.
- ``garment_masks``: per-garment-class masks of a map, small regions dropped as parser noise
  and occluded pixels marked unknown.

The garment classes themselves (``GARMENT_CLASSES``, ``GARMENT_MODELS``) belong to the garment
models, in ``smplicit.core.clusters``.
"""

from __future__ import annotations

from smplicit.formats.garment_masks import (
    DEFAULT_FRAGMENT_REACH,
    DEFAULT_MIN_AREA,
    GarmentMasks,
    garment_masks,
    remove_small_regions,
)
from smplicit.formats.label_images import check_label_values, colorize_labels, read_label_map
from smplicit.formats.label_schemes import (
    GROUPS,
    SCHEME_DIR,
    SKIN_PARTS,
    LabelMapError,
    LabelScheme,
    available_schemes,
    load_palette,
    load_scheme,
)

__all__ = [
    "DEFAULT_FRAGMENT_REACH",
    "DEFAULT_MIN_AREA",
    "GROUPS",
    "SCHEME_DIR",
    "SKIN_PARTS",
    "GarmentMasks",
    "LabelMapError",
    "LabelScheme",
    "available_schemes",
    "check_label_values",
    "colorize_labels",
    "garment_masks",
    "load_palette",
    "load_scheme",
    "read_label_map",
    "remove_small_regions",
]
