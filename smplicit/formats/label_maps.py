"""Cloth-segmentation label maps: label schemes, reading maps by index, per-garment masks.

A *label scheme* (``configs/labels/NAME.yaml``; format ``smplicit-label-scheme/1``, every key
commented in ``configs/labels/example_custom.yaml``) says what each value of a parser's map
means:

- ``labels``: ``index: {name, maps_to, color}`` for every value the parser writes.
  ``maps_to`` is one *group* (``GROUPS``: ``background``, ``skin``, ``other``) or one or more
  *garment classes* (``GARMENT_CLASSES``). A pixel may belong to two garment classes (a dress
  is ``[upper, skirt]``), so masks are a boolean stack, not a single class map. A skin label
  may also say which part of the body it shows, ``body_part`` (``SKIN_PARTS``: head, arms,
  legs, torso); the body refinement moves that part onto those pixels.
- ``occluders``: garment class -> names (garment classes, groups, or the scheme's label
  names) that may be seen in front of it. Where one of them shows, the garment may be hidden
  there, so fitting treats those pixels as unknown for it rather than as "absent".
- ``color`` (optional, all labels or none): the palette of maps saved as RGB colour images.

Shipped: ``cihp`` (default; aliases ``lip``, ``rp-r-cnn``) and ``atr`` (SCHP's ATR model).

Reading (``read_label_map``) is always by index: a palette ('P') PNG gives its indices (PIL
keeps them; OpenCV would turn them into colours, so cv2 is never used for label maps), 8- and
16-bit greyscale maps give their values, and an RGB map is decoded with a palette by exact
colour match. JPEG label maps are refused: lossy compression changes label values.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = [
    "DEFAULT_MIN_AREA",
    "GARMENT_CLASSES",
    "GARMENT_MODELS",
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

SCHEME_FORMAT = "smplicit-label-scheme/1"
SCHEME_DIR = Path(__file__).resolve().parents[2] / "configs" / "labels"

GARMENT_CLASSES: tuple[str, ...] = ("upper", "coat", "pants", "skirt", "hair", "shoes")
"""Garment classes, in the order of ``GarmentMasks.masks``."""
GARMENT_MODELS: dict[str, str] = {"upper": "upper", "coat": "upper", "pants": "pants",
                                  "skirt": "skirt", "hair": "hair", "shoes": "shoes"}
"""Garment class -> the SMPLicit model that fits it (a coat: upper body, from the open jacket)."""
GROUPS: tuple[str, ...] = ("background", "skin", "other")
"""Non-garment groups: skin = face, arms, legs, torso skin; other = hat, glove, socks, ..."""

SKIN_PARTS: tuple[str, ...] = ("head", "arms", "legs", "torso")
"""Body parts a skin label may show (``body_part``), the order of ``GarmentMasks.skin_parts``.
"arms" and "legs" take both sides: left and right are named from the viewer in some datasets
and from the person in others."""

DEFAULT_MIN_AREA = 50
"""Pixels below which a connected region of one garment class counts as parser noise."""

_MAX_INDEX = 65535  # label maps are at most 16-bit


class LabelMapError(ValueError):
    """A label map or label scheme is unusable; the message names the file and the values."""


# ---------------------------------------------------------------------------------------------
# Schemes.


def _colour(value: Any, where: str) -> tuple[int, int, int]:
    ok = (isinstance(value, list | tuple) and len(value) == 3
          and all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255
                  for c in value))
    if not ok:
        raise LabelMapError(f"{where}: expected [r, g, b] with integers 0..255, got {value!r}")
    return (value[0], value[1], value[2])


def _index(key: Any, where: str) -> int:
    if isinstance(key, str) and key.strip().isdigit():
        key = int(key)
    if not isinstance(key, int) or isinstance(key, bool) or not 0 <= key <= _MAX_INDEX:
        raise LabelMapError(f"{where}: label index must be an integer 0..{_MAX_INDEX}, "
                            f"got {key!r}")
    return key


@dataclass(frozen=True)
class LabelScheme:
    """What the values of a parser's label map mean (see the module docstring)."""

    name: str
    """The scheme's name (``cloth_segmentation.scheme`` selects it by name or alias)."""
    labels: dict[int, str]
    """Label index -> label name, for every value the parser writes."""
    maps_to: dict[int, tuple[str, ...]]
    """Label index -> one group, or one or more garment classes."""
    occluders: dict[str, tuple[str, ...]]
    """Garment class -> classes, groups or label names that may lie in front of it."""
    body_parts: dict[int, str] = field(default_factory=dict)
    """Skin label index -> the body part it shows (``SKIN_PARTS``); labels without one absent."""
    palette: dict[int, tuple[int, int, int]] | None = None
    """Label index -> RGB colour of colour-coded maps; None when the scheme has none."""
    aliases: tuple[str, ...] = ()
    description: str = ""
    source: str = "<dict>"
    """Where the scheme was read from (for messages)."""

    @classmethod
    def from_dict(cls, data: Any, where: str = "<label scheme>") -> LabelScheme:
        """Validate a parsed scheme YAML; LabelMapError naming ``where`` and the key."""
        if not isinstance(data, Mapping):
            raise LabelMapError(f"{where}: expected a mapping, got {type(data).__name__}")
        allowed = {"format", "name", "aliases", "description", "labels", "occluders"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise LabelMapError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
        if data.get("format") != SCHEME_FORMAT:
            raise LabelMapError(f"{where}: format must be {SCHEME_FORMAT!r}, "
                                f"got {data.get('format')!r}")
        name = data.get("name")
        if not isinstance(name, str) or not name:
            raise LabelMapError(f"{where}: 'name' must be a non-empty string, got {name!r}")
        aliases = data.get("aliases") or []
        if not isinstance(aliases, list) or not all(isinstance(a, str) for a in aliases):
            raise LabelMapError(f"{where}: 'aliases' must be a list of strings")
        raw_labels = data.get("labels")
        if not isinstance(raw_labels, Mapping) or not raw_labels:
            raise LabelMapError(f"{where}: 'labels' must be a non-empty mapping "
                                "index -> {name, maps_to[, color]}")
        labels, maps_to, colours, body_parts = cls._parse_labels(raw_labels, where)
        if colours and len(colours) != len(labels):
            missing = sorted(set(labels) - set(colours))
            raise LabelMapError(f"{where}: labels {missing} have no 'color'; give a colour to "
                                "every label or to none")
        by_colour: dict[tuple[int, int, int], int] = {}
        for index, colour in colours.items():
            if colour in by_colour:
                raise LabelMapError(f"{where}: labels {by_colour[colour]} and {index} share the "
                                    f"colour {list(colour)}")
            by_colour[colour] = index
        occluders = cls._parse_occluders(data.get("occluders") or {}, set(labels.values()), where)
        return cls(name=name, labels=labels, maps_to=maps_to, occluders=occluders,
                   body_parts=body_parts, palette=colours or None, aliases=tuple(aliases),
                   description=str(data.get("description", "")), source=where)

    @staticmethod
    def _parse_labels(raw: Mapping, where: str):
        labels: dict[int, str] = {}
        maps_to: dict[int, tuple[str, ...]] = {}
        colours: dict[int, tuple[int, int, int]] = {}
        body_parts: dict[int, str] = {}
        for key, entry in raw.items():
            index = _index(key, f"{where}: labels")
            at = f"{where}: labels[{index}]"
            if index in labels:
                raise LabelMapError(f"{at}: index given twice")
            if not isinstance(entry, Mapping) or "name" not in entry or "maps_to" not in entry:
                raise LabelMapError(f"{at}: expected {{name, maps_to[, color]}}, got {entry!r}")
            extra = sorted(set(entry) - {"name", "maps_to", "color", "body_part"})
            if extra:
                raise LabelMapError(f"{at}: unknown key(s) {extra}; allowed: name, maps_to, "
                                    "color, body_part")
            label = entry["name"]
            if not isinstance(label, str) or not label:
                raise LabelMapError(f"{at}.name: expected a non-empty string, got {label!r}")
            if label in labels.values():
                raise LabelMapError(f"{at}.name: {label!r} names two labels")
            targets = entry["maps_to"]
            targets = [targets] if isinstance(targets, str) else targets
            if not isinstance(targets, list) or not targets:
                raise LabelMapError(f"{at}.maps_to: expected a group or a list of garment "
                                    f"classes, got {entry['maps_to']!r}")
            known = set(GARMENT_CLASSES) | set(GROUPS)
            bad = [t for t in targets if t not in known]
            if bad:
                raise LabelMapError(f"{at}.maps_to: unknown {bad}; garment classes: "
                                    f"{list(GARMENT_CLASSES)}, groups: {list(GROUPS)}")
            if any(t in GROUPS for t in targets) and len(set(targets)) > 1:
                raise LabelMapError(f"{at}.maps_to: {targets} mixes a group with other targets; "
                                    "a label is one group, or one or more garment classes")
            labels[index] = label
            maps_to[index] = tuple(dict.fromkeys(targets))
            if "color" in entry:
                colours[index] = _colour(entry["color"], f"{at}.color")
            if "body_part" in entry:
                part = entry["body_part"]
                if maps_to[index] != ("skin",):
                    raise LabelMapError(f"{at}.body_part: only skin labels show a body part; "
                                        f"this one maps to {list(maps_to[index])}")
                if part not in SKIN_PARTS:
                    raise LabelMapError(f"{at}.body_part: expected one of {list(SKIN_PARTS)}, "
                                        f"got {part!r}")
                body_parts[index] = part
        return (dict(sorted(labels.items())), dict(sorted(maps_to.items())), colours,
                dict(sorted(body_parts.items())))

    @staticmethod
    def _parse_occluders(raw: Any, label_names: set[str], where: str):
        if not isinstance(raw, Mapping):
            raise LabelMapError(f"{where}: 'occluders' must map garment classes to lists")
        occluders: dict[str, tuple[str, ...]] = {}
        known = set(GARMENT_CLASSES) | set(GROUPS) | label_names
        for garment, names in raw.items():
            at = f"{where}: occluders.{garment}"
            if garment not in GARMENT_CLASSES:
                raise LabelMapError(f"{at}: {garment!r} is not a garment class "
                                    f"{list(GARMENT_CLASSES)}")
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                raise LabelMapError(f"{at}: expected a list of names, got {names!r}")
            bad = sorted(set(names) - known)
            if bad:
                raise LabelMapError(f"{at}: unknown name(s) {bad}; use garment classes, groups "
                                    "or this scheme's label names")
            if garment in names:
                raise LabelMapError(f"{at}: a garment cannot lie in front of itself")
            occluders[garment] = tuple(dict.fromkeys(names))
        return occluders

    @classmethod
    def load(cls, path: str | Path) -> LabelScheme:
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise LabelMapError(f"cannot read label scheme {path}: {exc.strerror or exc}") from exc
        except yaml.YAMLError as exc:
            raise LabelMapError(f"label scheme {path} is not valid YAML: {exc}") from exc
        return cls.from_dict(data, str(path))

    def indices(self, target: str) -> np.ndarray:
        """(K,) int64 label indices mapped to a garment class or group, or of a label name."""
        if target in GARMENT_CLASSES or target in GROUPS:
            found = [i for i, targets in self.maps_to.items() if target in targets]
        elif target in self.labels.values():
            found = [i for i, name in self.labels.items() if name == target]
        else:
            raise KeyError(f"scheme {self.name!r} has no class, group or label {target!r}")
        return np.asarray(found, dtype=np.int64)


def available_schemes(folder: Path = SCHEME_DIR) -> dict[str, Path]:
    """Scheme name or alias -> its file, for the schemes in ``folder``."""
    found: dict[str, Path] = {}
    for path in sorted(Path(folder).glob("*.yaml")):
        scheme = LabelScheme.load(path)
        for name in (path.stem, scheme.name, *scheme.aliases):
            found.setdefault(name.lower(), path)
    return found


def load_scheme(name_or_path: str | Path) -> LabelScheme:
    """A shipped scheme by name or alias (``cihp``, ``lip``, ``atr``, ...) or a scheme file."""
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")) or "/" in text or Path(text).is_file():
        return LabelScheme.load(Path(text))
    if (SCHEME_DIR / f"{text}.yaml").is_file():  # by file name: no need to read the others
        return LabelScheme.load(SCHEME_DIR / f"{text}.yaml")
    schemes = available_schemes()
    path = schemes.get(text.lower())
    if path is None:
        raise LabelMapError(f"unknown label scheme {text!r}; shipped schemes: "
                            f"{sorted(schemes)} (or give the path of a scheme YAML)")
    return LabelScheme.load(path)


def load_palette(path: str | Path) -> dict[int, tuple[int, int, int]]:
    """Palette of colour-coded maps from a YAML file: ``palette: {index: [r, g, b]}``, or the
    colours of a scheme file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise LabelMapError(f"cannot read palette file {path}: {exc}") from exc
    if isinstance(data, Mapping) and "labels" in data:
        palette = LabelScheme.from_dict(data, str(path)).palette
        if palette is None:
            raise LabelMapError(f"{path}: the scheme gives no label colours")
        return palette
    if not isinstance(data, Mapping) or not isinstance(data.get("palette"), Mapping):
        raise LabelMapError(f"{path}: expected 'palette: {{index: [r, g, b], ...}}'")
    return {_index(k, f"{path}: palette"): _colour(v, f"{path}: palette[{k}]")
            for k, v in data["palette"].items()}


# ---------------------------------------------------------------------------------------------
# Reading maps.


def _describe_colours(codes: np.ndarray, counts: np.ndarray, limit: int = 8) -> str:
    shown = [f"({c >> 16}, {(c >> 8) & 255}, {c & 255}) x{n}"
             for c, n in zip(codes[:limit].tolist(), counts[:limit].tolist(), strict=True)]
    more = f" and {len(codes) - limit} more" if len(codes) > limit else ""
    return ", ".join(shown) + more


def read_label_map(source: bytes | str | Path,
                   palette: Mapping[int, Sequence[int]] | None = None,
                   where: str | None = None) -> np.ndarray:
    """Read a label map by index.

    Args:
        source: PNG bytes, or the path of a PNG file.
        palette: label index -> (r, g, b); needed only for RGB colour-coded maps, decoded by
            exact colour match.
        where: what to call the map in errors (default: the path, or "label map").

    Returns:
        (H, W) int32 label indices.

    Raises:
        LabelMapError naming ``where``: not an image, a JPEG, an RGB map without palette or
        with colours the palette lacks, an unsupported image mode, negative values.
    """
    from PIL import Image  # only label-map reading needs PIL

    if isinstance(source, bytes | bytearray | memoryview):
        data, where = bytes(source), where or "label map"
    else:
        where = where or str(source)
        try:
            data = Path(source).read_bytes()
        except OSError as exc:
            raise LabelMapError(f"cannot read label map {where}: {exc.strerror or exc}") from exc
    try:
        with Image.open(io.BytesIO(data)) as image:
            image.load()
            fmt, mode, array = image.format, image.mode, np.array(image)
    except Exception as exc:  # PIL raises many types for broken files
        raise LabelMapError(f"{where}: not a readable image ({type(exc).__name__}: {exc})") \
            from exc
    if fmt == "JPEG":
        raise LabelMapError(f"{where}: label maps must be lossless (PNG); JPEG compression "
                            "changes label values")
    if mode in ("P", "L", "1", "I;16", "I;16L", "I;16B", "I"):
        labels = array.astype(np.int32)
    elif mode in ("PA", "LA"):
        labels = array[..., 0].astype(np.int32)
    elif mode in ("RGB", "RGBA"):
        labels = _decode_colours(array[..., :3], palette, where)
    else:
        raise LabelMapError(f"{where}: unsupported image mode {mode!r}; use a palette PNG, "
                            "8/16-bit greyscale, or RGB with a palette")
    if labels.size and labels.min() < 0:
        raise LabelMapError(f"{where}: negative label values")
    return labels


def _decode_colours(rgb: np.ndarray, palette: Mapping[int, Sequence[int]] | None,
                    where: str) -> np.ndarray:
    if palette is None:
        raise LabelMapError(
            f"{where}: an RGB colour-coded label map needs a palette (label index -> colour) "
            "to be read; give one (the scheme's colours or cloth_segmentation.palette), or "
            "save the map as a palette PNG or 8-bit greyscale of label indices")
    rgb = rgb.astype(np.int64)
    codes = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    uniq, inverse, counts = np.unique(codes, return_inverse=True, return_counts=True)
    lookup = {(int(r) << 16) | (int(g) << 8) | int(b): int(i) for i, (r, g, b) in palette.items()}
    unknown = np.array([c not in lookup for c in uniq.tolist()])
    if unknown.any():
        raise LabelMapError(
            f"{where}: colours not in the palette: "
            f"{_describe_colours(uniq[unknown], counts[unknown])} (colour x pixel count)")
    values = np.array([lookup[c] for c in uniq.tolist()], dtype=np.int32)
    return values[inverse].reshape(codes.shape)


def _index_list(indices) -> str:
    ordered = sorted(indices)
    if ordered == list(range(ordered[0], ordered[-1] + 1)) and len(ordered) > 2:
        return f"{ordered[0]}..{ordered[-1]}"
    return str(ordered)


def check_label_values(label_map: np.ndarray, scheme: LabelScheme,
                       where: str = "label map") -> None:
    """LabelMapError naming ``where`` and the values of ``label_map`` (H, W) that ``scheme``
    does not define."""
    values, counts = np.unique(label_map, return_counts=True)
    bad = ~np.isin(values, np.fromiter(scheme.labels, dtype=np.int64))
    if bad.any():
        shown = ", ".join(f"{v} x{n}" for v, n in
                          zip(values[bad][:10].tolist(), counts[bad][:10].tolist(), strict=True))
        more = f" and {int(bad.sum()) - 10} more" if bad.sum() > 10 else ""
        raise LabelMapError(
            f"{where}: values {shown}{more} (value x pixel count) are not labels of scheme "
            f"{scheme.name!r}, which defines {_index_list(scheme.labels)}; wrong scheme? "
            "(choose it with cloth_segmentation.scheme)")


# ---------------------------------------------------------------------------------------------
# Garment masks.


def remove_small_regions(mask: np.ndarray, min_area: int) -> tuple[np.ndarray, np.ndarray]:
    """Split ``mask`` (H, W) bool into (kept, dropped): 8-connected regions of fewer than
    ``min_area`` pixels are dropped (``min_area <= 1`` keeps everything)."""
    mask = np.asarray(mask, dtype=bool)
    if min_area <= 1 or not mask.any():
        return mask.copy(), np.zeros_like(mask)
    from scipy import ndimage

    regions, _ = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    small = np.bincount(regions.ravel()) < min_area
    small[0] = False  # region 0 is outside the mask
    dropped = small[regions]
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
        over a T-shirt), or a region of the class too small to trust (``dropped``: a thin
        strand of hair is not evidence of no hair). Negative: the rest of the person's pixels,
        and the background.
        """
        k = self.classes.index(garment)
        mine = owned[person]
        others = owned.any(0) & ~mine
        unowned_labelled = ~self.background & ~owned.any(0)
        unknown = others | unowned_labelled | self.occluded[k] | self.dropped[k]
        positive = self.masks[k] & mine
        negative = ((mine & ~self.masks[k]) | self.background) & ~unknown
        return positive, negative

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
                  where: str = "label map") -> GarmentMasks:
    """Garment-class masks of a label map.

    Args:
        label_map: (H, W) integer label indices of ``scheme`` (see ``read_label_map``).
        scheme: what the indices mean.
        min_area: connected regions of one class with fewer pixels are dropped as noise
            (listed in ``dropped``); 0 keeps all.
        where: what to call the map in errors.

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
        kept[garment], dropped[garment] = remove_small_regions(raw, min_area)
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


def _voc_palette(count: int) -> np.ndarray:
    """(count, 3) uint8: the PASCAL-VOC bit palette (what SCHP writes into its PNGs)."""
    palette = np.zeros((count, 3), dtype=np.uint8)
    for index in range(count):
        code, colour = index, [0, 0, 0]
        for bit in range(8):
            for channel in range(3):
                colour[channel] |= ((code >> channel) & 1) << (7 - bit)
            code >>= 3
        palette[index] = colour
    return palette


def colorize_labels(label_map: np.ndarray, scheme: LabelScheme) -> np.ndarray:
    """(H, W, 3) uint8 preview of a label map, in the scheme's colours (VOC palette if none)."""
    size = max(int(label_map.max(initial=0)), max(scheme.labels)) + 1
    lut = _voc_palette(size)
    for index, colour in (scheme.palette or {}).items():
        lut[index] = colour
    return lut[np.asarray(label_map, dtype=np.int64)]
