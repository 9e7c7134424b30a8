"""Per-garment-class masks of a label map, with parser noise removed and occluded pixels
marked unknown (what the fitting stages read of a cloth segmentation)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from smplicit.core.clusters import GARMENT_CLASSES
from smplicit.formats.label_images import check_label_values
from smplicit.formats.label_schemes import GROUPS, SKIN_PARTS, LabelMapError, LabelScheme

__all__ = ["DEFAULT_FRAGMENT_REACH", "DEFAULT_MIN_AREA", "FRAGMENT_CLASSES", "GarmentMasks",
           "garment_masks", "remove_small_regions"]

DEFAULT_MIN_AREA = 50
"""Pixels below which a connected region of one garment class counts as parser noise."""


DEFAULT_FRAGMENT_REACH = 1.0
"""``fragment_reach`` of ``garment_masks``: a small region of a fragment class is kept within
this many bounding-box diagonals of a large region of its class."""

FRAGMENT_CLASSES = ("hair",)
"""Classes whose small regions near a large one are fragments of it, not noise: hair that
hangs beside the face and neck is cut off the cap by the face, in strands of 5-100 pixels,
and those strands are the view's one sign of the hair's length."""


def remove_small_regions(mask: np.ndarray, min_area: int,
                         reach: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Split ``mask`` (H, W) bool into (kept, dropped): 8-connected regions of fewer than
    ``min_area`` pixels are dropped (``min_area <= 1`` keeps everything), unless one lies
    within ``reach`` times the bounding-box diagonal of a region that is kept for its size
    (0: no region is kept that way)."""
    mask = np.asarray(mask, dtype=bool)
    if min_area <= 1 or not mask.any():
        return mask.copy(), np.zeros_like(mask)
    from scipy import ndimage

    regions, _ = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    small = np.bincount(regions.ravel()) < min_area
    small[0] = False  # region 0 is outside the mask
    dropped = small[regions]
    if reach > 0 and dropped.any() and not small[1:].all():
        height, width = mask.shape
        for index, window in enumerate(ndimage.find_objects(regions), start=1):
            if window is None or small[index]:
                continue
            rows, cols = window
            r = int(np.ceil(reach * np.hypot(rows.stop - rows.start, cols.stop - cols.start)))
            near = (slice(max(rows.start - r, 0), min(rows.stop + r, height)),
                    slice(max(cols.start - r, 0), min(cols.stop + r, width)))
            local = dropped[near]
            if not local.any():
                continue
            within = ndimage.distance_transform_edt(regions[near] != index) <= r
            reached = np.unique(regions[near][local & within])
            if reached.size:  # the whole region, also where it leaves the window
                dropped &= ~np.isin(regions, reached)
    return mask & ~dropped, dropped


