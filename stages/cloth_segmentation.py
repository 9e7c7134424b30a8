"""Stage ``cloth_segmentation``: a parser's label map -> per-garment boolean masks.

The label map is read by index (``smplicit.formats.label_maps.read_label_map``; RGB maps are
decoded with the scheme's colours or ``palette``) and mapped through a label scheme to the
garment classes (``upper``, ``coat``, ``pants``, ``skirt``, ``hair``, ``shoes``) and the groups
``skin``, ``other``, ``background``. Two cleanups come first: a small island of one garment
label wholly inside another label's region (a parser's wrong-class blob: a patch of a skirt
read as pants) takes the labels around it (``smplicit.formats.label_islands``; each is
logged), and small noisy regions are dropped per class (not a strand of hair near the rest of
the hair).

Outputs:
- ``garment_masks`` (npz, ``GarmentMasks.to_npz``): ``classes`` (C,) str, ``masks``,
  ``occluded``, ``dropped`` (C, H, W) bool, ``skin``, ``other``, ``background`` (H, W) bool,
  ``skin_parts`` (4, H, W) bool (head, arms, legs, torso skin, from the scheme's ``body_part``),
  ``label_map`` (H, W) uint16, ``scheme``, ``min_area``.
- ``instances`` (npz): ``present`` () bool; ``instance_map`` (H, W) uint16 (0 background,
  1..N people), ``ids`` (N,) int32, ``areas`` (N,) int64 pixels. Without an instance map:
  ``present`` false, ``instance_map`` (0, 0), ``ids`` and ``areas`` empty.
- debug ``labels_preview`` (png): the label map in colour.

All of them are in the working frame (``max_side``): the image's size, or smaller for large
images. A map may come at another resolution than its image, not another aspect ratio.

The cache key holds the scheme's and the palette's content (``cache_content``), not only
their names: editing a scheme file in place reruns this stage and what follows.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import Stage
from smplicit.formats.label_islands import absorb_islands
from smplicit.formats.label_maps import (
    DEFAULT_FRAGMENT_REACH,
    DEFAULT_MIN_AREA,
    LabelMapError,
    check_label_values,
    colorize_labels,
    garment_masks,
    load_palette,
    load_scheme,
    read_label_map,
)
from stages.common import working_size

__all__ = ["STAGE", "ClothSegmentationConfig", "instances_npz", "run", "to_frame"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ClothSegmentationConfig:
    """Configures the ``cloth_segmentation`` stage."""

    scheme: str = "cihp"
    """Label scheme: cihp (also lip, rp-r-cnn), atr (SCHP-ATR) or a YAML path. A name or
    alias of configs/labels, or a file laid out as they are."""
    palette: Path | None = None
    """YAML palette of RGB colour-coded maps ({palette: {index: [r, g, b]}}); None: the scheme's."""
    min_region_area: int = DEFAULT_MIN_AREA
    """Regions of a class under this many pixels are dropped; 0 keeps all. They are noise:
    unknown for fitting that class and left out of its render-check IoU."""
    fragment_reach: float = DEFAULT_FRAGMENT_REACH
    """A hair region under ``min_region_area`` is kept when it lies within this many
    bounding-box diagonals of a larger hair region: a strand beside the face and neck, cut off
    the cap by the face, and the view's one sign of the hair's length (dropped, it left long
    hair unseen); 0 drops it as noise."""
    island_share: float = 0.25
    """A garment region of at least ``min_region_area`` pixels inside one other region
    (``island_enclosure`` of its ring of neighbouring pixels) and at most this share of its
    area takes that region's labels: a parser's wrong-class blob, not a garment; 0 turns it
    off."""
    island_enclosure: float = 0.9
    """Share of an island's ring of neighbouring pixels, background aside, that one other
    label group (of one person, with an instance map) must hold."""
    island_background: float = 0.25
    """Most of an island's ring that may be background (a blob at a region's edge meets it a
    little; hair over a head, a garment of its own, meets it more)."""
    max_side: int = 1280
    """Larger images are fitted at this longer side, pixels; 0: full size. This is the
    working resolution: the maps are resampled so that the longer side has this many pixels
    and the camera follows; every later stage works in this frame, and ``mesh_layers``
    writes the image's own camera too."""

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


def to_frame(array: np.ndarray, what: str, image_size: tuple[int, int],
             frame: tuple[int, int]) -> np.ndarray:
    """An (h, w) label or instance map resampled (nearest pixel centre) to ``frame`` (W, H).
    The map may come at another resolution than the ``image_size`` (W, H) image, as some
    parsers write them, but not with another aspect ratio."""
    (w_img, h_img), (w, h) = image_size, frame
    h_in, w_in = array.shape[:2]
    if abs(w_in * h_img / w_img - h_in) > 1.0:
        raise LabelMapError(f"{what} is {w_in}x{h_in} pixels but the image is {w_img}x{h_img}: "
                            "another aspect ratio, so it is not this image's map")
    if (w_in, h_in) == (w, h):
        return array
    rows = np.minimum(((np.arange(h) + 0.5) * h_in / h).astype(np.int64), h_in - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * w_in / w).astype(np.int64), w_in - 1)
    return array[rows[:, None], cols[None, :]]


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
    frame = working_size(width, height, cfg.max_side)
    labels = read_label_map(inputs["cloth_segmentation"], palette, where="cloth_segmentation")
    labels = to_frame(labels, "cloth_segmentation", (width, height), frame)
    instance_map = None
    if inputs.get("instance_segmentation") is not None:
        # Instance maps hold person ids, never colours: no palette.
        instance_map = read_label_map(inputs["instance_segmentation"], None,
                                      where="instance_segmentation")
        instance_map = to_frame(instance_map, "instance_segmentation", (width, height), frame)
    check_label_values(labels, scheme, "cloth_segmentation")
    # Regions under min_region_area are noise, the next step's: left as they are here.
    labels, islands = absorb_islands(labels, scheme, cfg.island_share, cfg.island_enclosure,
                                     cfg.island_background, instance_map, cfg.min_region_area)
    for island in islands:
        log.info("cloth_segmentation: a %s island of %d px at %s (%.0f %% of the %s around it) "
                 "takes that region's labels", "/".join(island.target), island.pixels,
                 island.centre, 100 * island.share, "/".join(island.into))
    masks = garment_masks(labels, scheme, cfg.min_region_area, where="cloth_segmentation",
                          fragment_reach=cfg.fragment_reach)
    return {"garment_masks": masks.to_npz(), "instances": instances_npz(instance_map),
            "labels_preview": colorize_labels(labels, scheme)}


STAGE = Stage(
    # 4: islands; 5: min_region_area; 6: LAYERED; 7: hair strands
    name="cloth_segmentation", version="7",
    inputs=("cloth_segmentation", "image", "instance_segmentation"),
    outputs={"garment_masks": "npz", "instances": "npz"},
    debug_outputs={"labels_preview": "png"},
    config_cls=ClothSegmentationConfig, run=run,
    description="label map -> per-garment masks (and the instance map, if any)",
)
