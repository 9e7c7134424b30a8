"""Tests of the input side: label maps and schemes, FrankMocap and native body estimates,
item discovery, the body_input and cloth_segmentation stages, optional item inputs.

Every file is written by the tests themselves, small (tens of pixels).
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_close
from PIL import Image

from pipeline import Graph, Item, Runner, RunOptions, Stage, StageStatus, read_artifact
from pipeline.cache import ABSENT_INPUT, Manifest
from smplicit.core.clusters import GARMENT_CLASSES
from smplicit.formats.body_estimates import BodyEstimateError, BodyEstimates
from smplicit.formats.frankmocap import (
    FrankMocapError,
    parse_frankmocap,
    read_frankmocap,
    weak_perspective_to_image,
)
from smplicit.formats.label_maps import (
    GarmentMasks,
    LabelMapError,
    LabelScheme,
    garment_masks,
    load_palette,
    load_scheme,
    read_label_map,
    remove_small_regions,
)
from smplicit.formats.safe_pickle import UnsafePickleError
from smplicit.geometry.camera import Camera, project_points
from stages import body_input, cloth_segmentation
from stages.discover import ITEM_INPUTS, OPTIONAL_ITEM_INPUTS, DiscoveryError, discover

W, H = 16, 12  # image size of the tests, pixels


# -- builders --------------------------------------------------------------------------------


def png_bytes(image: Image.Image) -> bytes:
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return buf.getvalue()


def palette_png(labels: np.ndarray, palette: dict[int, tuple[int, int, int]]) -> bytes:
    image = Image.fromarray(labels.astype(np.uint8), mode="P")
    flat = [0] * 768
    for index, colour in palette.items():
        flat[3 * index: 3 * index + 3] = colour
    image.putpalette(flat)
    return png_bytes(image)


def rgb_png(labels: np.ndarray, palette: dict[int, tuple[int, int, int]]) -> bytes:
    lut = np.zeros((256, 3), np.uint8)
    for index, colour in palette.items():
        lut[index] = colour
    return png_bytes(Image.fromarray(lut[labels]))


def grey_png(labels: np.ndarray) -> bytes:
    return png_bytes(Image.fromarray(labels))


def cihp_person() -> np.ndarray:
    """(H, W) uint8 CIHP labels: hair, face, coat over upper-clothes, pants, shoes."""
    labels = np.zeros((H, W), np.uint8)
    labels[0:2, 5:11] = 2  # hair
    labels[2:4, 6:10] = 13  # face
    labels[4:8, 4:12] = 5  # upper-clothes
    labels[4:8, 4:6] = 7  # coat, open: left edge
    labels[8:11, 5:11] = 9  # pants
    labels[11, 5:11] = 18  # shoes
    return labels


def image_png(width: int = W, height: int = H) -> bytes:
    return png_bytes(Image.fromarray(np.full((height, width, 3), 90, np.uint8)))


def image_array(width: int = W, height: int = H) -> np.ndarray:
    return np.full((height, width, 3), 90, np.uint8)


def native_estimates(width: int = W, height: int = H, scores=(1.0,)) -> dict:
    camera = Camera.look_at((0, 0, 3), (0, 0, 0), width=width, height=height)
    people = [{"id": i + 1, "body_model": "anny", "shape": [0.5] * 6,
               "pose": [[0.0, 0.0, 0.0]] * 24, "transl": [0.0, 0.0, 0.0],
               "bbox": [1.0, 1.0, 8.0, 10.0], "score": s} for i, s in enumerate(scores)]
    return {"format": "smplicit-body-estimates/1", "image": "img.png",
            "image_size": [width, height], "camera": camera.to_dict(), "people": people}


def literal_weak_perspective(v, cam, top_left, ratio):
    """The formula of the brief, written out independently of the module."""
    s, tx, ty = cam
    return ((s * v + np.array([tx, ty, 0])) * 112 + np.array([112, 112, 0])) / ratio \
        + np.array([top_left[0], top_left[1], 0])


def frankmocap_entry(seed: int, vertices: str = "both") -> dict:
    rng = np.random.default_rng(seed)
    entry = {
        "pred_body_pose": rng.normal(0, 0.2, (1, 72)).astype(np.float32),
        "pred_rotmat": np.tile(np.eye(3, dtype=np.float32), (1, 24, 1, 1)),
        "pred_betas": rng.normal(0, 1, (1, 10)).astype(np.float32),
        "pred_camera": np.array([0.9, 0.05, 0.2], np.float32),
        "bbox_top_left": np.array([40.0, 12.0], np.float32),
        "bbox_scale_ratio": np.float64(0.6),
        "pred_joints_img": rng.uniform(0, 300, (49, 3)).astype(np.float32),
        "faces": rng.integers(0, 6890, (13776, 3)).astype(np.uint32),
    }
    smpl = rng.normal(0, 0.4, (6890, 3)).astype(np.float32)
    if vertices in ("both", "smpl"):
        entry["pred_vertices_smpl"] = smpl
    if vertices == "both":
        entry["pred_vertices_img"] = literal_weak_perspective(
            smpl.astype(np.float64), entry["pred_camera"], entry["bbox_top_left"],
            0.6).astype(np.float32)
    return entry


def frankmocap_file(path: Path, entries: list, bboxes=None) -> Path:
    data = {"demo_type": "body", "smpl_type": "smpl", "image_path": "./images/img.jpg",
            "body_bbox_list": bboxes if bboxes is not None
            else [np.array([30, 10, 100, 200]) for _ in entries],
            "pred_output_list": entries}
    with open(path, "wb") as f:
        pickle.dump(data, f, protocol=4)
    return path


# -- label maps ------------------------------------------------------------------------------


def test_palette_png_is_read_by_index_and_rgb_maps_need_the_palette(tmp_path):
    scheme = load_scheme("cihp")
    labels = cihp_person()
    path = tmp_path / "seg.png"
    path.write_bytes(palette_png(labels, scheme.palette))
    with Image.open(path) as image:
        assert image.mode == "P"
        assert not np.array_equal(np.array(image.convert("L")), labels)  # colours != indices
    np.testing.assert_array_equal(read_label_map(path), labels)

    rgb = tmp_path / "seg_rgb.png"
    rgb.write_bytes(rgb_png(labels, scheme.palette))
    with pytest.raises(LabelMapError, match=r"seg_rgb\.png.*needs a palette"):
        read_label_map(rgb)
    np.testing.assert_array_equal(read_label_map(rgb, scheme.palette), labels)

    odd = np.array(Image.open(rgb))
    odd[0, 0] = (1, 2, 3)
    (tmp_path / "odd.png").write_bytes(png_bytes(Image.fromarray(odd)))
    with pytest.raises(LabelMapError, match=r"odd\.png: colours not in the palette: "
                                            r"\(1, 2, 3\) x1"):
        read_label_map(tmp_path / "odd.png", scheme.palette)


def test_greyscale_8_and_16_bit_maps_and_values_outside_the_scheme(tmp_path):
    labels = cihp_person()
    np.testing.assert_array_equal(read_label_map(grey_png(labels)), labels)
    wide = labels.astype(np.uint16) * 1000
    read = read_label_map(grey_png(wide))
    assert read.dtype == np.int32 and read.max() == 18000
    np.testing.assert_array_equal(read, wide)

    bad = labels.copy()
    bad[0, 0], bad[0, 1] = 20, 255
    path = tmp_path / "bad.png"
    path.write_bytes(grey_png(bad))
    with pytest.raises(LabelMapError, match=r"bad\.png: values 20 x1, 255 x1 .* scheme 'cihp'"):
        garment_masks(read_label_map(path), load_scheme("cihp"), where=str(path))

    jpeg = io.BytesIO()
    Image.fromarray(labels).save(jpeg, format="JPEG")
    with pytest.raises(LabelMapError, match="lossless"):
        read_label_map(jpeg.getvalue(), where="seg.jpg")


def test_atr_map_through_the_atr_scheme():
    atr = load_scheme("atr")
    labels = np.zeros((H, W), np.uint8)
    labels[1:5, 2:8] = 4  # upper-clothes
    labels[5:9, 2:8] = 6  # pants in ATR (a dress in CIHP)
    labels[9:11, 2:8] = 9  # left shoe
    labels[1:5, 9:15] = 7  # dress
    labels[5:7, 9:15] = 8  # belt -> other
    masks = garment_masks(labels, atr, min_area=0)
    assert masks.scheme == "atr"
    np.testing.assert_array_equal(masks.mask("upper"), (labels == 4) | (labels == 7))
    np.testing.assert_array_equal(masks.mask("pants"), labels == 6)
    np.testing.assert_array_equal(masks.mask("skirt"), labels == 7)
    np.testing.assert_array_equal(masks.mask("shoes"), labels == 9)
    np.testing.assert_array_equal(masks.other, labels == 8)
    assert not masks.mask("coat").any()
    # The belt may lie over the pants: unknown for them, not evidence against them.
    assert masks.occluded[GARMENT_CLASSES.index("pants")][labels == 8].all()
    # Read through CIHP instead, ATR's pants would be a dress.
    assert garment_masks(labels, load_scheme("cihp"), min_area=0).mask("skirt")[labels == 6].all()


def test_dress_is_both_upper_and_skirt_and_occluders_make_pixels_unknown():
    labels = np.zeros((H, W), np.uint8)
    labels[2:6, 2:8] = 6  # dress
    labels[2:6, 8:10] = 7  # coat over it
    labels[6:9, 2:8] = 12  # skirt ...
    labels[9:11, 2:8] = 9  # ... over pants
    labels[0:2, 2:8] = 2  # hair
    masks = garment_masks(labels, load_scheme("cihp"), min_area=0)
    assert isinstance(masks, GarmentMasks) and masks.masks.shape == (6, H, W)
    assert masks.masks.dtype == bool
    dress = labels == 6
    assert masks.mask("upper")[dress].all() and masks.mask("skirt")[dress].all()
    assert set(masks.present) == {"upper", "coat", "skirt", "pants", "hair"}
    occluded = dict(zip(masks.classes, masks.occluded, strict=True))
    assert occluded["upper"][labels == 7].all()  # coat over the upper garment
    assert occluded["pants"][labels == 12].all()  # pants may go on under the skirt
    assert not occluded["skirt"][labels == 9].any()  # but never pants over a skirt
    assert not occluded["upper"][dress].any()  # own pixels are never unknown
    assert not occluded["upper"][labels == 0].any()
    assert masks.background[labels == 0].all() and not masks.skin.any()


def test_small_regions_are_dropped_per_class():
    labels = cihp_person()
    labels[10, 0] = labels[11, 0] = 5  # two stray upper-clothes pixels
    scheme = load_scheme("cihp")
    masks = garment_masks(labels, scheme, min_area=5)
    upper = GARMENT_CLASSES.index("upper")
    assert not masks.masks[upper][10:, 0].any() and masks.dropped[upper][10:, 0].all()
    assert masks.masks[upper].sum() == ((labels == 5) | (labels == 6)).sum() - 2
    assert masks.dropped.sum() == 2
    assert garment_masks(labels, scheme, min_area=0).masks[upper][10:, 0].all()
    kept, dropped = remove_small_regions(np.eye(4, dtype=bool), 4)  # diagonal: 8-connected
    assert kept.sum() == 4 and not dropped.any()
    npz = GarmentMasks.from_npz(read_back(masks.to_npz()))
    np.testing.assert_array_equal(npz.masks, masks.masks)
    assert npz.classes == GARMENT_CLASSES and npz.min_area == 5


def test_a_strand_of_hair_beside_the_face_is_kept_a_speck_far_from_the_hair_is_not():
    """Hair hanging beside the face is cut off the cap by the face, in strands smaller than
    the noise floor: near the cap they are kept (the view's sign of the hair's length); a
    hair speck far from it, and a speck of another class near its own garment, are dropped."""
    labels = np.zeros((80, 60), np.uint8)
    labels[10:20, 20:40] = 2  # the cap: 200 pixels of hair
    labels[20:34, 22:38] = 13  # the face below it
    labels[22:34, 19:21] = labels[22:34, 39:41] = 2  # two strands of 24 pixels beside it
    labels[34:70, 15:45] = 5  # upper clothes
    labels[60:63, 25:28] = 2  # a hair speck of 9 pixels on the shirt
    labels[5:8, 46:50] = 5  # a speck of upper clothes, 12 pixels off the shirt's corner
    scheme = load_scheme("cihp")
    hair, upper = GARMENT_CLASSES.index("hair"), GARMENT_CLASSES.index("upper")
    masks = garment_masks(labels, scheme, min_area=50)
    assert masks.masks[hair][22:34, 19:21].all() and masks.masks[hair][22:34, 39:41].all()
    assert masks.masks[hair].sum() == 200 + 48
    assert masks.dropped[hair][60:63, 25:28].all() and masks.dropped[hair].sum() == 9
    assert masks.dropped[upper][5:8, 46:50].all()
    strict = garment_masks(labels, scheme, min_area=50, fragment_reach=0.0)
    assert strict.masks[hair].sum() == 200 and strict.dropped[hair].sum() == 48 + 9
    # Reach counts in the cap's own size: the strands lie 3.2 px from it, and its box's
    # diagonal is 22 px; a fifth of that reaches them, a twentieth does not.
    kept, dropped = remove_small_regions(labels == 2, 50, reach=0.2)
    assert kept.sum() == 248 and dropped.sum() == 9
    kept, dropped = remove_small_regions(labels == 2, 50, reach=0.05)
    assert kept.sum() == 200 and dropped.sum() == 57


def test_skin_labels_say_which_body_part_they_show():
    """CIHP's face, arm, leg and torso-skin labels give per-part skin masks (both sides in
    one); a scheme without body_part gives empty ones; body_part is for skin labels only."""
    from smplicit.formats.label_maps import SKIN_PARTS

    labels = np.zeros((H, W), np.uint8)
    labels[0:2, 2:6] = 13  # face
    labels[2:6, 0:2] = 14  # left arm
    labels[2:6, 8:10] = 15  # right arm
    labels[6:9, 2:4] = 16  # left leg
    labels[2:6, 2:8] = 5  # upper clothes
    masks = garment_masks(labels, load_scheme("cihp"), min_area=0)
    assert masks.skin_parts.shape == (len(SKIN_PARTS), H, W)
    np.testing.assert_array_equal(masks.skin_part("head"), labels == 13)
    np.testing.assert_array_equal(masks.skin_part("arms"), np.isin(labels, (14, 15)))
    np.testing.assert_array_equal(masks.skin_part("legs"), labels == 16)
    assert not masks.skin_part("torso").any()
    back = GarmentMasks.from_npz(read_back(masks.to_npz()))
    np.testing.assert_array_equal(back.skin_parts, masks.skin_parts)
    atr = garment_masks(np.where(labels == 13, 11, 0).astype(np.uint8), load_scheme("atr"), 0)
    np.testing.assert_array_equal(atr.skin_part("head"), labels == 13)
    custom = load_scheme(Path(__file__).parents[1] / "configs/labels/example_custom.yaml")
    assert not garment_masks(np.ones((H, W), np.uint8), custom, 0).skin_parts.any()
    scheme = {"format": "smplicit-label-scheme/1", "name": "mine",
              "labels": {0: {"name": "bg", "maps_to": "background"},
                         1: {"name": "hand", "maps_to": "skin", "body_part": "arms"},
                         2: {"name": "top", "maps_to": "upper"}}}
    assert LabelScheme.from_dict(scheme).body_parts == {1: "arms"}
    bad = copy.deepcopy(scheme)
    bad["labels"][1]["body_part"] = "tail"
    with pytest.raises(LabelMapError, match=r"labels\[1\]\.body_part: expected one of"):
        LabelScheme.from_dict(bad, "mine.yaml")
    bad = copy.deepcopy(scheme)
    bad["labels"][2]["body_part"] = "torso"
    with pytest.raises(LabelMapError, match="only skin labels show a body part"):
        LabelScheme.from_dict(bad)


def read_back(arrays: dict) -> dict:
    from pipeline.artifacts import get_kind

    codec = get_kind("npz")
    return codec.decode(codec.encode(arrays))


def test_schemes_aliases_custom_and_malformed(tmp_path):
    assert load_scheme("lip").name == "cihp" and load_scheme("RP-R-CNN").name == "cihp"
    custom = load_scheme(Path(__file__).parents[1] / "configs/labels/example_custom.yaml")
    assert custom.maps_to[4] == ("pants",) and len(custom.labels) == 7
    with pytest.raises(LabelMapError, match="unknown label scheme 'nope'.*atr"):
        load_scheme("nope")
    good = {"format": "smplicit-label-scheme/1", "name": "mine",
            "labels": {0: {"name": "bg", "maps_to": "background"},
                       1: {"name": "top", "maps_to": "upper"}}}
    assert LabelScheme.from_dict(good).indices("upper").tolist() == [1]
    broken = copy.deepcopy(good)
    broken["labels"][1]["maps_to"] = "jumper"
    with pytest.raises(LabelMapError, match=r"labels\[1\]\.maps_to: unknown \['jumper'\]"):
        LabelScheme.from_dict(broken, "mine.yaml")
    broken["labels"][1]["maps_to"] = ["skin", "upper"]
    with pytest.raises(LabelMapError, match="mixes a group"):
        LabelScheme.from_dict(broken)
    broken = copy.deepcopy(good)
    broken["occluders"] = {"upper": ["scarf"]}
    with pytest.raises(LabelMapError, match=r"occluders\.upper: unknown name\(s\) \['scarf'\]"):
        LabelScheme.from_dict(broken)
    broken = copy.deepcopy(good)
    broken["labels"][0]["color"] = [0, 0, 0]
    with pytest.raises(LabelMapError, match=r"labels \[1\] have no 'color'"):
        LabelScheme.from_dict(broken)
    (tmp_path / "pal.yaml").write_text("palette:\n  0: [0, 0, 0]\n  1: [255, 0, 0]\n")
    assert load_palette(tmp_path / "pal.yaml") == {0: (0, 0, 0), 1: (255, 0, 0)}


# -- cloth_segmentation stage ----------------------------------------------------------------


def test_maps_come_at_any_resolution_of_the_image_and_large_images_are_fitted_smaller():
    labels = cihp_person()  # (H, W) = (12, 16)
    twice = np.repeat(np.repeat(labels, 2, 0), 2, 1)
    cfg = cloth_segmentation.ClothSegmentationConfig()
    # A parse written at half the image's resolution is resampled to the image's frame.
    out = cloth_segmentation.run({"cloth_segmentation": grey_png(labels),
                                  "image": image_array(2 * W, 2 * H),
                                  "instance_segmentation": grey_png((labels > 0).astype(
                                      np.uint8))}, cfg)
    np.testing.assert_array_equal(GarmentMasks.from_npz(out["garment_masks"]).label_map, twice)
    assert out["instances"]["instance_map"].shape == (2 * H, 2 * W)
    # An image larger than max_side is fitted in a frame of max_side pixels.
    small = dataclasses.replace(cfg, max_side=W)
    out = cloth_segmentation.run({"cloth_segmentation": grey_png(twice),
                                  "image": image_array(2 * W, 2 * H),
                                  "instance_segmentation": None}, small)
    masks = GarmentMasks.from_npz(out["garment_masks"])
    assert masks.frame == (W, H)
    np.testing.assert_array_equal(masks.label_map, labels)
    # The camera follows the frame: a point lands on the same place of the picture.
    camera = Camera.look_at((0.3, 0.2, 3), (0, 0, 0), width=2 * W, height=2 * H)
    point = torch.tensor([[[0.1, -0.2, 0.4]]])
    uv_big, _ = project_points(point, camera)
    uv_small, _ = project_points(point, camera.resized(W, H))
    assert_close(uv_small, uv_big / 2, atol=1e-5)
    with pytest.raises(ValueError, match="another aspect ratio"):
        camera.resized(W, W)




def test_cloth_segmentation_stage_sizes_instances_and_palette():
    cfg = cloth_segmentation.ClothSegmentationConfig()
    labels = cihp_person()
    instances = np.zeros((H, W), np.uint8)
    instances[:, 3:13] = 1
    out = cloth_segmentation.run({"cloth_segmentation": palette_png(labels, {0: (0, 0, 0)}),
                                  "image": image_array(),
                                  "instance_segmentation": grey_png(instances)}, cfg)
    masks = GarmentMasks.from_npz(out["garment_masks"])
    np.testing.assert_array_equal(masks.label_map, labels)
    assert bool(out["instances"]["present"]) and out["instances"]["ids"].tolist() == [1]
    assert out["instances"]["areas"].tolist() == [H * 10]
    assert out["labels_preview"].shape == (H, W, 3)

    absent = cloth_segmentation.run({"cloth_segmentation": rgb_png(labels, load_scheme(
        "cihp").palette), "image": image_array(), "instance_segmentation": None}, cfg)
    assert not bool(absent["instances"]["present"])
    assert absent["instances"]["instance_map"].shape == (0, 0)
    np.testing.assert_array_equal(absent["garment_masks"]["masks"], out["garment_masks"]["masks"])

    with pytest.raises(LabelMapError, match=r"cloth_segmentation is 16x12 pixels but the image "
                                            r"is 20x12"):
        cloth_segmentation.run({"cloth_segmentation": grey_png(labels),
                                "image": image_array(width=20), "instance_segmentation": None},
                               cfg)
    with pytest.raises(LabelMapError, match="instance_segmentation is 16x10 pixels"):
        cloth_segmentation.run({"cloth_segmentation": grey_png(labels), "image": image_array(),
                                "instance_segmentation": grey_png(instances[:10])}, cfg)


# -- FrankMocap ------------------------------------------------------------------------------


def test_frankmocap_with_and_without_vertices_and_a_none_entry(tmp_path):
    recovered_entry = frankmocap_entry(0, "smpl")  # the same vertices, another pose: not a repeat
    recovered_entry["pred_body_pose"] = recovered_entry["pred_body_pose"] + np.float32(0.01)
    entries = [frankmocap_entry(0, "both"), None, recovered_entry, frankmocap_entry(2, "none")]
    path = frankmocap_file(tmp_path / "img_prediction_result.pkl", entries)
    prediction = read_frankmocap(path)
    assert prediction.smpl_type == "smpl" and prediction.image_path == "./images/img.jpg"
    assert [d.index for d in prediction.detections] == [0, 2, 3]
    assert [u.index for u in prediction.unusable] == [1]
    assert "no prediction" in prediction.unusable[0].reason
    given, recovered, bare = prediction.detections
    assert given.vertices_img_source == "file" and recovered.vertices_img_source == \
        "weak_perspective"
    assert bare.vertices_img is None and bare.vertices_smpl is None
    assert given.pose.shape == (24, 3) and given.betas.shape == (10,)
    assert given.rotmat.shape == (24, 3, 3) and given.bbox.tolist() == [30, 10, 100, 200]
    np.testing.assert_allclose(given.pose.reshape(-1), entries[0]["pred_body_pose"][0])
    np.testing.assert_allclose(recovered.vertices_img, given.vertices_img, rtol=0, atol=1e-3)
    direct = weak_perspective_to_image(given.vertices_smpl, given.camera, given.bbox_top_left,
                                       given.bbox_scale_ratio)
    np.testing.assert_allclose(direct, literal_weak_perspective(
        given.vertices_smpl.astype(np.float64), given.camera, given.bbox_top_left, 0.6),
        rtol=0, atol=1e-9)


def test_frankmocap_repeated_detections_are_merged_as_the_body_demo_writes_them(tmp_path):
    """FrankMocap's body demo can list N detections twice, the second time without vertex
    arrays, beside N boxes: one detection each (with vertices), the boxes paired with them."""
    a, b = frankmocap_entry(0, "both"), frankmocap_entry(1, "both")
    repeat = lambda e: {k: v for k, v in e.items() if not k.startswith("pred_vertices")}
    boxes = [np.array([30, 10, 100, 200]), np.array([200, 15, 90, 210])]
    path = frankmocap_file(tmp_path / "img_prediction_result.pkl",
                           [a, b, repeat(a), repeat(b)], bboxes=boxes)
    prediction = read_frankmocap(path)
    assert [d.index for d in prediction.detections] == [0, 1]
    assert all(d.vertices_img_source == "file" for d in prediction.detections)
    assert [d.bbox.tolist() for d in prediction.detections] == [b.tolist() for b in boxes]
    assert [(m.index, m.reason.split(" (")[0]) for m in prediction.merged] == [
        (2, "repeats detection 0"), (3, "repeats detection 1")]
    assert not prediction.unusable and not prediction.notes
    # The repeat first, the full entry second: the one with vertices is kept.
    prediction = read_frankmocap(frankmocap_file(tmp_path / "b.pkl", [repeat(a), a],
                                                 bboxes=boxes[:1]))
    assert [d.index for d in prediction.detections] == [1]
    assert prediction.detections[0].vertices_img is not None
    # The same pose and crop with other vertices is another detection, not a repeat.
    other = dict(a, pred_vertices_img=a["pred_vertices_img"] + np.float32(1))
    prediction = read_frankmocap(frankmocap_file(tmp_path / "d.pkl", [a, other]))
    assert [d.index for d in prediction.detections] == [0, 1] and not prediction.merged
    # Boxes that pair with nothing are left out, and said so.
    prediction = read_frankmocap(frankmocap_file(tmp_path / "c.pkl", [a, b], bboxes=boxes * 2))
    assert [d.bbox for d in prediction.detections] == [None, None]
    assert "4 boxes for 2 entries" in prediction.notes[0]


def test_frankmocap_wrong_shape_malicious_pickle_and_zero_people(tmp_path):
    entry = frankmocap_entry(0)
    entry["pred_betas"] = np.zeros((1, 11), np.float32)
    path = frankmocap_file(tmp_path / "bad_prediction_result.pkl", [frankmocap_entry(1), entry])
    with pytest.raises(FrankMocapError, match=r"bad_prediction_result\.pkl: detection 1: "
                                              r"'pred_betas' has shape \(1, 11\), expected "
                                              r"\(1, 10\)"):
        read_frankmocap(path)
    nan = frankmocap_entry(0)
    nan["pred_camera"][0] = np.nan
    with pytest.raises(FrankMocapError, match="detection 0: 'pred_camera' contains NaN"):
        read_frankmocap(frankmocap_file(tmp_path / "nan.pkl", [nan]))

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (exec, (f"open({str(marker)!r}, 'w').close()",))

    evil = tmp_path / "evil_prediction_result.pkl"
    evil.write_bytes(pickle.dumps({"pred_output_list": [Evil()]}))
    with pytest.raises(UnsafePickleError, match=r"evil_prediction_result\.pkl.*builtins\.exec"):
        read_frankmocap(evil)
    assert not marker.exists()
    with pytest.raises(UnsafePickleError):
        body_input.run({"body_estimates": evil.read_bytes(), "image": image_array()},
                       body_input.BodyInputConfig())

    empty = frankmocap_file(tmp_path / "empty_prediction_result.pkl", [], bboxes=[])
    assert read_frankmocap(empty).detections == ()
    out = body_input.run({"body_estimates": empty.read_bytes(), "image": image_array()},
                         body_input.BodyInputConfig())
    assert out["body_predictions"]["people"] == [] and out["body_predictions"]["registration_required"]
    assert out["image_vertices"]["vertices"].shape == (0, 0, 3)
    with pytest.raises(FrankMocapError, match="not a readable pickle"):
        parse_frankmocap(b"\x80\x04garbage", "junk.pkl")


def test_body_input_stage_with_frankmocap_detections(tmp_path):
    path = frankmocap_file(tmp_path / "p.pkl", [frankmocap_entry(0, "smpl"), None,
                                                frankmocap_entry(1, "none")])
    out = body_input.run({"body_estimates": path.read_bytes(), "image": image_array()},
                         body_input.BodyInputConfig())
    bodies = json.loads(json.dumps(out["body_predictions"], default=lambda a: np.asarray(a).tolist()))
    assert bodies["source"] == "frankmocap" and bodies["camera"] is None
    assert [p["id"] for p in bodies["people"]] == [1, 3]
    assert bodies["unusable_detections"][0]["detection_index"] == 1
    assert np.asarray(bodies["people"][0]["pose"]).shape == (24, 3)
    assert bodies["people"][0]["weak_perspective"]["crop_size"] == 224
    assert out["image_vertices"]["ids"].tolist() == [1]
    assert out["image_vertices"]["vertices"].shape == (1, 6890, 3)


# -- native body estimates -------------------------------------------------------------------


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["people"][0].pop("pose"), r"people\[0\]: missing field\(s\) \['pose'\]"),
    (lambda d: d.pop("camera"), "missing field 'camera'"),
    (lambda d: d["people"][0].update(pose=[[0.0] * 3] * 23),
     r"people\[0\]\.pose: expected a list of 24, got 23"),
    (lambda d: d["people"][0]["transl"].__setitem__(1, float("nan")),
     r"people\[0\]\.transl\[1\]: expected a finite number, got nan"),
    (lambda d: d["people"][0].update(body_model="smplx"),
     r"body_model: expected one of \['anny', 'smpl'\], got 'smplx'"),
    (lambda d: d["camera"].update(width=20), "camera: size 20x12 differs from image_size 16x12"),
])
def test_native_schema_rejects_malformed_files(tmp_path, edit, message):
    data = native_estimates()
    BodyEstimates.from_dict(copy.deepcopy(data))  # the unedited file is valid
    edit(data)
    path = tmp_path / "img.json"
    path.write_text(json.dumps(data))  # NaN is written as NaN, which json.loads accepts
    with pytest.raises(BodyEstimateError, match=message):
        BodyEstimates.load(path)
    with pytest.raises(BodyEstimateError, match=message):
        body_input.run({"body_estimates": path.read_bytes(), "image": image_array()},
                       body_input.BodyInputConfig())


def test_body_input_native_checks_image_size_and_drops_low_scores():
    data = json.dumps(native_estimates(scores=(0.9, 0.1))).encode()
    with pytest.raises(BodyEstimateError, match=r"body_estimates of 'img\.png': image_size and "
                                                r"camera are 16x12 but the image is 32x24"):
        body_input.run({"body_estimates": data, "image": image_array(32, 24)},
                       body_input.BodyInputConfig())
    out = body_input.run({"body_estimates": data, "image": image_array()},
                         body_input.BodyInputConfig(min_score=0.5))
    bodies = out["body_predictions"]
    assert [p["id"] for p in bodies["people"]] == [1] and not bodies["registration_required"]
    assert bodies["dropped"][0]["id"] == 2 and "0.1 < min_score 0.5" in \
        bodies["dropped"][0]["reason"]
    assert Camera.from_dict(bodies["camera"]).width == W
    with pytest.raises(BodyEstimateError, match="not valid JSON"):
        body_input.run({"body_estimates": b"{oops", "image": image_array()},
                       body_input.BodyInputConfig())


# -- discovery -------------------------------------------------------------------------------


def make_native_layout(root: Path, stems_exts: dict[str, str], body=(), seg=(), inst=()):
    for folder in ("images", "body_estimates", "cloth_segmentation", "instance_segmentation"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    for stem, ext in stems_exts.items():
        (root / "images" / f"{stem}{ext}").write_bytes(image_png())
    for stem in body:
        data = native_estimates()
        data["image"] = f"{stem}{stems_exts[stem]}"
        (root / "body_estimates" / f"{stem}.json").write_text(json.dumps(data))
    for stem in seg:
        (root / "cloth_segmentation" / f"{stem}.png").write_bytes(grey_png(cihp_person()))
    for stem in inst:
        (root / "instance_segmentation" / f"{stem}.png").write_bytes(
            grey_png(np.ones((H, W), np.uint8)))


def test_discover_native_layout_mixed_extensions_and_missing_files(tmp_path):
    make_native_layout(tmp_path, {"a": ".jpg", "b": ".png", "c": ".jpeg", "d": ".png"},
                       body=("a", "b", "c"), seg=("a", "b", "d"), inst=("a",))
    (tmp_path / "images" / "notes.txt").write_text("not an image")
    result = discover(tmp_path / "images")
    assert [item.name for item in result.items] == ["a", "b"]
    a, b = result.items
    assert a.inputs["image"].name == "a.jpg" and a.inputs["body_estimates"].name == "a.json"
    assert a.inputs["instance_segmentation"].name == "a.png"
    assert "instance_segmentation" not in b.inputs
    skipped = dict(result.skipped)
    assert set(skipped) == {"c.jpeg", "d.png"}
    assert "no cloth segmentation: expected cloth_segmentation/c.png" in skipped["c.jpeg"]
    assert skipped["d.png"].startswith(
        "no body estimate: expected body_estimates/d.json (native) or "
        "smpl_prediction/d_prediction_result.pkl (FrankMocap); run your body estimator or "
        "smplicit.synth.scenes")
    assert any(name == "b.png" and "no instance segmentation" in n for name, n in result.notes)
    assert [i.name for i in discover(tmp_path).items] == ["a", "b"]  # the dataset root works too
    assert [i.name for i in discover([tmp_path / "images" / "b.png"]).items] == ["b"]


def test_discover_smplicit_layout_overrides_and_errors(tmp_path):
    root = tmp_path / "smplicit"
    for folder in ("images", "smpl_prediction", "cloth_segmentation"):
        (root / folder).mkdir(parents=True)
    for stem, ext in {"p1": ".jpg", "p2": ".PNG", "p3": ".jpg"}.items():
        (root / "images" / f"{stem}{ext}").write_bytes(image_png())
    frankmocap_file(root / "smpl_prediction" / "p1_prediction_result.pkl", [frankmocap_entry(0)])
    frankmocap_file(root / "smpl_prediction" / "p2_prediction_result.pkl", [])
    for stem in ("p1", "p2", "p3"):
        (root / "cloth_segmentation" / f"{stem}.png").write_bytes(grey_png(cihp_person()))
    result = discover(root / "images")
    assert [i.name for i in result.items] == ["p1", "p2"]
    assert result.items[0].inputs["body_estimates"].name == "p1_prediction_result.pkl"
    assert dict(result.skipped)["p3.jpg"].startswith("no body estimate")
    assert result.notes == []  # no instance folder: nothing to remark per image

    elsewhere = tmp_path / "bodies"
    elsewhere.mkdir()
    (elsewhere / "p3.json").write_text(json.dumps(native_estimates()))
    seg = tmp_path / "seg"
    seg.mkdir()
    (seg / "p3.png").write_bytes(grey_png(cihp_person()))
    only = discover(root / "images", body_estimates=elsewhere, cloth_segmentation=seg)
    assert [i.name for i in only.items] == ["p3"]
    assert only.items[0].inputs["cloth_segmentation"] == seg / "p3.png"

    with pytest.raises(DiscoveryError, match=r"(?s)no usable image.*p1\.jpg: no body estimate: "
                                             r"expected .*nowhere/p1\.json.*p2\.PNG"):
        discover(root / "images", body_estimates=tmp_path / "nowhere",
                 cloth_segmentation=seg)
    (root / "images" / "p1.png").write_bytes(image_png())
    skipped = dict(discover(root / "images").skipped)
    assert "several images share the name 'p1'" in skipped["p1.png"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(DiscoveryError, match="no images"):
        discover(tmp_path / "empty")


# -- optional item inputs and the two stages in the runner -----------------------------------


@dataclass(frozen=True)
class EchoConfig:
    suffix: str = "!"


def echo(inputs, cfg: EchoConfig):
    extra = inputs["extra"]
    return {"echo": {"note": inputs["note"] + cfg.suffix,
                     "extra": None if extra is None else extra.strip()}}


def test_optional_item_input_is_none_when_absent_and_hashed_as_absent(tmp_path):
    stage = Stage("echo", "1", ("note", "extra"), {"echo": "json"}, EchoConfig, echo)
    with pytest.raises(ValueError, match=r"optional item inputs \['nope'\] are not item inputs"):
        Graph([stage], {"note": "text", "extra": "text"}, optional_item_inputs=("nope",))
    required = Runner(Graph([stage], {"note": "text", "extra": "text"}), tmp_path / "o1",
                      [Item("a", {"note": _write(tmp_path / "a.txt", "hi")})]).run()
    assert required.status("a", "echo") == StageStatus.FAILED  # undeclared: still required
    assert "has no input 'extra'" in required.results[0].message
    graph = Graph([stage], {"note": "text", "extra": "text"}, optional_item_inputs=("extra",))
    note = _write(tmp_path / "note.txt", "hi")
    out = tmp_path / "out"
    first = Runner(graph, out, [Item("a", {"note": note})]).run()
    assert first.status("a", "echo") == StageStatus.RAN
    assert read_artifact(out / "a/echo/echo.json", "json") == {"note": "hi!", "extra": None}
    key_absent = Manifest.load(out / "a/manifest.json", "a").get("echo").key
    assert Runner(graph, out, [Item("a", {"note": note})]).run().status("a", "echo") == \
        StageStatus.CACHED
    extra = _write(tmp_path / "extra.txt", "there")
    again = Runner(graph, out, [Item("a", {"note": note, "extra": extra})]).run()
    assert again.status("a", "echo") == StageStatus.RAN
    assert read_artifact(out / "a/echo/echo.json", "json")["extra"] == "there"
    assert Manifest.load(out / "a/manifest.json", "a").get("echo").key != key_absent
    assert ABSENT_INPUT == "absent"


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_input_stages_run_over_discovered_items(tmp_path):
    make_native_layout(tmp_path, {"a": ".png", "b": ".jpg"}, body=("a", "b"), seg=("a", "b"),
                       inst=("a",))
    graph = Graph([body_input.STAGE, cloth_segmentation.STAGE], ITEM_INPUTS,
                  OPTIONAL_ITEM_INPUTS)
    items = discover(tmp_path / "images").items
    summary = Runner(graph, tmp_path / "out", items, options=RunOptions(debug=True)).run()
    assert summary.ok, summary.table()
    masks = read_artifact(tmp_path / "out/a/cloth_segmentation/garment_masks.npz", "npz")
    assert masks["masks"].shape == (6, H, W) and str(masks["scheme"]) == "cihp"
    assert bool(read_artifact(tmp_path / "out/a/cloth_segmentation/instances.npz",
                              "npz")["present"])
    assert not bool(read_artifact(tmp_path / "out/b/cloth_segmentation/instances.npz",
                                  "npz")["present"])
    assert (tmp_path / "out/b/cloth_segmentation/debug/labels_preview.png").is_file()
    bodies = read_artifact(tmp_path / "out/b/body_input/body_predictions.json", "json")
    assert bodies["image"] == "b.jpg" and len(bodies["people"]) == 1


def test_editing_a_label_scheme_in_place_changes_the_cache_key(tmp_path):
    """The cloth_segmentation key holds the scheme's content, not only its path."""
    from pipeline.cache import stage_key
    from smplicit.formats.label_maps import SCHEME_DIR
    from stages.cloth_segmentation import STAGE, ClothSegmentationConfig

    path = tmp_path / "mine.yaml"
    text = (SCHEME_DIR / "cihp.yaml").read_text()
    path.write_text(text)
    cfg = ClothSegmentationConfig(scheme=str(path))
    hashes = {name: "h" for name in STAGE.inputs}
    before = stage_key(STAGE, cfg, hashes)
    assert stage_key(STAGE, cfg, hashes) == before
    assert "  hair:  [hat, sunglasses, scarf, glove]" in text
    path.write_text(text.replace("  hair:  [hat, sunglasses, scarf, glove]",
                                 "  hair:  [hat, sunglasses, scarf]"))
    assert stage_key(STAGE, cfg, hashes) != before


def test_garment_targets_leave_dropped_regions_unknown():
    """A region of a class too small to trust (cleaned away as noise) is neither positive nor
    negative for that class: a speck of a shirt is not evidence of no shirt."""
    from smplicit.fitting import FitConfig
    from smplicit.formats.label_maps import garment_masks, load_scheme
    from stages.fit_garments import garment_targets

    labels = np.zeros((40, 40), np.uint8)
    labels[5:35, 5:35] = 10  # the person's skin (CIHP torso skin)
    labels[10:30, 10:30] = 5  # an upper garment, 400 pixels
    labels[6:8, 30:33] = 5  # and a 6-pixel speck of it
    masks = garment_masks(labels, load_scheme("cihp"), min_area=20)
    owned = (labels > 0)[None]
    (target,) = garment_targets(masks, owned, 0, FitConfig())
    speck = np.zeros_like(target.positive)
    speck[6:8, 30:33] = True
    assert target.garment_class == "upper" and target.positive.sum() == 400
    assert not (target.positive | target.negative)[speck].any()
    skin = (labels == 10)
    assert target.negative[skin].all() and target.negative[labels == 0].all()