@dataclass(frozen=True)
class GarmentMasks:
    """Per-garment-class masks of one label map (all arrays (.., H, W) bool)."""

    classes: tuple[str, ...]
    """Garment class names, the order of the stacks (``GARMENT_CLASSES``)."""
    masks: np.ndarray
    """(C, H, W) bool: pixels of each class after small-region cleanup (may overlap: dress)."""
    occluded: np.ndarray
    """(C, H, W) bool: pixels not of class c where something that may lie in front of c shows;
    unknown for fitting c."""
    dropped: np.ndarray
    """(C, H, W) bool: pixels of class c removed as regions under ``min_area``."""
    skin: np.ndarray
    """(H, W) bool: face, arms, legs, torso skin."""
    skin_parts: np.ndarray
    """(len(SKIN_PARTS), H, W) bool: the skin of each body part, where the scheme says which
    part a skin label shows (all False for a scheme that does not)."""
    other: np.ndarray
    """(H, W) bool: non-modelled items (hat, glove, sunglasses, scarf, socks, belt, bag...)."""
    background: np.ndarray
    """(H, W) bool."""
    label_map: np.ndarray
    """(H, W) uint16: the label indices read from the file."""
    scheme: str
    min_area: int

    def __post_init__(self) -> None:
        hw = tuple(self.background.shape)
        stack = (len(self.classes), *hw)
        for name in ("masks", "occluded", "dropped"):
            array = getattr(self, name)
            if array.dtype != bool or tuple(array.shape) != stack:
                raise ValueError(f"GarmentMasks.{name}: expected bool {stack}, "
                                 f"got {array.dtype} {tuple(array.shape)}")
        parts = (len(SKIN_PARTS), *hw)
        if self.skin_parts.dtype != bool or tuple(self.skin_parts.shape) != parts:
            raise ValueError(f"GarmentMasks.skin_parts: expected bool {parts}, got "
                             f"{self.skin_parts.dtype} {tuple(self.skin_parts.shape)}")
        for name in ("skin", "other", "background"):
            array = getattr(self, name)
            if array.dtype != bool or tuple(array.shape) != hw:
                raise ValueError(f"GarmentMasks.{name}: expected bool {hw}, "
                                 f"got {array.dtype} {tuple(array.shape)}")
        if tuple(self.label_map.shape) != hw:
            raise ValueError(f"GarmentMasks.label_map: expected {hw}, "
                             f"got {tuple(self.label_map.shape)}")

    def mask(self, garment: str) -> np.ndarray:
        """(H, W) bool mask of one garment class."""
        return self.masks[self.classes.index(garment)]

    def target_pixels(self, garment: str, owned: np.ndarray,
                      person: int) -> tuple[np.ndarray, np.ndarray]:
        """(positive, negative) (H, W) bool pixels of ``garment`` for one person; pixels in
        neither are unknown.

        owned: (P, H, W) bool pixels of each person (``person_masks``); person: index into it.
        Positive: the class, owned by the person. Unknown: owned by another person, labelled
        but owned by nobody, covered by a class that may lie over it (``occluded``: a coat
        over a T-shirt), or a region of the class too small to trust (``dropped``: a speck of
        a class is not evidence that the class is absent there). Negative: the rest of the
        person's pixels, and the background.
        """
        k = self.classes.index(garment)
        mine = owned[person]
        others = owned.any(0) & ~mine
        unowned_labelled = ~self.background & ~owned.any(0)
        unknown = others | unowned_labelled | self.occluded[k] | self.dropped[k]
        positive = self.masks[k] & mine
        negative = ((mine & ~self.masks[k]) | self.background) & ~unknown
        return positive, negative

    def dropped_for(self, person_pixels: np.ndarray, drop: str) -> GarmentMasks:
        """These masks with one person's pixels of a class left out of the fit.

        person_pixels: (H, W) bool; drop: ``"DROPPED->KEPT"`` (``person_masks``'
        ``lower_dropped`` entry of that person, e.g. ``"skirt->pants"``) or ``""`` (the masks
        themselves). The person's ``DROPPED`` pixels are no longer that class (so it is not
        fitted) and are unknown for ``KEPT``: they say neither that it is there (a stray blob
        on skin would stretch it) nor that it is not (a blob inside it).
        """
        if not drop:
            return self
        src, dst = (self.classes.index(c) for c in drop.split("->"))
        moved = self.masks[src] & person_pixels
        masks, occluded = self.masks.copy(), self.occluded.copy()
        masks[src] &= ~person_pixels
        occluded[dst] |= moved
        return dataclasses.replace(self, masks=masks, occluded=occluded)

    def skin_part(self, part: str) -> np.ndarray:
        """(H, W) bool skin of one body part (``SKIN_PARTS``)."""
        return self.skin_parts[SKIN_PARTS.index(part)]

    @property
    def frame(self) -> tuple[int, int]:
        """(width, height) of the masks: the working frame every fitting stage uses."""
        height, width = self.background.shape
        return width, height

    @property
    def present(self) -> tuple[str, ...]:
        """Classes with at least one pixel left after cleanup."""
        return tuple(c for c, m in zip(self.classes, self.masks, strict=True) if m.any())

    def to_npz(self) -> dict[str, np.ndarray]:
        """Arrays for an ``npz`` artifact (no pickles: names are a unicode array)."""
        return {"classes": np.array(self.classes), "masks": self.masks,
                "occluded": self.occluded, "dropped": self.dropped, "skin": self.skin,
                "skin_parts": self.skin_parts, "other": self.other, "background": self.background,
                "label_map": self.label_map, "scheme": np.array(self.scheme),
                "min_area": np.array(self.min_area, dtype=np.int64)}

    @classmethod
    def from_npz(cls, data: Mapping[str, np.ndarray]) -> GarmentMasks:
        return cls(classes=tuple(str(c) for c in data["classes"]), masks=data["masks"],
                   occluded=data["occluded"], dropped=data["dropped"], skin=data["skin"],
                   skin_parts=data["skin_parts"], other=data["other"], background=data["background"],
                   label_map=data["label_map"], scheme=str(data["scheme"]),
                   min_area=int(data["min_area"]))


