"""Small islands of one garment label inside another label's region, given back to it.

A parser confuses neighbouring classes in blobs: a patch of a skirt read as pants, of a leg
read as pants, of a coat read as upper clothes. Such a blob is a connected region of a garment
class that lies wholly inside one other region (its ring of neighbouring pixels is almost all
of one label group) and is small beside it. Fitted as it stands, it makes a garment the person
does not wear (a pair of trousers from 70 pixels inside a skirt, drawn over the bare legs) and
punches a hole in the garment around it. A real garment seen through another one can look
like one: a T-shirt between the lapels of an open jacket may be enclosed by the jacket, so an
upper-body region inside a coat is never an island (``LAYERED``); shoes, small by nature,
never are either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from smplicit.formats.label_schemes import LabelScheme

__all__ = ["LAYERED", "Island", "absorb_islands"]

_EIGHT = np.ones((3, 3), dtype=bool)
LAYERED = ((("upper",), ("coat",)),)
"""(island's classes, surrounding classes) that are a garment worn under an open one, not a
parser's blob."""


@dataclass(frozen=True)
class Island:
    """One region relabelled."""

    target: tuple[str, ...]
    """What its labels mapped to (garment classes)."""
    into: tuple[str, ...]
    """What the surrounding labels map to (the island's pixels take their labels)."""
    pixels: int
    share: float
    """Its area over the surrounding region's."""
    enclosure: float
    """Share of its ring of neighbouring pixels (background aside) that the surrounding
    labels hold."""
    centre: tuple[int, int]
    """(x, y) pixel of its centroid, for messages."""


def _groups(label_map: np.ndarray, scheme: LabelScheme) -> tuple[np.ndarray, list]:
    """(H, W) group index of every pixel and the groups' targets (the ``maps_to`` tuples);
    labels that map alike share a group (left and right leg)."""
    targets = sorted(set(scheme.maps_to.values()))
    lut = np.zeros(max(scheme.labels) + 1, np.int64)
    for index, target in scheme.maps_to.items():
        lut[index] = targets.index(target)
    return lut[label_map], targets


def absorb_islands(label_map: np.ndarray, scheme: LabelScheme, max_share: float = 0.25,
                   min_enclosure: float = 0.9, max_background: float = 0.25,
                   instances: np.ndarray | None = None, min_pixels: int = 0,
                   ) -> tuple[np.ndarray, list[Island]]:
    """Give each garment island to the region around it (see the module doc).

    Args:
        label_map: (H, W) integer labels of ``scheme`` (values already checked).
        max_share: an island is at most this share of the surrounding region's area
            (0 turns the rule off).
        min_enclosure: at least this share of the island's ring (the pixels 8-adjacent to
            it) that is not background is of one other label group (and one person, where
            ``instances`` says whose pixels are whose).
        max_background: at most this share of the ring is background (a blob can sit at a
            region's edge; a garment of its own, hair over the head, meets the background
            more).
        instances: optional (H, W) integer person ids: the ring is counted per person, and
            one person's garment in front of another's is not an island of the other's.
        min_pixels: smaller regions are left alone (the noise rule's: ``min_region_area``).
    Returns:
        The relabelled map (a copy; the input when nothing changed) and the islands, each
        pixel of which took the label of the nearest pixel of the surrounding region.
        Shoes are never islands: small by nature, they end a leg, and parsers do not read a
        patch of a trouser as a shoe. Nor is an upper garment inside a coat (``LAYERED``).
    """
    if max_share <= 0:
        return label_map, []
    group, targets = _groups(label_map, scheme)
    who = np.zeros_like(group) if instances is None else np.asarray(instances, np.int64)
    if who.shape != group.shape:
        raise ValueError(f"absorb_islands: instances {who.shape} against labels {group.shape}")
    key = group * (int(who.max(initial=0)) + 1) + who  # (label group, person) of each pixel
    background = [i for i, t in enumerate(targets) if t == ("background",)]
    garment = [i for i, t in enumerate(targets)
               if t[0] not in ("background", "skin", "other") and "shoes" not in t]
    regions_of: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def regions(g: int) -> tuple[np.ndarray, np.ndarray]:  # (labels, areas) of one group
        if g not in regions_of:
            lab, _ = ndimage.label(group == g, structure=_EIGHT)
            regions_of[g] = (lab, np.bincount(lab.ravel()))
        return regions_of[g]

    out, islands = None, []
    H, W = label_map.shape
    for g in garment:
        lab, areas = regions(g)
        for k, box in enumerate(ndimage.find_objects(lab), start=1):
            if box is None or areas[k] < min_pixels:
                continue
            ys = slice(max(box[0].start - 1, 0), min(box[0].stop + 1, H))
            xs = slice(max(box[1].start - 1, 0), min(box[1].stop + 1, W))
            mine = lab[ys, xs] == k
            ring = ndimage.binary_dilation(mine, _EIGHT) & ~mine
            in_background = np.isin(group[ys, xs][ring], background)
            if not ring.any() or in_background.mean() > max_background:
                continue
            around = key[ys, xs][ring][~in_background]
            if not len(around):  # all background (only with max_background 1)
                continue
            keys, counts = np.unique(around, return_counts=True)
            top = int(np.argmax(counts))
            enclosure = counts[top] / len(around)
            into, host_person = divmod(int(keys[top]), int(who.max(initial=0)) + 1)
            island_person = np.bincount(who[ys, xs][mine]).argmax()
            if (enclosure < min_enclosure or host_person != island_person
                    or (targets[g], targets[into]) in LAYERED):
                continue  # not inside one region, inside another person's, or worn under it
            # The surrounding region: the one of the ``into`` group holding most of the ring.
            lab_into, areas_into = regions(into)
            ring_regions = lab_into[ys, xs][ring]
            host = int(np.bincount(ring_regions[ring_regions > 0]).argmax())
            share = areas[k] / areas_into[host]
            if share > max_share:
                continue
            if out is None:
                out = label_map.copy()
            # Each pixel takes the label of the nearest surrounding pixel (left or right leg).
            ys2 = slice(max(ys.start - 8, 0), min(ys.stop + 8, H))
            xs2 = slice(max(xs.start - 8, 0), min(xs.stop + 8, W))
            src = lab_into[ys2, xs2] == host
            _, (iy, ix) = ndimage.distance_transform_edt(~src, return_indices=True)
            here = lab[ys2, xs2] == k
            out[ys2, xs2][here] = label_map[ys2, xs2][iy[here], ix[here]]
            cy, cx = np.argwhere(here).mean(0)
            islands.append(Island(targets[g], targets[into], int(areas[k]), round(float(share), 4),
                                  round(float(enclosure), 4),
                                  (int(cx) + xs2.start, int(cy) + ys2.start)))
    return (label_map if out is None else out), islands
