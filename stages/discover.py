"""Item discovery: which images can be fitted, and the input files of each.

Two layouts are recognised, around an ``images/`` folder (file names matched by stem, image
extensions .jpg, .jpeg and .png mixed freely)::

    native (synthetic scenes)             original SMPLicit
    images/NAME.png                       images/NAME.jpg
    body_estimates/NAME.json              smpl_prediction/NAME_prediction_result.pkl (FrankMocap;
                                                             also smpl_prediction/mocap/...)
    cloth_segmentation/NAME.png           cloth_segmentation/NAME.png
    instance_segmentation/NAME.png        instance_segmentation/NAME.png   (optional)
    gt/NAME/index.json                    gt/NAME/index.json   (optional: synthetic truth)

A synthetic set's truth (``smplicit.synth.scenes``) is passed on only for ``render_check``'s
debug view from a turned camera; a dataset without a ``gt/`` folder costs no lookup for it.

The layout is decided per image by which body file exists (native first). Keyword arguments
override where each kind of file is looked for (``--body-estimates DIR`` and friends). An
image lacking a body estimate or a cloth segmentation is listed in ``skipped`` with what is
missing and what produces it; only when no image is usable is that an error.

Each folder is read once, with ``os.scandir``, and files are then looked up by name: no
``stat`` call per image and file, which on a network filesystem would cost more than the
listing itself for a dataset of tens of thousands of images.
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pipeline import GraphError, Item
from pipeline.graph import check_name

__all__ = [
    "IMAGE_EXTENSIONS",
    "ITEM_INPUTS",
    "OPTIONAL_ITEM_INPUTS",
    "DiscoveryError",
    "DiscoveryResult",
    "discover",
    "discover_items",
]

log = logging.getLogger("stages.discover")

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
ITEM_INPUTS = {"image": "image_rgb", "body_estimates": "bytes", "cloth_segmentation": "bytes",
               "instance_segmentation": "bytes", "ground_truth": "json"}
"""Item inputs for ``pipeline.Graph`` (name -> kind used to load the file)."""
OPTIONAL_ITEM_INPUTS = ("instance_segmentation", "ground_truth")

NATIVE_BODY_DIR = "body_estimates"
FRANKMOCAP_DIR = "smpl_prediction"
FRANKMOCAP_SUFFIX = "_prediction_result.pkl"
CLOTH_DIR = "cloth_segmentation"
INSTANCE_DIR = "instance_segmentation"
TRUTH_DIR, TRUTH_INDEX = "gt", "index.json"
_LOSSY = (".jpg", ".jpeg")
_RESERVED_NAMES = {"logs"}  # folders of OUT that an item may not take (pipeline.runner)


class DiscoveryError(ValueError):
    """No usable image: the message lists what each image lacks."""


@dataclass(frozen=True)
class DiscoveryResult:
    """Usable items, and the images left out with why."""

    items: list[Item]
    skipped: list[tuple[str, str]]
    """(image file name, what is missing and what produces it)."""
    notes: list[tuple[str, str]] = field(default_factory=list)
    """(image file name, remark) that do not stop the image: no instance map, both body
    formats present, ..."""


class _Listing:
    """The file names of each folder, read once (``os.scandir``) when first asked."""

    def __init__(self):
        self._names: dict[Path, frozenset[str] | None] = {}  # None: no such folder

    def _read(self, folder: Path) -> frozenset[str] | None:
        if folder not in self._names:
            try:
                with os.scandir(folder) as entries:
                    self._names[folder] = frozenset(
                        e.name for e in entries if e.is_file())  # d_type: no stat call
            except (FileNotFoundError, NotADirectoryError):
                self._names[folder] = None
        return self._names[folder]

    def is_file(self, path: Path) -> bool:
        return path.name in (self._read(path.parent) or ())

    def is_dir(self, folder: Path) -> bool:
        return self._read(folder) is not None


def _show(path: Path, root: Path) -> str:
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


def _list_images(images: Path | str | Sequence[Path | str]) -> tuple[list[Path], Path | None]:
    """Image files to consider, and the images folder (None for explicit files)."""
    if isinstance(images, str | Path):
        folder = Path(images)
        if folder.is_file():
            return [folder], None
        if not folder.is_dir():
            raise DiscoveryError(f"images folder {folder} does not exist")
        with os.scandir(folder) as entries:
            found = [folder / e.name for e in entries if not e.name.startswith(".")
                     and os.path.splitext(e.name)[1].lower() in IMAGE_EXTENSIONS
                     and e.is_file()]
        if not found and (folder / "images").is_dir():  # given the dataset root
            return _list_images(folder / "images")
        if not found:
            raise DiscoveryError(f"no images ({', '.join(IMAGE_EXTENSIONS)}) in {folder}")
        return sorted(found), folder
    paths = []
    for entry in images:
        entry = Path(entry)
        if entry.is_dir():
            paths.extend(_list_images(entry)[0])
        else:
            paths.append(entry)
    if not paths:
        raise DiscoveryError("no image paths given")
    return paths, None


def _find_body(stem: str, root: Path, override: Path | None, listing: _Listing
               ) -> tuple[list[Path], str]:
    """Existing body files for ``stem`` (native first), and the text for 'none found'."""
    if override is not None:
        native = [override / f"{stem}.json"]
        frank = [override / f"{stem}{FRANKMOCAP_SUFFIX}", override / "mocap" /
                 f"{stem}{FRANKMOCAP_SUFFIX}"]
    else:
        native = [root / NATIVE_BODY_DIR / f"{stem}.json"]
        frank = [root / FRANKMOCAP_DIR / f"{stem}{FRANKMOCAP_SUFFIX}",
                 root / FRANKMOCAP_DIR / "mocap" / f"{stem}{FRANKMOCAP_SUFFIX}"]
    expected = (f"no body estimate: expected {_show(native[0], root)} (native) or "
                f"{_show(frank[0], root)} (FrankMocap); run your body estimator or "
                "smplicit.synth.scenes")
    return [p for p in native + frank if listing.is_file(p)], expected


def _find_map(stem: str, folder: Path, root: Path, listing: _Listing
              ) -> tuple[Path | None, str | None]:
    """The PNG label map for ``stem`` in ``folder``, or why there is none usable."""
    png = folder / f"{stem}.png"
    if listing.is_file(png):
        return png, None
    for ext in _LOSSY:
        for candidate in (folder / f"{stem}{ext}", folder / f"{stem}{ext.upper()}"):
            if listing.is_file(candidate):
                return None, (f"{_show(candidate, root)} is a JPEG; label maps must be "
                              "lossless PNG (JPEG changes label values)")
    return None, f"expected {_show(png, root)}"


def _add_optional(inputs: dict[str, Path], stem: str, root: Path, instance_dir: Path | None,
                  listing: _Listing) -> str | None:
    """Add the optional inputs found for ``stem`` (the instance map, a synthetic truth) to
    ``inputs``; a note when an instance folder exists but lacks this image's map."""
    truth = root / TRUTH_DIR / stem / TRUTH_INDEX
    if listing.is_dir(root / TRUTH_DIR) and listing.is_file(truth):
        inputs["ground_truth"] = truth
    instance_folder = instance_dir or root / INSTANCE_DIR
    if not listing.is_dir(instance_folder):  # optional: no folder at all, no remark per image
        return None
    instance, why = _find_map(stem, instance_folder, root, listing)
    if instance is None:
        return f"no instance segmentation ({why}); people will be separated without it"
    inputs["instance_segmentation"] = instance
    return None


