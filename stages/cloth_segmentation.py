"""Stage ``cloth_segmentation``: a parser's label map -> per-garment boolean masks.

The label map is read by index (``smplicit.formats.label_maps.read_label_map``; RGB maps are
decoded with the scheme's colours or ``palette``) and mapped through a label scheme to the
garment classes (``upper``, ``coat``, ``pants``, ``skirt``, ``hair``, ``shoes``) and the groups
``skin``, ``other``, ``background``; small noisy regions are dropped per class.

Outputs:
- ``garment_masks`` (npz, ``GarmentMasks.to_npz``): ``classes`` (C,) str, ``masks``,
  ``occluded``, ``dropped`` (C, H, W) bool, ``skin``, ``other``, ``background`` (H, W) bool,
  ``skin_parts`` (4, H, W) bool (head, arms, legs, torso skin, from the scheme's ``body_part``),
  ``label_map`` (H, W) uint16, ``scheme``, ``min_area``.
- ``instances`` (npz): ``present`` () bool; ``instance_map`` (H, W) uint16 (0 background,
  1..N people), ``ids`` (N,) int32, ``areas`` (N,) int64 pixels. Without an instance map:
  ``present`` false, ``instance_map`` (0, 0), ``ids`` and ``areas`` empty.
- debug ``labels_preview`` (png): the label map in colour.

The cache key holds the scheme's and the palette's content (``cache_content``), not only
their names: editing a scheme file in place reruns this stage and what follows.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import Stage
from smplicit.formats.label_maps import (
    DEFAULT_MIN_AREA,
    LabelMapError,
    colorize_labels,
    garment_masks,
    load_palette,
    load_scheme,
    read_label_map,
)

__all__ = ["STAGE", "ClothSegmentationConfig", "instances_npz", "run"]


@dataclass(frozen=True)
class ClothSegmentationConfig:
    """Configures the ``cloth_segmentation`` stage."""

    scheme: str = "cihp"
    """Label scheme: a name or alias in configs/labels (cihp, lip, rp-r-cnn, atr) or a YAML path."""
    palette: Path | None = None
    """YAML palette of RGB colour-coded maps ({palette: {index: [r, g, b]}}); None: the scheme's."""
    min_region_area: int = DEFAULT_MIN_AREA
    """Regions of one garment class under this many pixels are dropped as noise (then unknown
    for fitting that class and left out of its render-check IoU); 0 keeps all."""

    def cache_content(self) -> dict[str, Any]:
        """What the scheme and palette files say, for the cache key (see
        ``pipeline.cache.significant_config``); an unreadable file is left to ``run``'s error."""
        try:
            scheme = load_scheme(self.scheme)
            palette = load_palette(self.palette) if self.palette is not None else None
        except (LabelMapError, OSError) as exc:
            return {"unreadable": str(exc)}
        return {"labels": scheme.labels, "maps_to": scheme.maps_to,
                "occluders": scheme.occluders, "body_parts": scheme.body_parts,
                "palette": scheme.palette if palette is None else palette}


def _check_size(array: np.ndarray, what: str, height: int, width: int) -> None:
    if array.shape[:2] != (height, width):
        raise LabelMapError(f"{what} is {array.shape[1]}x{array.shape[0]} pixels but the image "
                            f"is {width}x{height}; it must be the image's own map, unresized")


def instances_npz(instance_map: np.ndarray | None) -> dict[str, np.ndarray]:
    """The ``instances`` artifact of an (H, W) integer instance map, or its absent marker."""
    if instance_map is None:
        return {"present": np.array(False), "instance_map": np.zeros((0, 0), np.uint16),
                "ids": np.zeros(0, np.int32), "areas": np.zeros(0, np.int64)}
    if instance_map.max(initial=0) > np.iinfo(np.uint16).max:
        raise LabelMapError("instance_segmentation: person ids above 65535")
    ids, areas = np.unique(instance_map[instance_map > 0], return_counts=True)
    return {"present": np.array(True), "instance_map": instance_map.astype(np.uint16),
            "ids": ids.astype(np.int32), "areas": areas.astype(np.int64)}


def run(inputs: dict[str, Any], cfg: ClothSegmentationConfig) -> dict[str, Any]:
    """inputs: ``cloth_segmentation`` (PNG bytes), ``image`` (H, W, 3) uint8 for its size,
    ``instance_segmentation`` (PNG bytes or None)."""
    scheme = load_scheme(cfg.scheme)
    palette = load_palette(cfg.palette) if cfg.palette is not None else scheme.palette
    height, width = inputs["image"].shape[:2]
    labels = read_label_map(inputs["cloth_segmentation"], palette, where="cloth_segmentation")
    _check_size(labels, "cloth_segmentation", height, width)
    masks = garment_masks(labels, scheme, cfg.min_region_area, where="cloth_segmentation")
    instance_map = None
    if inputs.get("instance_segmentation") is not None:
        # Instance maps hold person ids, never colours: no palette.
        instance_map = read_label_map(inputs["instance_segmentation"], None,
                                      where="instance_segmentation")
        _check_size(instance_map, "instance_segmentation", height, width)
    return {"garment_masks": masks.to_npz(), "instances": instances_npz(instance_map),
            "labels_preview": colorize_labels(labels, scheme)}


STAGE = Stage(
    name="cloth_segmentation", version="2",  # 2: skin_parts
    inputs=("cloth_segmentation", "image", "instance_segmentation"),
    outputs={"garment_masks": "npz", "instances": "npz"},
    debug_outputs={"labels_preview": "png"},
    config_cls=ClothSegmentationConfig, run=run,
    description="label map -> per-garment masks (and the instance map, if any)",
)
