"""The held-out benchmark: layer-group matching, missing garments in the means, alignment,
the parse corruption, held-out cameras, reserved seeds, the tables; the smoke suite (slow)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from smplicit.benchmark.suites import (
    DEVELOPMENT_SEED_END,
    RESERVED_SEED_START,
    SUITES,
    seed_block,
)
from smplicit.evaluation.metrics import ChamferResult
from smplicit.evaluation.scenes import (
    MISSING_PENALTY_MM,
    GarmentMatch,
    ItemEvaluation,
    ItemTruth,
    Similarity,
    TrueGarment,
    TruePerson,
    align_person,
    icp_similarity,
    match_person,
    summarise_garments,
    umeyama,
)


def _rotation(axis, degrees: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    axis = np.asarray(axis, float)
    return Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()


def _sphere(center, radius: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    return (np.asarray(mesh.vertices) + center).astype(np.float32), np.asarray(mesh.faces)


def _person(garments: list[tuple[str, tuple]]) -> TruePerson:
    body = _sphere((0.0, 1.0, 0.0), 0.3)
    return TruePerson(1, body[0], [TrueGarment(slot, slot, *_sphere(c)) for slot, c in garments])


# -- layer groups ------------------------------------------------------------------------------


def test_a_lone_jacket_fitted_as_coat_is_matched_in_its_group():
    person = _person([("upper", (0.0, 1.2, 0.0)), ("pants", (0.0, 0.5, 0.0))])
    fitted = {"body": _sphere((0.0, 1.0, 0.0), 0.3), "coat": _sphere((0.0, 1.205, 0.0)),
              "pants": _sphere((0.0, 0.5, 0.0))}
    matches, missing, extra = match_person(person, fitted, samples=2000)
    pairs = {(m.slot, m.layer) for m in matches}
    assert pairs == {("upper", "coat"), ("pants", "pants")}
    assert missing == [] and extra == []
    jacket = next(m for m in matches if m.slot == "upper")
    assert 1.5 < jacket.chamfer.bidirectional_mean < 5.0  # the 5 mm shift, |cos| averaged


def test_within_a_group_the_nearer_true_garment_takes_the_fit():
    # A shirt under a jacket: only the jacket was fitted; it is the coat's, the shirt missing.
    person = _person([("upper", (0.0, 1.2, 0.0)), ("coat", (0.3, 1.2, 0.0))])
    fitted = {"body": _sphere((0.0, 1.0, 0.0), 0.3), "upper": _sphere((0.3, 1.2, 0.0))}
    matches, missing, extra = match_person(person, fitted, samples=2000)
    assert [(m.slot, m.layer) for m in matches] == [("coat", "upper")]
    assert missing == ["upper"] and extra == []
    # A fitted garment of a group the person does not wear is extra.
    fitted["skirt"] = _sphere((0.0, 0.6, 0.0))
    assert match_person(person, fitted, samples=500)[2] == ["skirt"]


def test_a_missing_garment_enters_the_means_as_stated():
    person = _person([("upper", (0, 1.2, 0)), ("hair", (0, 1.7, 0))])
    truth = ItemTruth("img", None, np.zeros((1, 3), int), {1: person})
    ev = ItemEvaluation(truth, {}, None, transforms={1: Similarity.identity()},
                        matches=[GarmentMatch(1, "upper", "coat", ChamferResult(8.0, 12.0, 10.0))],
                        missing=[{"item": "img", "person": 1, "garment": "hair",
                                  "group": "hair"}])
    out = summarise_garments([ev])
    assert out["mean_chamfer_mm"] == pytest.approx(10.0)
    assert out["mean_chamfer_mm_with_missing"] == pytest.approx((10.0 + MISSING_PENALTY_MM) / 2)
    assert out["coverage"] == pytest.approx(0.5)
    assert out["coverage_per_group"] == {"upper+coat": 1.0, "hair": 0.0}
    assert out["mean_chamfer_mm_with_missing_per_group"]["hair"] == MISSING_PENALTY_MM
    assert out["num_true_garments"] == 2

    # In the view IoUs a missing garment scores 0 where it is seen; a sliver is not scored.
    from smplicit.benchmark.views import group_ious

    true_codes = np.full((20, 20), -1, np.int64)
    true_codes[2:10, 2:10] = 1 * 8 + 4  # person 1, hair: 64 pixels
    true_codes[12:14, 12:14] = 1 * 8 + 1  # person 1, upper+coat: 4 pixels (a sliver)
    true_codes[15:20, :] = 1 * 8  # person 1's body: never scored
    fit_codes = np.full((20, 20), -1, np.int64)
    fit_codes[12:14, 12:14] = 1 * 8 + 1
    rows = group_ious(true_codes, fit_codes, min_pixels=20)
    assert [(r.person, r.group, r.iou, r.true_pixels, r.fit_pixels) for r in rows] == [
        (1, "hair", 0.0, 64, 0)]


# -- alignment ---------------------------------------------------------------------------------


def test_similarity_alignment_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    source = rng.normal(0, 0.3, (500, 3)) * [1.0, 2.0, 0.5]
    rot = _rotation((0.3, 1.0, -0.2), 35.0)
    known = Similarity(1.7, rot, np.array([0.4, -1.0, 12.0]))
    target = known.apply(source).astype(np.float64)
    fit = umeyama(source, target)
    assert fit.scale == pytest.approx(1.7, rel=1e-5)
    np.testing.assert_allclose(fit.rotation, rot, atol=1e-5)
    np.testing.assert_allclose(fit.translation, known.translation, atol=1e-4)
    size = fit.size(source)
    assert size["rotation_deg"] == pytest.approx(35.0, abs=1e-3)

    # Per person: the fitted body onto the true one carries its garments along.
    fitted = {"body": (source.astype(np.float32), np.zeros((0, 3), int))}
    sim = align_person(fitted, target, target, "similarity")
    np.testing.assert_allclose(sim.apply(source), target, atol=1e-4)
    shift = align_person(fitted, source + [0.1, 0.0, 0.0], source, "translation")
    np.testing.assert_allclose(shift.translation, [0.1, 0.0, 0.0], atol=1e-9)
    assert align_person(fitted, target, target, "none").scale == 1.0
    with pytest.raises(ValueError, match="alignment must be one of"):
        align_person(fitted, target, target, "affine")


def test_camera_change_keeps_camera_coordinates():
    from smplicit.evaluation.scenes import camera_change
    from smplicit.geometry.camera import Camera

    true = Camera.look_at((0.3, 1.4, 4.0), (0.1, 0.85, 0.0), fov_y_deg=45, width=64, height=48)
    assumed = Camera(500.0, 500.0, 32, 24, 64, 48, np.eye(3), np.zeros(3))  # FrankMocap's
    points = np.random.default_rng(2).normal(0, 1, (50, 3)) + [0, 0, 30.0]
    moved = camera_change(assumed, true).apply(points).astype(np.float64)
    np.testing.assert_allclose(moved @ true.R_array.T + true.t_array,
                               points @ assumed.R_array.T + assumed.t_array, atol=1e-4)
    same = camera_change(true, true)
    assert same.scale == 1.0 and np.allclose(same.rotation, np.eye(3))
    assert np.allclose(same.translation, 0.0)


def test_correspondence_free_alignment_when_the_vertex_counts_differ():
    rng = np.random.default_rng(1)
    target = rng.normal(0, 0.3, (3000, 3)) * [1.0, 2.5, 0.4]
    source = Similarity(1.1, _rotation((0, 1, 0), 8.0), np.array([0.05, 0.0, -0.1])).apply(
        target[rng.permutation(3000)[:2000]])  # another sampling of the same surface
    back = icp_similarity(source, target)
    np.testing.assert_allclose(back.apply(source).mean(0), target.mean(0), atol=0.02)
    assert back.scale == pytest.approx(1 / 1.1, rel=0.03)


# -- corruption --------------------------------------------------------------------------------


def _label_map() -> tuple[np.ndarray, np.ndarray]:
    """Two standing people as CIHP rectangles: face, upper/coat, arms, pants/skirt, shoes."""
    labels = np.zeros((120, 160), np.uint8)
    inst = np.zeros_like(labels)
    for pid, x, top, bottom in ((1, 20, 5, 9), (2, 90, 7, 12)):
        labels[5:25, x + 15:x + 35] = 13
        labels[25:65, x + 5:x + 45] = top
        labels[25:60, x:x + 5] = 14
        labels[25:60, x + 45:x + 50] = 15
        labels[65:105, x + 8:x + 42] = bottom
        labels[105:115, x + 8:x + 42] = 18
        inst[5:115, x:x + 50] = np.where(labels[5:115, x:x + 50] > 0, pid, 0)
    return labels, inst


def test_corruption_is_deterministic_and_keeps_most_pixels():
    from scipy import ndimage

    from smplicit.synth.corrupt import CONFUSIONS, corrupt_labels

    labels, inst = _label_map()
    a = corrupt_labels(labels, 10_001, inst)
    b = corrupt_labels(labels, 10_001, inst)
    assert np.array_equal(a.labels, b.labels) and a.operations == b.operations
    changed = [corrupt_labels(labels, s, inst) for s in range(10_000, 10_008)]
    assert len({r.labels.tobytes() for r in changed}) == 8
    for r in changed:
        assert r.labels.dtype == np.uint8 and r.labels.shape == labels.shape
        assert 0.0 < r.changed_fraction < 0.35
        # Only labels of the map or their plausible confusions appear.
        allowed = set(np.unique(labels)) | {c for v in np.unique(labels)
                                            for c in CONFUSIONS.get(int(v), ())}
        assert set(np.unique(r.labels)) <= allowed
        # Far from the people, the background stays background.
        far = ~ndimage.binary_dilation(labels > 0, iterations=5)
        assert not r.labels[far].any()
    assert not np.array_equal(labels, corrupt_labels(labels, 3, inst).labels)


def test_corruption_merges_a_whole_garment_per_person():
    from smplicit.synth.corrupt import CorruptionConfig, corrupt_labels

    labels, inst = _label_map()
    cfg = CorruptionConfig(jitter_probability=0.0, blobs_mean=0.0, speckles_mean=0.0,
                           merge_probability=1.0)
    out = corrupt_labels(labels, 10_000, inst, cfg)
    merges = {(o["person"], o["label"], o["to"]) for o in out.operations}
    assert {(1, 9, 12), (2, 12, 9), (2, 7, 5), (1, 5, 7)} <= merges
    for garment in ((labels == 5) | (labels == 7), (labels == 9) | (labels == 12)):
        for pid in (1, 2):  # each garment relabelled whole, within the plausible pair
            assert len(np.unique(out.labels[garment & (inst == pid)])) == 1
    assert set(np.unique(out.labels[(labels == 9) | (labels == 12)])) <= {9, 12}
    with pytest.raises(ValueError, match="integer map"):
        corrupt_labels(labels.astype(float), 0)


# -- cameras and seeds -------------------------------------------------------------------------


def test_the_heldout_camera_is_the_image_camera_turned_90_degrees():
    from smplicit.benchmark.views import heldout_camera
    from smplicit.geometry.camera import Camera

    camera = Camera.look_at((0.3, 1.4, 4.0), (0.1, 0.85, 0.0), fov_y_deg=45, width=64,
                            height=48)
    centre = np.array([0.1, 0.9, -0.2])
    side = heldout_camera(camera, centre, 90.0)
    # The viewing direction turned by 90 degrees about the vertical, the height kept.
    forward, turned = camera.R_array[2], side.R_array[2]
    assert float(forward @ turned) == pytest.approx(forward[1] ** 2, abs=1e-9)
    flat = lambda v: v[[0, 2]] / np.linalg.norm(v[[0, 2]])
    assert math.degrees(math.acos(np.clip(flat(forward) @ flat(turned), -1, 1))) == \
        pytest.approx(90.0, abs=1e-6)
    assert side.center[1] == pytest.approx(camera.center[1])
    assert np.linalg.norm(side.center - centre) == pytest.approx(
        np.linalg.norm(camera.center - centre))
    assert (side.fx, side.width, side.height) == (camera.fx, camera.width, camera.height)
    three_quarter = heldout_camera(camera, centre, 45.0)
    assert math.degrees(math.acos(np.clip(flat(forward) @ flat(three_quarter.R_array[2]),
                                          -1, 1))) == pytest.approx(45.0, abs=1e-6)


def test_the_benchmark_uses_only_reserved_seeds():
    blocks = [seed_block(suite, c.name) for suite in SUITES.values() for c in suite.conditions]
    assert RESERVED_SEED_START >= 10_000 > DEVELOPMENT_SEED_END
    assert all(b.start >= RESERVED_SEED_START for b in blocks)
    seen = [s for b in blocks for s in b]
    assert len(seen) == len(set(seen))  # no two (suite, condition) share a seed
    for suite in SUITES.values():
        for c in suite.conditions:
            assert c.images <= len(seed_block(suite, c.name)) // 2  # room for failed seeds
    with pytest.raises(ValueError, match="unknown condition"):
        seed_block(SUITES["smoke"], "sunny")


def test_generate_condition_takes_the_next_reserved_seed_when_one_fails(tmp_path, anny_body,
                                                                        monkeypatch):
    from smplicit.benchmark.data import generate_condition
    from smplicit.benchmark.suites import ConditionSpec
    from smplicit.synth import scenes

    tried = []
    real = scenes.generate_scene

    def generate(name, seed, cfg, body):
        tried.append(seed)
        if len(tried) == 1:
            raise ValueError("this seed's garment cannot be built")
        return real(name, seed, cfg, body)

    monkeypatch.setattr(scenes, "generate_scene", generate)
    tiny = scenes.SceneConfig(width=64, height=48, max_people=1, max_garments=1, spp=1)
    suite = SUITES["smoke"]
    data = generate_condition(suite, ConditionSpec("corrupted", 1, tiny, corrupt=True),
                              tmp_path, anny_body)
    block = seed_block(suite, "corrupted")
    assert tried == [block[0], block[1]] and data.seeds == [block[1]]
    assert data.failed_seeds[0]["seed"] == block[0]
    assert "cannot be built" in data.failed_seeds[0]["error"]
    name = f"corrupted_{block[1]}"
    assert (tmp_path / "truth" / "gt" / name / "index.json").is_file()
    assert 0.0 <= data.corruption[name]["changed_fraction"] < 1.0
    assert json.loads((tmp_path / "seeds.json").read_text())["seeds"] == [block[1]]


def test_the_as_real_condition_writes_inputs_as_users_bring_them(tmp_path, anny_body,
                                                                 monkeypatch):
    """FrankMocap files with each detection twice, JPEG photos, a small one, spectators
    without labels, and instance maps as drawn, binary, merged and missing."""
    import pickle

    from PIL import Image

    from smplicit.benchmark import data as bench_data
    from smplicit.benchmark.suites import ConditionSpec
    from smplicit.synth.scenes import SceneConfig

    monkeypatch.setattr(bench_data, "seed_block", lambda suite, name: range(700, 800))
    cfg = SceneConfig(width=192, height=144, min_people=2, max_people=2, max_garments=1,
                      spp=1, coat_probability=0.0, spectators=1)
    spec = ConditionSpec("asreal", 4, cfg, layout="frankmocap", repeats=True, jpeg_quality=80,
                         instance_variants=True, small_every=3)
    data = bench_data.generate_condition(SUITES["smoke"], spec, tmp_path, anny_body)
    names = [f"asreal_{seed}" for seed in data.seeds]
    assert sorted(p.name for p in (data.input / "images").iterdir()) == sorted(
        f"{n}.jpg" for n in names)
    sizes = [Image.open(data.input / "images" / f"{n}.jpg").size for n in names]
    assert sizes == [(192, 144), (192, 144), (64, 48), (192, 144)]
    prediction = pickle.loads((data.input / "smpl_prediction" /
                               f"{names[0]}_prediction_result.pkl").read_bytes())
    n = len(prediction["body_bbox_list"])
    assert n == 3 and len(prediction["pred_output_list"]) == 2 * n  # 2 people, 1 spectator
    assert prediction["hand_bbox_list"] == [None] * n
    assert all("pred_vertices_img" not in e for e in prediction["pred_output_list"][n:])
    maps = data.input / "instance_segmentation"
    assert data.instance_maps[names[0]] == "as drawn"
    assert set(np.unique(np.asarray(Image.open(maps / f"{names[1]}.png")))) <= {0, 255}
    merged = np.asarray(Image.open(maps / f"{names[2]}.png"))
    assert data.instance_maps[names[2]].startswith("merged") and len(np.unique(merged)) == 2
    assert not (maps / f"{names[3]}.png").exists()
    truth = np.asarray(Image.open(data.truth / "instance_segmentation" / f"{names[1]}.png"))
    assert set(np.unique(truth)) == {0, 1, 2}  # the truth keeps the true map
    index = json.loads((data.truth / "gt" / names[0] / "index.json").read_text())
    assert [p["id"] for p in index["people"]] == [1, 2] and index["spectators"] == [3]


def test_the_native_twin_is_the_same_scenes_with_native_inputs(tmp_path, anny_body,
                                                                monkeypatch):
    """What the as-real time is measured against: the same scenes and (corrupted) parses, with
    native body estimates, the instance maps as drawn and PNG images."""
    from PIL import Image

    from smplicit.benchmark import data as bench_data
    from smplicit.benchmark.conditions import native_twin
    from smplicit.benchmark.suites import ConditionSpec
    from smplicit.synth.scenes import SceneConfig

    monkeypatch.setattr(bench_data, "seed_block", lambda suite, name: range(700, 800))
    cfg = SceneConfig(width=192, height=144, min_people=2, max_people=2, max_garments=1,
                      spp=1, coat_probability=0.0, spectators=1)
    spec = ConditionSpec("asreal", 2, cfg, layout="frankmocap", corrupt=True, repeats=True,
                         jpeg_quality=80, instance_variants=True, time_native=True)
    twin = native_twin(spec)
    assert not twin.time_native and twin.corrupt and twin.layout == "native"
    real = bench_data.generate_condition(SUITES["smoke"], spec, tmp_path / "real", anny_body)
    native = bench_data.generate_condition(SUITES["smoke"], twin, tmp_path / "native",
                                           anny_body)
    assert native.seeds == real.seeds
    names = [f"asreal_{seed}" for seed in real.seeds]
    assert sorted(p.name for p in (native.input / "images").iterdir()) == sorted(
        f"{n}.png" for n in names)
    for n in names:
        labels = [np.asarray(Image.open(d.input / "cloth_segmentation" / f"{n}.png"))
                  for d in (real, native)]
        assert np.array_equal(*labels)  # the same corrupted parse
        drawn = np.asarray(Image.open(native.input / "instance_segmentation" / f"{n}.png"))
        truth = np.asarray(Image.open(real.truth / "instance_segmentation" / f"{n}.png"))
        assert np.array_equal(drawn, truth)
        assert json.loads((native.input / "body_estimates" / f"{n}.json").read_text())[
            "format"].startswith("smplicit-body-estimates/")


# -- tables ------------------------------------------------------------------------------------


def _results(value: float) -> dict:
    return {"format": "smplicit-benchmark/1", "suite": "smoke", "reserved_seed_start": 10000,
            "overrides": [], "heldout_angles": [90.0], "missing_penalty_mm": 100.0,
            "machine": {"cpu": "test CPU", "cores": 2, "threads": 1, "torch": "x",
                        "precision": "float32"},
            "wall_seconds": 1.0, "bars": [], "partial": None,
            "conditions": {"exact": {"error": None, "seeds": [10000],
                                     "metrics": {"iou_heldout_90": value, "coverage": 1.0,
                                                 "iou_input_truth/hair": value},
                                     "missing": [{"item": "exact_10000", "person": 1,
                                                  "garment": "hair"}]}}}


def test_results_markdown_and_compare(tmp_path):
    from smplicit.benchmark.report import compare, load_results, markdown

    new, old = _results(0.8), _results(0.75)
    deltas = compare(new, old)
    assert deltas["exact"]["iou_heldout_90"] == pytest.approx(0.05)
    assert deltas["exact"]["coverage"] == 0.0
    text = markdown(new, deltas, "old.json")
    assert "| IoU, held-out 90° view | 0.800 |" in text
    assert "| hair | 0.800 |" in text
    assert "| exact | exact_10000 | 1 | hair |" in text
    assert "| IoU, held-out 90° view | +0.050 |" in text
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="not a benchmark results.json"):
        load_results(path)


@pytest.mark.slow
def test_smoke_suite_end_to_end(tmp_path):
    from smplicit.cli.benchmark import main

    code = main(["--suite", "smoke", "--out", str(tmp_path)])
    results = json.loads((tmp_path / "results.json").read_text())
    assert code == 0, [b for b in results["bars"] if not b["passed"]]
    assert set(results["conditions"]) == {"exact", "corrupted"}
    for entry in results["conditions"].values():
        assert all(s >= RESERVED_SEED_START for s in entry["seeds"])
        assert entry["metrics"]["iou_heldout_90"] is not None
    pictures = sorted((tmp_path / "exact" / "views").glob("*_views.png"))
    assert len(pictures) == len(results["conditions"]["exact"]["seeds"])
    assert (tmp_path / "results.md").read_text().startswith("# Benchmark, suite `smoke`")


def test_the_views_picture_puts_the_truth_beside_the_fit_in_group_colours():
    from smplicit.benchmark.pictures import code_picture, views_picture
    from smplicit.benchmark.views import OWNERS
    from smplicit.formats.layered import LAYER_COLORS

    true_codes = np.full((40, 30), -1, np.int64)
    true_codes[10:30, 5:15] = 1 * 8 + OWNERS.index("hair")  # person 1's hair
    true_codes[10:30, 15:25] = 2 * 8 + OWNERS.index("body")  # person 2's body beside it
    fit_codes = np.full((40, 30), -1, np.int64)  # the fit missed both
    picture = code_picture(true_codes)
    assert tuple(picture[20, 8]) == LAYER_COLORS["hair"]
    assert tuple(picture[20, 20]) == LAYER_COLORS["body"]
    assert tuple(picture[0, 0]) == (255, 255, 255)
    assert (picture[20, 15] < 40).all()  # the line where the person changes
    both = views_picture([("input", true_codes, fit_codes), ("held-out 90", true_codes,
                                                              fit_codes)], gap=4)
    assert both.shape == (40 + 4 + 40, 30 + 4 + 30, 3)
    assert tuple(both[20, 8]) == LAYER_COLORS["hair"]  # truth on the left
    assert tuple(both[20, 34 + 8]) == (255, 255, 255)  # the empty fit on the right
