"""Wrong-class blobs of a parse go back to the region around them; garments stay."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from smplicit.core.clusters import GARMENT_CLASSES
from smplicit.formats.label_islands import absorb_islands
from smplicit.formats.label_maps import load_scheme
from stages import cloth_segmentation

SCHEME = load_scheme("cihp")
HAIR, FACE, UPPER, COAT, PANTS, SKIRT, LEFT_LEG, RIGHT_LEG, LEFT_SHOE = 2, 13, 5, 7, 9, 12, 16, \
    17, 18


def person(x0: int = 20) -> np.ndarray:
    """(120, 80) CIHP labels of one person: hair over a face, an open coat over a T-shirt,
    a skirt, bare legs and shoes."""
    labels = np.zeros((120, 80), np.uint8)
    labels[4:20, x0 + 6:x0 + 26] = HAIR
    labels[10:24, x0 + 10:x0 + 22] = FACE
    labels[24:60, x0:x0 + 32] = COAT
    labels[24:60, x0 + 10:x0 + 22] = UPPER  # seen between the coat's open fronts
    labels[60:84, x0 + 2:x0 + 30] = SKIRT
    labels[84:110, x0 + 6:x0 + 14] = LEFT_LEG
    labels[84:110, x0 + 18:x0 + 26] = RIGHT_LEG
    labels[110:116, x0 + 4:x0 + 14] = LEFT_SHOE
    labels[110:116, x0 + 18:x0 + 28] = LEFT_SHOE + 1
    return labels


def test_a_blob_inside_a_region_takes_its_labels_and_garments_stay():
    labels = person()
    clean, islands = absorb_islands(labels, SCHEME)
    assert islands == [] and clean is labels  # hair, T-shirt, skirt and shoes are garments
    blobs = labels.copy()
    blobs[66:72, 30:38] = PANTS  # a patch of the skirt read as pants
    blobs[92:98, 28:32] = PANTS  # a patch of the left leg read as pants
    blobs[40:46, 32:38] = COAT  # a patch of the T-shirt read as a coat
    out, islands = absorb_islands(blobs, SCHEME)
    assert sorted((i.target, i.into, i.pixels) for i in islands) == [
        (("coat",), ("upper",), 36), (("pants",), ("skin",), 24), (("pants",), ("skirt",), 48)]
    np.testing.assert_array_equal(out, labels)  # each pixel takes the label around it
    assert all(i.share <= 0.25 and i.enclosure >= 0.9 for i in islands)
    assert out is not blobs and (blobs[66:72, 30:38] == PANTS).all()  # the input is kept
    # A T-shirt wholly inside an open coat (the coat closed above and below it) is worn
    # under it, not a blob: it stays, although it is small and enclosed.
    closed = labels.copy()
    closed[24:60, 20:52] = COAT
    closed[34:44, 33:39] = UPPER
    assert absorb_islands(closed, SCHEME) == (closed, [])


def test_the_rule_counts_the_ring_per_person_and_has_limits():
    # A child's skirt in front of an adult's coat: the coat is all around it, but the coat
    # is another person's, which only the instance map can tell.
    labels = np.zeros((120, 80), np.uint8)
    labels[10:100, 10:70] = COAT
    labels[50:62, 30:50] = SKIRT
    instances = np.where(labels > 0, 2, 0).astype(np.uint16)
    instances[50:62, 30:50] = 1
    assert len(absorb_islands(labels, SCHEME)[1]) == 1
    assert absorb_islands(labels, SCHEME, instances=instances)[1] == []
    assert absorb_islands(labels, SCHEME, max_share=0)[1] == []
    assert absorb_islands(labels, SCHEME, max_share=0.01)[1] == []  # 240 px of 5400
    assert absorb_islands(labels, SCHEME, min_pixels=241)[1] == []  # the noise rule's
    assert len(absorb_islands(labels, SCHEME, min_pixels=240)[1]) == 1
    big = labels.copy()
    big[30:90, 20:60] = SKIRT  # 2400 px of a 3000 px coat: a garment of its own
    assert absorb_islands(big, SCHEME)[1] == []
    edge = labels.copy()
    edge[50:62, 30:50] = COAT
    edge[50:62, 10:20] = SKIRT  # at the coat's edge: a third of its ring is background
    assert absorb_islands(edge, SCHEME)[1] == []
    assert len(absorb_islands(edge, SCHEME, max_background=0.4)[1]) == 1
    alone = np.zeros((40, 40), np.uint8)
    alone[10:20, 10:20] = SKIRT  # nothing around it but background
    assert absorb_islands(alone, SCHEME, max_background=1.0)[1] == []


def test_the_stage_fits_no_garment_from_a_blob():
    labels = person()
    labels[64:72, 30:38] = PANTS  # 64 px: above the noise floor (min_region_area)
    buf = io.BytesIO()
    Image.fromarray(labels).save(buf, format="PNG")
    image = np.zeros((120, 80, 3), np.uint8)
    pants = GARMENT_CLASSES.index("pants")
    on = cloth_segmentation.run({"cloth_segmentation": buf.getvalue(), "image": image},
                                cloth_segmentation.ClothSegmentationConfig())
    assert not on["garment_masks"]["masks"][pants].any()
    assert on["garment_masks"]["masks"][GARMENT_CLASSES.index("skirt")].sum() == (
        person() == SKIRT).sum()
    off = cloth_segmentation.run({"cloth_segmentation": buf.getvalue(), "image": image},
                                 cloth_segmentation.ClothSegmentationConfig(island_share=0))
    assert off["garment_masks"]["masks"][pants].sum() == 64
