"""A seeded corruption model of human-parser label maps (CIHP/LIP indices).

A real parser's map of a clothed person differs from the exact one in a few recurring ways;
``corrupt_labels`` draws each of them with its own random amount:

1. *boundary jitter*: each label's region grows or shrinks by one to a few pixels (a
   shrinking region gives its pixels to the nearest other label, background included);
2. *wrong-class blobs*: a few blobs inside a garment or skin region take a neighbouring class
   a parser confuses it with (``CONFUSIONS``: shirt and jacket, pants and skirt, leg skin and
   pants, hair and face, ...);
3. *speckle*: small regions of a few pixels, inside the people, take a label seen near them;
4. *merges*: occasionally, for one person, every skirt pixel becomes pants (or the reverse),
   or every coat pixel upper clothes (or the reverse): the parser picked one class for the
   whole garment.

Background pixels stay background except where a region's boundary grows by a few pixels,
so the people's outlines stay the parser's kind of wrong (a few pixels off), and most pixels
keep their label. Deterministic given the seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

__all__ = ["CONFUSIONS", "MERGES", "CorruptionConfig", "CorruptionResult", "corrupt_labels"]

# CIHP/LIP label -> labels a parser plausibly gives its pixels instead.
CONFUSIONS: dict[int, tuple[int, ...]] = {
    2: (13, 1),  # hair: face, hat
    5: (7, 10, 6),  # upper clothes: coat, torso skin, dress
    6: (5, 12),  # dress: upper clothes, skirt
    7: (5,),  # coat: upper clothes
    9: (12, 16, 17),  # pants: skirt, leg skin
    10: (5,),  # torso skin: upper clothes
    12: (9, 6),  # skirt: pants, dress
    13: (2,),  # face: hair
    14: (15, 5, 7),  # left arm: right arm, upper clothes, coat
    15: (14, 5, 7),
    16: (17, 9, 12),  # left leg: right leg, pants, skirt
    17: (16, 9, 12),
    18: (19, 16, 9),  # left shoe: right shoe, left leg, pants
    19: (18, 17, 9),
}
MERGES: tuple[tuple[int, int], ...] = ((12, 9), (9, 12), (7, 5), (5, 7))
"""(from, to): a whole garment of one person relabelled (skirt as pants, coat as upper...)."""


@dataclass(frozen=True)
class CorruptionConfig:
    """How strongly label maps are corrupted."""

    jitter_probability: float = 0.7
    """Chance that a label's region grows or shrinks."""
    jitter_max_px: int = 3
    """Largest growth or shrinkage of a region, pixels (drawn uniformly from 1 to this)."""
    blobs_mean: float = 1.5
    """Mean number of wrong-class blobs per image (Poisson)."""
    blob_radius: tuple[float, float] = (0.15, 0.35)
    """Blob radius as a fraction of the equivalent radius of the region it lands in."""
    speckles_mean: float = 4.0
    """Mean number of speckle regions per image (Poisson)."""
    speckle_radius_px: tuple[float, float] = (1.0, 3.0)
    """Radius range of a speckle region, pixels."""
    merge_probability: float = 0.15
    """Chance, per person and entry of ``MERGES``, that the merge happens."""


@dataclass
class CorruptionResult:
    """A corrupted map and what was done to it."""

    labels: np.ndarray
    """(H, W) uint8 corrupted labels."""
    changed_fraction: float
    """Share of the people's pixels (clean label > 0) whose label changed."""
    operations: list[dict] = field(default_factory=list)
    """One entry per operation: {"op": jitter | blob | speckle | merge, ...}."""


def _disk(radius: float) -> np.ndarray:
    r = int(np.ceil(radius))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return xx ** 2 + yy ** 2 <= radius ** 2


def _nearest_other(labels: np.ndarray, region: np.ndarray) -> np.ndarray:
    """(H, W) labels where each pixel of ``region`` takes the label of the nearest pixel
    outside it (so a shrinking region hands its rim to its neighbours)."""
    _, (iy, ix) = ndimage.distance_transform_edt(region, return_indices=True)
    return labels[iy, ix]


def _jitter(labels: np.ndarray, rng: np.random.Generator, cfg: CorruptionConfig, log: list):
    present = [int(v) for v in np.unique(labels) if v > 0]
    for label in rng.permutation(present):
        if rng.random() >= cfg.jitter_probability:
            continue
        radius = int(rng.integers(1, cfg.jitter_max_px + 1))
        region = labels == label
        if rng.random() < 0.5:  # grow into whatever touches it
            grown = ndimage.binary_dilation(region, _disk(radius)) & ~region
            labels[grown] = label
            log.append({"op": "jitter", "label": int(label), "px": radius,
                        "pixels": int(grown.sum())})
        else:
            rim = region & ~ndimage.binary_erosion(region, _disk(radius))
            if rim.all() or not rim.any():
                continue
            labels[rim] = _nearest_other(labels, region)[rim]
            log.append({"op": "jitter", "label": int(label), "px": -radius,
                        "pixels": int(rim.sum())})


