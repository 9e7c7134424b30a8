"""Label schemes: what each value of a parser's cloth-segmentation map means.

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
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from smplicit.core.clusters import GARMENT_CLASSES

__all__ = [
    "GROUPS",
    "SCHEME_DIR",
    "SKIN_PARTS",
    "LabelMapError",
    "LabelScheme",
    "available_schemes",
    "load_palette",
    "load_scheme",
]

SCHEME_FORMAT = "smplicit-label-scheme/1"
SCHEME_DIR = Path(__file__).resolve().parents[2] / "configs" / "labels"

GROUPS: tuple[str, ...] = ("background", "skin", "other")
"""Non-garment groups: skin = face, arms, legs, torso skin; other = hat, glove, socks, ..."""

SKIN_PARTS: tuple[str, ...] = ("head", "arms", "legs", "torso")
"""Body parts a skin label may show (``body_part``), the order of ``GarmentMasks.skin_parts``.
"arms" and "legs" take both sides: left and right are named from the viewer in some datasets
and from the person in others."""

_MAX_INDEX = 65535  # label maps are at most 16-bit


class LabelMapError(ValueError):
    """A label map or label scheme is unusable; the message names the file and the values."""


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