def _lut_mask(label_map: np.ndarray, indices: np.ndarray, size: int) -> np.ndarray:
    lut = np.zeros(size, dtype=bool)
    lut[indices] = True
    return lut[label_map]


def garment_masks(label_map: np.ndarray, scheme: LabelScheme, min_area: int = DEFAULT_MIN_AREA,
                  where: str = "label map",
                  fragment_reach: float = DEFAULT_FRAGMENT_REACH) -> GarmentMasks:
    """Garment-class masks of a label map.

    Args:
        label_map: (H, W) integer label indices of ``scheme`` (see ``read_label_map``).
        scheme: what the indices mean.
        min_area: connected regions of one class with fewer pixels are dropped as noise
            (listed in ``dropped``); 0 keeps all.
        where: what to call the map in errors.
        fragment_reach: a small region of a class in ``FRAGMENT_CLASSES`` is kept when it
            lies within this many bounding-box diagonals of a region of its class that is
            large enough (``remove_small_regions``); 0 drops every small region.

    Raises:
        LabelMapError: values the scheme does not define, or not a 2-D integer map.
    """
    label_map = np.asarray(label_map)
    if label_map.ndim != 2 or not np.issubdtype(label_map.dtype, np.integer):
        raise LabelMapError(f"{where}: expected an (H, W) integer label map, got "
                            f"{label_map.dtype} {label_map.shape}")
    check_label_values(label_map, scheme, where)
    size = max(scheme.labels) + 1
    kept, dropped = {}, {}
    for garment in GARMENT_CLASSES:
        raw = _lut_mask(label_map, scheme.indices(garment), size)
        reach = fragment_reach if garment in FRAGMENT_CLASSES else 0.0
        kept[garment], dropped[garment] = remove_small_regions(raw, min_area, reach)
    groups = {g: _lut_mask(label_map, scheme.indices(g), size) for g in GROUPS}

    def named(name: str) -> np.ndarray:  # classes and groups before label names
        if name in kept:
            return kept[name]
        if name in groups:
            return groups[name]
        return _lut_mask(label_map, scheme.indices(name), size)

    occluded = {}
    for garment in GARMENT_CLASSES:
        cover = np.zeros(label_map.shape, dtype=bool)
        for name in scheme.occluders.get(garment, ()):
            cover |= named(name)
        occluded[garment] = cover & ~kept[garment]
    parts = [_lut_mask(label_map, np.asarray([i for i, p in scheme.body_parts.items()
                                              if p == part], np.int64), size)
             for part in SKIN_PARTS]
    return GarmentMasks(
        classes=GARMENT_CLASSES,
        masks=np.stack([kept[g] for g in GARMENT_CLASSES]),
        occluded=np.stack([occluded[g] for g in GARMENT_CLASSES]),
        dropped=np.stack([dropped[g] for g in GARMENT_CLASSES]),
        skin=groups["skin"], skin_parts=np.stack(parts), other=groups["other"],
        background=groups["background"],
        label_map=label_map.astype(np.uint16), scheme=scheme.name, min_area=int(min_area))