def _blobs(labels: np.ndarray, rng: np.random.Generator, cfg: CorruptionConfig, log: list):
    for _ in range(int(rng.poisson(cfg.blobs_mean))):
        candidates = [int(v) for v in np.unique(labels) if int(v) in CONFUSIONS]
        if not candidates:
            return
        label = candidates[int(rng.integers(len(candidates)))]
        region = labels == label
        ys, xs = np.nonzero(region)
        k = int(rng.integers(len(ys)))
        radius = max(1.5, rng.uniform(*cfg.blob_radius) * np.sqrt(len(ys) / np.pi))
        # An ellipse at a random angle: parsers' wrong patches are rarely round.
        aspect, angle = rng.uniform(0.5, 1.0), rng.uniform(0, np.pi)
        yy, xx = np.mgrid[:labels.shape[0], :labels.shape[1]]
        dy, dx = yy - ys[k], xx - xs[k]
        a = dx * np.cos(angle) + dy * np.sin(angle)
        b = -dx * np.sin(angle) + dy * np.cos(angle)
        blob = region & ((a / radius) ** 2 + (b / (aspect * radius)) ** 2 <= 1.0)
        wrong = CONFUSIONS[label][int(rng.integers(len(CONFUSIONS[label])))]
        labels[blob] = wrong
        log.append({"op": "blob", "label": label, "to": int(wrong), "pixels": int(blob.sum())})


def _speckles(labels: np.ndarray, rng: np.random.Generator, cfg: CorruptionConfig, log: list):
    people = labels > 0
    ys, xs = np.nonzero(people)
    if not len(ys):
        return
    h, w = labels.shape
    for _ in range(int(rng.poisson(cfg.speckles_mean))):
        k = int(rng.integers(len(ys)))
        radius = rng.uniform(*cfg.speckle_radius_px)
        disk = _disk(radius)
        r = disk.shape[0] // 2
        y0, x0 = ys[k] - r, xs[k] - r
        window = np.zeros_like(people)
        sy, sx = slice(max(y0, 0), min(y0 + disk.shape[0], h)), slice(max(x0, 0),
                                                                        min(x0 + disk.shape[1], w))
        window[sy, sx] = disk[sy.start - y0:sy.stop - y0, sx.start - x0:sx.stop - x0]
        window &= people
        # The speckle takes a label seen in a ring around it (not one from elsewhere).
        ring = ndimage.binary_dilation(window, iterations=int(np.ceil(radius)) + 2) & ~window
        nearby = [int(v) for v in np.unique(labels[ring & people]) if v != labels[ys[k], xs[k]]]
        if not nearby:
            continue
        to = nearby[int(rng.integers(len(nearby)))]
        labels[window] = to
        log.append({"op": "speckle", "to": to, "pixels": int(window.sum())})


def _merges(labels: np.ndarray, instances: np.ndarray | None, rng: np.random.Generator,
            cfg: CorruptionConfig, log: list):
    owners = np.ones(labels.shape, np.int64) if instances is None else instances.astype(np.int64)
    for person in [int(v) for v in np.unique(owners) if v > 0]:
        mine = owners == person
        for source, target in MERGES:
            hit = mine & (labels == source)
            if hit.any() and rng.random() < cfg.merge_probability:
                labels[hit] = target
                log.append({"op": "merge", "person": person, "label": source, "to": target,
                            "pixels": int(hit.sum())})


def corrupt_labels(labels: np.ndarray, seed: int, instances: np.ndarray | None = None,
                   cfg: CorruptionConfig = CorruptionConfig()) -> CorruptionResult:
    """A plausibly parser-like corrupted copy of a clean label map (see the module doc).

    Args:
        labels: (H, W) integer CIHP/LIP label map, 0 background.
        seed: the random seed (same seed and inputs, same result).
        instances: optional (H, W) person ids (0 background): merges are drawn per person;
            without it the image counts as one person.
        cfg: strengths of the operations.
    """
    clean = np.asarray(labels)
    if clean.ndim != 2 or not np.issubdtype(clean.dtype, np.integer):
        raise ValueError(f"labels must be an (H, W) integer map, got {clean.shape} {clean.dtype}")
    if instances is not None and np.shape(instances) != clean.shape:
        raise ValueError(f"instances must be {clean.shape} like labels, got {np.shape(instances)}")
    rng = np.random.default_rng(seed)
    out = clean.astype(np.uint8).copy()
    log: list[dict] = []
    _merges(out, instances, rng, cfg, log)  # first: a merged garment is then jittered as one
    _jitter(out, rng, cfg, log)
    _blobs(out, rng, cfg, log)
    _speckles(out, rng, cfg, log)
    people = clean > 0
    changed = float((out != clean)[people].mean()) if people.any() else 0.0
    return CorruptionResult(out, changed, log)