def discover(images: Path | str | Sequence[Path | str], *,
             body_estimates: Path | str | None = None,
             cloth_segmentation: Path | str | None = None,
             instance_segmentation: Path | str | None = None) -> DiscoveryResult:
    """Find the items of an images folder (or of explicit image files).

    Args:
        images: the ``images/`` folder (or the folder above it), or image file paths. Sibling
            folders are looked for next to each image's folder.
        body_estimates: folder of ``NAME.json`` or ``NAME_prediction_result.pkl`` instead of
            ``body_estimates/`` and ``smpl_prediction/``.
        cloth_segmentation: folder of ``NAME.png`` label maps instead of the sibling one.
        instance_segmentation: folder of ``NAME.png`` instance maps instead of the sibling one.

    Returns:
        The usable items (inputs ``image``, ``body_estimates``, ``cloth_segmentation`` and,
        when found, ``instance_segmentation`` and ``ground_truth``), the skipped images with
        reasons, and notes.

    Raises:
        DiscoveryError: the folder has no images, or no image is usable (the message lists
            what each one lacks).
    """
    paths, folder = _list_images(images)
    body_dir = Path(body_estimates) if body_estimates is not None else None
    cloth_dir = Path(cloth_segmentation) if cloth_segmentation is not None else None
    instance_dir = Path(instance_segmentation) if instance_segmentation is not None else None
    stems = Counter(p.stem for p in paths)
    listing = _Listing()
    items: list[Item] = []
    skipped: list[tuple[str, str]] = []
    notes: list[tuple[str, str]] = []
    for path in paths:
        stem, root = path.stem, path.parent.parent
        reasons = []
        if not listing.is_file(path):
            reasons.append(f"image {path} not found")
        elif path.suffix.lower() not in IMAGE_EXTENSIONS:
            reasons.append(f"not an image file ({', '.join(IMAGE_EXTENSIONS)})")
        if stems[stem] > 1:
            same = sorted(p.name for p in paths if p.stem == stem)
            reasons.append(f"several images share the name {stem!r} ({', '.join(same)}); "
                           "rename all but one")
        try:
            check_name("image name", stem, dots=True)
            if stem in _RESERVED_NAMES:
                reasons.append(f"{stem!r} is reserved (a folder of the output); rename it")
        except GraphError:
            reasons.append(f"name {stem!r} cannot name an output folder: use letters, digits, "
                           "'_', '-', '.'")
        bodies, body_missing = _find_body(stem, root, body_dir, listing)
        if not bodies:
            reasons.append(body_missing)
        elif len(bodies) > 1 and bodies[0].suffix == ".json":
            both = f"both {_show(bodies[0], root)} and {_show(bodies[1], root)} exist"
            notes.append((path.name, f"{both}; using the native one"))
        cloth, cloth_why = _find_map(stem, cloth_dir or root / CLOTH_DIR, root, listing)
        if cloth is None:
            reasons.append(f"no cloth segmentation: {cloth_why}; run a human parser (e.g. "
                           "SCHP with CIHP/LIP or ATR labels) or smplicit.synth.scenes")
        if reasons:
            skipped.append((path.name, "; ".join(reasons)))
            continue
        inputs = {"image": path, "body_estimates": bodies[0], "cloth_segmentation": cloth}
        note = _add_optional(inputs, stem, root, instance_dir, listing)
        if note:
            notes.append((path.name, note))
        items.append(Item(stem, inputs))
    if not items:
        where = folder if folder is not None else "the given paths"
        listed = "\n".join(f"  {name}: {why}" for name, why in skipped[:20])
        more = f"\n  ... and {len(skipped) - 20} more" if len(skipped) > 20 else ""
        raise DiscoveryError(f"no usable image in {where} ({len(skipped)} found, all lack "
                             f"inputs):\n{listed}{more}")
    return DiscoveryResult(items, skipped, notes)


def discover_items(images: Path) -> list[Item]:
    """``discover`` for ``pipeline.run_cli``: skipped images are logged as warnings."""
    result = discover(images)
    for name, why in result.skipped:
        log.warning("skipping %s: %s", name, why)
    for name, note in result.notes:
        log.info("%s: %s", name, note)
    return result.items
