"""render_check and its helpers: the ``bundle`` artifact kind, mesh export, the IoU check.

The check is tested on a synthetic two-person scene: boxes and spheres posed in front of a
camera; the input label map and instance map are ray cast from the same meshes, so the fit
matches the input exactly until a test moves or removes a layer.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline import ArtifactError, Graph, Item, Runner, RunOptions, Stage, StageStatus
from pipeline.artifacts import read_artifact, sha256_file, write_artifact
from smplicit.formats import fileio as artifacts_mod
from smplicit.geometry.camera import Camera
from smplicit.render import RenderMesh, render_index
from smplicit.render.shapes import box_mesh, sphere_mesh
from stages import cloth_segmentation, render_check
from stages.mesh_export import (
    LAYERS,
    export_bundle,
    layered_from_npz,
    layered_to_npz,
    obj_bytes,
    person_glb,
)
from stages.render_check import RenderCheckConfig

W, H = 160, 120
CIHP = {"body": 10, "upper": 5, "coat": 7, "pants": 9, "skirt": 12, "hair": 2, "shoes": 18}


# -- a synthetic scene ------------------------------------------------------------------------
def scene_layers() -> dict[int, dict[str, RenderMesh]]:
    """Two people 1 m apart: person 1 in upper + pants with hair, person 2 in coat + skirt
    with shoes. Bodies are a torso box, a legs box and a head sphere in one mesh."""
    people = {}
    for pid, x in ((1, -0.5), (2, 0.5)):
        parts = [box_mesh("torso", (x, 1.2, 0), (0.36, 0.6, 0.2)),
                 box_mesh("legs", (x, 0.45, 0), (0.3, 0.9, 0.18)),
                 sphere_mesh("head", (x, 1.65, 0), 0.12, rings=8, segments=16)]
        body = trimesh.util.concatenate([trimesh.Trimesh(p.vertices, p.faces, process=False)
                                         for p in parts])
        people[pid] = {"body": RenderMesh("body", body.vertices, body.faces)}
    people[1]["upper"] = box_mesh("upper", (-0.5, 1.2, 0), (0.42, 0.62, 0.26))
    people[1]["pants"] = box_mesh("pants", (-0.5, 0.5, 0), (0.36, 0.8, 0.24))
    people[1]["hair"] = sphere_mesh("hair", (-0.5, 1.7, -0.03), 0.125, rings=8, segments=16)
    people[2]["coat"] = box_mesh("coat", (0.5, 1.15, 0), (0.44, 0.75, 0.28))
    people[2]["skirt"] = box_mesh("skirt", (0.5, 0.7, 0), (0.4, 0.35, 0.3))
    people[2]["shoes"] = box_mesh("shoes", (0.5, 0.04, 0.03), (0.34, 0.08, 0.26))
    return people


def scene_camera() -> Camera:
    return Camera.look_at((0.0, 1.0, 3.2), (0.0, 0.9, 0.0), fov_y_deg=45.0, width=W, height=H)


def label_maps(people: dict[int, dict[str, RenderMesh]], camera: Camera):
    """CIHP label map and instance map, (H, W) uint8, ray cast from ``people``."""
    meshes = [(pid, layer, m) for pid, layers in people.items() for layer, m in layers.items()]
    index = render_index([m for _, _, m in meshes], camera).mesh_index
    labels = np.array([CIHP[layer] for _, layer, _ in meshes] + [0], np.uint8)
    ids = np.array([pid for pid, _, _ in meshes] + [0], np.uint8)
    return labels[index], ids[index]


def png_bytes(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def make_inputs(fit: dict[int, dict[str, RenderMesh]] | None = None, with_instances=True,
                truth: dict[int, dict[str, RenderMesh]] | None = None,
                min_region_area: int = 0, instance_of: dict[int, int] | None = None) -> dict:
    """render_check inputs (decoded, as the runner would pass them): the input segmentation
    is cast from ``truth`` (default: the scene), the fit is ``fit`` (default: the scene).
    ``instance_of``: person id -> the id its instance has in the instance map (default: the
    same). ``person_masks`` gives each person its instance, as the stage matches them, or
    without an instance map its own labelled pixels (a derived mask)."""
    camera = scene_camera()
    truth = scene_layers() if truth is None else truth
    fit = scene_layers() if fit is None else fit
    instance_of = instance_of or {pid: pid for pid in truth}
    labels, people = label_maps(truth, camera)
    lut = np.zeros(256, np.uint8)
    for pid, iid in instance_of.items():
        lut[pid] = iid
    instances = lut[people]
    image = np.full((H, W, 3), 90, np.uint8)
    seg = cloth_segmentation.run(
        {"cloth_segmentation": png_bytes(labels), "image": image,
         "instance_segmentation": png_bytes(instances) if with_instances else None},
        cloth_segmentation.ClothSegmentationConfig(min_region_area=min_region_area))
    layered = layered_to_npz({pid: {layer: (m.vertices, m.faces.astype(np.int32))
                                    for layer, m in layers.items()}
                              for pid, layers in fit.items()})
    ids = sorted(truth)
    person_masks = {
        "ids": np.array(ids, np.int32),
        "owned": np.stack([(instances == instance_of[p]) if with_instances
                           else (people == p) & (labels > 0) for p in ids]),
        "matched_instance": np.array([instance_of[p] if with_instances else 0 for p in ids],
                                     np.int32)}
    bodies = {"camera": camera.to_dict(), "people": [{"id": pid} for pid in ids]}
    return {"image": image, "bodies": bodies, "garment_masks": seg["garment_masks"],
            "instances": seg["instances"], "person_masks": person_masks,
            "layered_meshes": layered}


def garments(report: dict) -> dict[tuple[int, str], dict]:
    return {(p["id"], g): e for p in report["people"] for g, e in p["garments"].items()}


EXPECTED = {(1, "upper"), (1, "pants"), (1, "hair"), (2, "coat"), (2, "skirt"), (2, "shoes")}


# -- render_check ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def exact_run() -> dict:
    return render_check.run(make_inputs(), RenderCheckConfig())


def test_exact_fit_scores_one_everywhere(exact_run):
    report = exact_run["render_check"]
    scores = garments(report)
    assert set(scores) == EXPECTED
    for key, entry in scores.items():
        assert entry["iou"] >= 0.99 and not entry["flagged"], (key, entry)
        assert entry["fit_pixels"] > 20, key  # every garment is visible in the test scene
    assert report["num_flagged"] == 0 and report["flags"] == []
    assert report["mean_iou"] >= 0.99
    assert all(p["mean_iou"] >= 0.99 for p in report["people"])
    assert report["person_source"] == "person_masks"
    assert [(p["region_source"], p["matched_instance"]) for p in report["people"]] == [
        ("person_masks", 1), ("person_masks", 2)]
    assert report["index_backend"] == "open3d"
    json.dumps(report)  # plain JSON values only


def test_outputs_are_images_of_the_input_size(exact_run):
    overlay, side = exact_run["overlay"], exact_run["side_view"]
    assert overlay.shape == side.shape == (H, W, 3)
    assert overlay.dtype == side.dtype == np.uint8
    # the image is under thumbnail_size (256): its thumbnail is the overlay, not enlarged
    assert exact_run["thumbnail"].shape == (H, W, 3)
    assert (exact_run["thumbnail"] == overlay).all()
    assert exact_run["render_check"]["side_view"]["rendered"] is True
    assert exact_run["render_check"]["side_view"]["error"] is None
    background = np.full((H, W, 3), 90, np.uint8)
    assert (overlay != background).any(-1).mean() > 0.1  # the people are tinted
    assert (overlay == 20).all(-1).sum() > 50  # outlines
    assert side.std() > 5  # not a flat picture


def _block_mean(image: np.ndarray, k: int) -> np.ndarray:
    """(H/k, W/k, 3) float: the mean of each k x k block (the literal area average)."""
    h, w = image.shape[0] // k, image.shape[1] // k
    return image[:h * k, :w * k].reshape(h, k, w, k, 3).astype(np.float64).mean(axis=(1, 3))


def test_thumbnail_is_the_overlay_shrunk_to_its_longer_side():
    out = render_check.run(make_inputs(), RenderCheckConfig(thumbnail_size=W // 2))
    overlay, thumb = out["overlay"], out["thumbnail"]
    assert thumb.shape == (H // 2, W // 2, 3) and thumb.dtype == np.uint8
    # a factor of 2 exactly: the box filter is the 2 x 2 block mean, up to rounding
    assert np.abs(thumb - _block_mean(overlay, 2)).max() <= 1.0
    odd = render_check.thumbnail_image(overlay, 64)  # 160 x 120 -> 64 x 48: factor 2.5
    assert odd.shape == (48, 64, 3)
    assert np.abs(odd.astype(np.float64).mean((0, 1)) - overlay.mean((0, 1))).max() < 2.0
    with pytest.raises(ValueError, match="thumbnail_size"):
        render_check.run(make_inputs(), RenderCheckConfig(thumbnail_size=0))
    with pytest.raises(ValueError, match=r"uint8 \(H, W, 3\)"):
        render_check.thumbnail_image(overlay[..., 0], 64)


def test_jpeg_kind_round_trips_close_and_is_deterministic(tmp_path, exact_run):
    overlay = exact_run["overlay"]
    digest = write_artifact(tmp_path / "a.jpg", "jpeg", overlay)
    assert write_artifact(tmp_path / "b.jpg", "jpeg", overlay.copy()) == digest
    assert (tmp_path / "a.jpg").read_bytes()[:3] == b"\xff\xd8\xff"
    back = read_artifact(tmp_path / "a.jpg", "jpeg")
    assert back.shape == overlay.shape and back.dtype == np.uint8
    assert np.abs(back.astype(np.int16) - overlay).mean() < 3.0  # lossy, but close
    for bad in (overlay[..., 0], overlay.astype(np.float32), np.dstack([overlay, overlay[..., :1]])):
        with pytest.raises(TypeError, match="jpeg artifact expects uint8"):
            write_artifact(tmp_path / "c.jpg", "jpeg", bad)


def test_shifted_garment_loses_iou_and_is_flagged():
    fit = scene_layers()
    upper = fit[1]["upper"]
    fit[1]["upper"] = RenderMesh("upper", upper.vertices + np.float32([0.3, 0.0, 0.0]),
                                 upper.faces)
    report = render_check.run(make_inputs(fit), RenderCheckConfig())["render_check"]
    scores = garments(report)
    assert scores[(1, "upper")]["iou"] < 0.5 and scores[(1, "upper")]["flagged"]
    assert scores[(1, "upper")]["reason"] == "iou below threshold"
    for key in EXPECTED - {(1, "upper")}:
        assert scores[key]["iou"] >= 0.95, (key, scores[key])
    assert report["num_flagged"] == 1
    assert report["flags"][0]["person"] == 1 and report["flags"][0]["garment"] == "upper"


def test_garment_missing_from_fit_scores_zero():
    fit = scene_layers()
    del fit[2]["skirt"]
    report = render_check.run(make_inputs(fit), RenderCheckConfig())["render_check"]
    entry = garments(report)[(2, "skirt")]
    assert entry["iou"] == 0.0 and entry["flagged"] and entry["reason"] == "missing in fit"
    assert not entry["in_fit"] and entry["input_pixels"] > 0


def test_garment_only_in_fit_scores_zero():
    fit = scene_layers()
    fit[2]["hair"] = sphere_mesh("hair", (0.5, 1.7, -0.03), 0.125, rings=8, segments=16)
    report = render_check.run(make_inputs(fit), RenderCheckConfig())["render_check"]
    entry = garments(report)[(2, "hair")]
    assert entry["iou"] == 0.0 and entry["flagged"] and entry["reason"] == "not in input"


def test_regions_dropped_as_too_small_enter_no_iou(exact_run):
    """The input's hair is one small region: dropped by the cleanup, it says neither hair
    nor no hair, so the fit's hair there is not counted against it (it was: IoU 0, 'not in
    input'); the other garments score as before."""
    hair_pixels = garments(exact_run["render_check"])[(1, "hair")]["input_pixels"]
    report = render_check.run(make_inputs(min_region_area=hair_pixels + 1),
                              RenderCheckConfig())["render_check"]
    scores = garments(report)
    assert (1, "hair") not in scores
    assert "hair" in next(p for p in report["people"] if p["id"] == 1)["hidden_layers"]
    for key in EXPECTED - {(1, "hair")}:
        assert scores[key]["iou"] >= 0.99, (key, scores[key])


def test_without_instance_map_people_are_their_derived_masks():
    report = render_check.run(make_inputs(with_instances=False),
                              RenderCheckConfig())["render_check"]
    assert [p["matched_instance"] for p in report["people"]] == [0, 0]
    assert report["unmatched_instance_ids"] == []
    scores = garments(report)
    assert set(scores) == EXPECTED
    assert all(e["iou"] >= 0.99 for e in scores.values())


def test_people_are_scored_on_the_instance_matched_to_them_whatever_its_id():
    """Person ids are the body estimates' order; instance ids are the parser's. A person is
    read on the instance person_masks matched to it, never on the instance of its id."""
    swapped = render_check.run(make_inputs(instance_of={1: 2, 2: 1}),
                               RenderCheckConfig())["render_check"]
    assert [p["matched_instance"] for p in swapped["people"]] == [2, 1]
    scores = garments(swapped)
    assert set(scores) == EXPECTED
    assert all(e["iou"] >= 0.99 for e in scores.values())
    # One person whose detection the parser gave instance 7, the other none at all: the
    # second is scored on an empty region (its garments are not in the input).
    inputs = make_inputs(instance_of={1: 7, 2: 0})
    inputs["person_masks"]["owned"][1] = False
    inputs["person_masks"]["matched_instance"][1] = 0
    report = render_check.run(inputs, RenderCheckConfig())["render_check"]
    first, second = report["people"]
    assert first["matched_instance"] == 7 and first["mean_iou"] >= 0.99
    assert second["region_pixels"] == 0
    assert {e["reason"] for e in second["garments"].values()} == {"not in input"}


def test_a_person_with_layers_but_no_person_mask_is_read_where_it_renders():
    inputs = make_inputs()
    pm = inputs["person_masks"]
    inputs["person_masks"] = {"ids": pm["ids"][:1], "owned": pm["owned"][:1],
                              "matched_instance": pm["matched_instance"][:1]}
    report = render_check.run(inputs, RenderCheckConfig())["render_check"]
    assert [p["region_source"] for p in report["people"]] == ["person_masks", "rendered_fit"]
    assert report["unmatched_instance_ids"] == [2]
    assert all(e["iou"] >= 0.99 for e in garments(report).values())


def test_person_without_layers_and_image_without_people():
    inputs = make_inputs()
    inputs["bodies"]["people"].append({"id": 3})
    report = render_check.run(inputs, RenderCheckConfig())["render_check"]
    third = report["people"][-1]
    assert third["id"] == 3 and third["layers"] == [] and third["garments"] == {}
    assert third["mean_iou"] is None
    assert set(garments(report)) == EXPECTED

    empty = make_inputs(fit={})
    empty["bodies"]["people"] = []
    out = render_check.run(empty, RenderCheckConfig())
    report = out["render_check"]
    assert report["people"] == [] and report["mean_iou"] is None and report["num_garments"] == 0
    assert report["side_view"]["rendered"] is False
    assert (out["overlay"] == empty["image"]).all()
    assert out["side_view"].shape == (H, W, 3)
    # the input shows garments of instances nobody fitted: counted, not scored
    assert report["unmatched_instance_ids"] == [1, 2]
    assert report["unassigned_input_pixels"]["upper"] > 0


def test_instance_without_fit_scores_its_garments_as_missing():
    fit = scene_layers()
    del fit[2]
    report = render_check.run(make_inputs(fit), RenderCheckConfig())["render_check"]
    second = next(p for p in report["people"] if p["id"] == 2)
    assert {g: e["reason"] for g, e in second["garments"].items()} == {
        "coat": "missing in fit", "skirt": "missing in fit", "shoes": "missing in fit"}


def test_failed_side_view_is_recorded_not_raised(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("simulated Mitsuba failure")

    monkeypatch.setattr(render_check, "render_side_view", broken)
    out = render_check.run(make_inputs(), RenderCheckConfig())
    info = out["render_check"]["side_view"]
    assert info["rendered"] is False and "simulated Mitsuba failure" in info["error"]
    assert out["side_view"].shape == (H, W, 3) and out["side_view"].dtype == np.uint8
    assert out["render_check"]["num_flagged"] == 0  # the check itself is unaffected


def test_bad_inputs_say_what_is_wrong():
    inputs = make_inputs()
    inputs["bodies"]["camera"] = None
    with pytest.raises(ValueError, match="no camera"):
        render_check.run(inputs, RenderCheckConfig())
    inputs = make_inputs()
    inputs["image"] = inputs["image"][:, :-1]
    with pytest.raises(ValueError, match="camera of bodies"):
        render_check.run(inputs, RenderCheckConfig())
    inputs = make_inputs()
    inputs["layered_meshes"]["p1__cape__v"] = np.zeros((3, 3), np.float32)
    with pytest.raises(ValueError, match="unknown layer 'cape'"):
        render_check.run(inputs, RenderCheckConfig())
    with pytest.raises(ValueError, match="iou_threshold"):
        render_check.run(make_inputs(), RenderCheckConfig(iou_threshold=1.5))


# -- the stage in the runner ------------------------------------------------------------------
ITEM_INPUTS = {"image": "image_rgb", "bodies": "json", "garment_masks": "npz",
               "instances": "npz", "person_masks": "npz", "layered_meshes": "npz",
               "ground_truth": "json"}
OPTIONAL_INPUTS = ("ground_truth",)  # none here: these scenes have no synthetic truth


def write_item_inputs(folder: Path, inputs: dict) -> Item:
    """The decoded inputs of ``make_inputs`` as files, an item of a graph whose item inputs
    are ``ITEM_INPUTS`` (stand-ins for the outputs of the upstream stages)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, kind in ITEM_INPUTS.items():
        if name in OPTIONAL_INPUTS and name not in inputs:
            continue
        paths[name] = folder / f"{name}.{artifacts_mod.get_kind(kind).ext}"
        write_artifact(paths[name], kind, inputs[name])
    return Item(folder.name, paths)


def check_graph() -> Graph:
    return Graph([render_check.STAGE], item_inputs=ITEM_INPUTS,
                 optional_item_inputs=OPTIONAL_INPUTS)


def test_stage_runs_in_the_runner_and_caches(tmp_path):
    item = write_item_inputs(tmp_path / "in" / "scene", make_inputs())
    out = tmp_path / "out"
    summary = Runner(check_graph(), out, [item]).run()
    assert summary.status("scene", "render_check") is StageStatus.RAN, summary.table()
    folder = out / "scene" / "render_check"
    assert {p.name for p in folder.iterdir()} == {"render_check.json", "overlay.png",
                                                 "side_view.png", "front_view.png",
                                                 "thumbnail.jpg"}
    report = read_artifact(folder / "render_check.json", "json")
    assert report["mean_iou"] >= 0.99
    assert report["front_view"]["rendered"] and not report["front_view"]["vertex_colors"]
    front = read_artifact(folder / "front_view.png", "png")
    assert front.shape == (120, 160, 3) and (front < 200).any(axis=2).mean() > 0.01
    thumb = read_artifact(folder / "thumbnail.jpg", "jpeg")
    overlay = read_artifact(folder / "overlay.png", "png")
    assert thumb.shape == overlay.shape  # 160 x 120 is under the default thumbnail_size
    assert np.abs(thumb.astype(np.int16) - overlay).mean() < 3.0
    again = Runner(check_graph(), out, [item]).run()
    assert again.status("scene", "render_check") is StageStatus.CACHED  # deterministic


# -- the bundle artifact kind -----------------------------------------------------------------
def test_bundle_round_trip_and_hash(tmp_path):
    files = {"b.txt": b"bee", "a.glb": b"\x00\x01", "sub/deep/c.obj": b"v 0 0 0\n"}
    path = tmp_path / "meshes.bundle"
    digest = write_artifact(path, "bundle", files)
    assert path.is_dir() and (path / "sub" / "deep" / "c.obj").read_bytes() == b"v 0 0 0\n"
    back = read_artifact(path, "bundle")
    assert back == files and list(back) == sorted(files)
    assert sha256_file(path) == digest
    # the documented definition: sha256 over sorted (name, sha256(content))
    import hashlib

    expected = hashlib.sha256(b"".join(
        name.encode() + b"\0" + hashlib.sha256(files[name]).hexdigest().encode() + b"\n"
        for name in sorted(files))).hexdigest()
    assert digest == expected
    assert write_artifact(tmp_path / "other.bundle", "bundle", dict(reversed(files.items()))) \
        == digest
    assert write_artifact(tmp_path / "empty.bundle", "bundle", {}) == hashlib.sha256().hexdigest()
    assert read_artifact(tmp_path / "empty.bundle", "bundle") == {}


@pytest.mark.parametrize("swap", ["exchange", "two renames"])
def test_bundle_replaces_an_existing_folder(tmp_path, monkeypatch, swap):
    if swap == "two renames":
        monkeypatch.setattr(artifacts_mod, "_exchange", lambda a, b: False)
    path = tmp_path / "out.bundle"
    write_artifact(path, "bundle", {"old.txt": b"old", "keep.txt": b"1"})
    write_artifact(path, "bundle", {"new.txt": b"new", "keep.txt": b"2"})
    assert read_artifact(path, "bundle") == {"keep.txt": b"2", "new.txt": b"new"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bundle"]  # no strays


def test_bundle_write_failure_keeps_the_old_folder_and_strays_are_cleaned(tmp_path,
                                                                          monkeypatch):
    path = tmp_path / "out.bundle"
    write_artifact(path, "bundle", {"a.txt": b"a"})
    real_fsync = artifacts_mod.os.fsync
    calls = []

    def failing_fsync(fd):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(5, "simulated I/O error")
        real_fsync(fd)

    monkeypatch.setattr(artifacts_mod.os, "fsync", failing_fsync)
    with pytest.raises(OSError, match="simulated"):
        write_artifact(path, "bundle", {"x.txt": b"x", "y.txt": b"y"})
    monkeypatch.undo()
    assert read_artifact(path, "bundle") == {"a.txt": b"a"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bundle"]
    # a killed run may leave its temp folders; the next write of that artifact removes them
    (tmp_path / "out.bundle.partial-dead").mkdir()
    (tmp_path / "out.bundle.old-dead").mkdir()
    write_artifact(path, "bundle", {"b.txt": b"b"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bundle"]


@pytest.mark.parametrize("name", ["../x", "/abs", "a/../b", "", "a//b", "./a", "a/", "a\\b",
                                  "a\0b"])
def test_bundle_refuses_unsafe_names(tmp_path, name):
    with pytest.raises(ValueError):
        write_artifact(tmp_path / "x.bundle", "bundle", {name: b"data"})
    assert not (tmp_path / "x.bundle").exists()


def test_bundle_refuses_bad_values_and_clashes(tmp_path):
    with pytest.raises(TypeError, match="must be bytes"):
        write_artifact(tmp_path / "x.bundle", "bundle", {"a": "text"})
    with pytest.raises(TypeError, match="expects a dict"):
        write_artifact(tmp_path / "x.bundle", "bundle", [b"a"])
    with pytest.raises(ValueError, match="both files and folders"):
        write_artifact(tmp_path / "x.bundle", "bundle", {"a": b"1", "a/b": b"2"})
    with pytest.raises(ArtifactError, match="missing"):
        read_artifact(tmp_path / "none.bundle", "bundle")
    (tmp_path / "link.bundle").mkdir()
    (tmp_path / "link.bundle" / "l").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(ArtifactError, match="symlink"):
        read_artifact(tmp_path / "link.bundle", "bundle")


@dataclass(frozen=True)
class _NoConfig:
    pass


def _export_stage(inputs, cfg):
    return {"exports": export_bundle(inputs["layered_meshes"])}


def _count_stage(inputs, cfg):
    return {"listing": {"files": sorted(inputs["exports"])}}


def test_bundle_output_in_the_runner(tmp_path):
    """A bundle output is cached by its content hash, read back as a dict by a downstream
    stage, and recomputed when one of its files changes on disk."""
    item = write_item_inputs(tmp_path / "in" / "scene", make_inputs())
    graph = Graph([Stage("export", "1", ("layered_meshes",), {"exports": "bundle"}, _NoConfig,
                         _export_stage),
                   Stage("count", "1", ("exports",), {"listing": "json"}, _NoConfig,
                         _count_stage)], item_inputs=ITEM_INPUTS,
                  optional_item_inputs=OPTIONAL_INPUTS)
    out = tmp_path / "out"
    first = Runner(graph, out, [item]).run()
    assert first.ok, first.table()
    folder = out / "scene" / "export" / "exports.bundle"
    listing = read_artifact(out / "scene" / "count" / "listing.json", "json")["files"]
    assert listing == sorted(p.name for p in folder.iterdir())
    assert "person1.glb" in listing and "person2_coat.obj" in listing
    second = Runner(graph, out, [item]).run()
    assert second.status("scene", "export") is StageStatus.CACHED
    assert second.status("scene", "count") is StageStatus.CACHED
    (folder / "person1.glb").write_bytes(b"tampered")
    third = Runner(graph, out, [item], options=RunOptions()).run()
    assert third.status("scene", "export") is StageStatus.RAN
    assert third.status("scene", "count") is StageStatus.CACHED  # same bytes again
    assert (folder / "person1.glb").read_bytes()[:4] == b"glTF"


# -- mesh export ------------------------------------------------------------------------------
def test_person_glb_has_named_nodes():
    layers = {layer: (m.vertices, m.faces) for layer, m in scene_layers()[2].items()}
    data = person_glb(layers, colors={"coat": (1.0, 0.0, 0.0)})
    assert data[:4] == b"glTF" and data == person_glb(layers, colors={"coat": (1.0, 0.0, 0.0)})
    scene = trimesh.load(io.BytesIO(data), file_type="glb")
    assert set(scene.graph.nodes_geometry) == {"body", "coat", "skirt", "shoes"}
    coat = scene.geometry[scene.graph["coat"][1]]
    assert len(coat.faces) == len(layers["coat"][1])
    assert list(coat.visual.material.baseColorFactor) == [255, 0, 0, 255]
    np.testing.assert_allclose(coat.bounds, trimesh.Trimesh(*layers["coat"]).bounds, atol=1e-6)


def test_obj_bytes_round_trip():
    mesh = scene_layers()[1]["hair"]
    data = obj_bytes(mesh.vertices, mesh.faces)
    back = trimesh.load(io.BytesIO(data), file_type="obj", process=False)
    np.testing.assert_array_equal(np.asarray(back.vertices, np.float32), mesh.vertices)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    with pytest.raises(ValueError, match="face indices"):
        obj_bytes(mesh.vertices, mesh.faces.astype(np.int64) + len(mesh.vertices))


def test_export_bundle_files_and_layered_npz_round_trip():
    layered = {pid: {layer: (m.vertices, m.faces) for layer, m in layers.items()}
               for pid, layers in scene_layers().items()}
    npz = layered_to_npz(layered)
    assert npz["p1__upper__v"].dtype == np.float32 and npz["p1__upper__f"].dtype == np.int32
    back = layered_from_npz({**npz, "format": np.array("x")})  # extra keys are ignored
    assert set(back) == {1, 2} and set(back[2]) == {"body", "coat", "skirt", "shoes"}
    files = export_bundle(npz)
    assert files == export_bundle(layered)
    expected = {f"person{pid}.glb" for pid in layered} | {
        f"person{pid}_{layer}.obj" for pid, layers in layered.items() for layer in layers}
    assert set(files) == expected
    assert all(layer in LAYERS for layers in back.values() for layer in layers)
    with pytest.raises(ValueError, match="p1__upper__f"):
        layered_from_npz({"p1__upper__v": npz["p1__upper__v"]})


def test_the_side_view_floor_lies_under_the_feet_of_camera_frame_bodies():
    """FrankMocap bodies are registered in the assumed camera's frame (y down): the floor
    goes under their feet, not over their heads."""
    from smplicit.render.scene import GroundPlane, RenderMesh, ground_dict
    from stages.render_check import scene_up

    upright = {"people": [{"pose": [[0.0, 0.0, 0.0]] + [[0.0] * 3] * 23}]}
    flipped = {"people": [{"pose": [[np.pi, 0.0, 0.0]] + [[0.0] * 3] * 23}]}  # camera frame
    np.testing.assert_allclose(scene_up(upright), [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(scene_up(flipped), [0, -1, 0], atol=1e-9)
    person = np.array([[0.0, -0.9, 5.0], [0.1, 0.8, 5.2], [-0.1, 0.0, 4.9]])  # feet at y 0.8
    mesh = RenderMesh("p", person, np.array([[0, 1, 2]]))
    for up, floor_y in (((0.0, 1.0, 0.0), -0.9), (tuple(scene_up(flipped)), 0.8)):
        to_world = ground_dict(GroundPlane(up=up), [mesh])["to_world"]
        normal = to_world[:3, 2] / np.linalg.norm(to_world[:3, 2])
        np.testing.assert_allclose(normal, up, atol=1e-9)
        assert abs(to_world[1, 3] - floor_y) < 1e-6  # float32 vertices
        np.testing.assert_allclose(to_world[[0, 2], 3], [0.0, 5.05], atol=1e-6)


def test_the_floor_of_people_standing_in_a_y_frame_is_that_axis_exactly():
    from stages.render_check import scene_up

    leaning = {"people": [{"pose": [[0.2, 0.0, 0.1]] + [[0.0] * 3] * 23},
                          {"pose": [[np.pi - 0.15, 0.0, 0.0]] + [[0.0] * 3] * 23}]}
    np.testing.assert_allclose(scene_up({"people": leaning["people"][:1]}), [0, 1, 0])
    np.testing.assert_allclose(scene_up({"people": leaning["people"][1:]}), [0, -1, 0])
    lying = {"people": [{"pose": [[np.pi / 2, 0.0, 0.0]] + [[0.0] * 3] * 23}]}
    np.testing.assert_allclose(scene_up(lying), [0, 0, 1], atol=1e-9)


def test_the_front_view_shows_the_vertex_colours_and_clay_without_them():
    from stages.render_check import RenderCheckConfig, render_front_view, scene_meshes

    sphere = sphere_mesh("s", center=(0.0, 0.0, 0.0), radius=0.3)
    layered = {1: {"upper": (sphere.vertices, sphere.faces.astype(np.int32))}}
    red = np.tile(np.array([[200, 30, 30]], np.uint8), (len(sphere.vertices), 1))
    camera = Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), fov_y_deg=40, width=64,
                            height=48)
    cfg = RenderCheckConfig(rgb_spp=4)
    for colors, expect_red in (({1: {"upper": red}}, True), (None, False)):
        meshes, _ = scene_meshes(layered, colors)
        picture, info = render_front_view(meshes, camera, cfg)
        assert info["rendered"], info
        centre = picture[20:28, 28:36].reshape(-1, 3).astype(int).mean(0)
        is_red = centre[0] > 2 * centre[1] and centre[0] > 2 * centre[2]
        assert is_red == expect_red, centre  # clay upper is blue


def test_floor_contacts_find_the_person_off_the_shared_floor():
    from smplicit.body.floor_contact import floor_contacts

    rng = np.random.default_rng(0)
    people = {pid: rng.uniform([-0.3, 0.0, -0.2], [0.3, 1.7, 0.2], (200, 3)) + [x, 0, 0]
              for pid, x in ((1, -1.0), (2, 0.0), (3, 1.0))}
    for v in people.values():
        v[0, 1] = 0.0  # each one's sole on y = 0
    people[3][:, 1] += 0.1  # person 3 floats 10 cm above the others' floor
    for up, sign in (((0.0, 1.0, 0.0), 1.0), ((0.0, -2.0, 0.0), -1.0)):  # and a y-down frame
        stand = {pid: v * [1, sign, 1] for pid, v in people.items()}
        floor, contacts = floor_contacts(stand, np.array(up))
        assert floor == pytest.approx(0.0, abs=1e-12)
        gaps = {c.person: c.gap_mm for c in contacts}
        assert gaps == pytest.approx({1: 0.0, 2: 0.0, 3: 100.0})
        assert contacts[2].point == pytest.approx(tuple(stand[3][0]))
    assert floor_contacts({1: np.zeros((0, 3))}, np.array([0.0, 1.0, 0.0])) == (None, [])


def test_the_report_gives_each_persons_floor_contact_and_the_side_view_stands_on_it(
        monkeypatch, exact_run):
    from smplicit.render import render_side_view

    floor = exact_run["render_check"]["floor"]
    assert floor["height_m"] == pytest.approx(0.0, abs=1e-6)  # the scene's soles are at y 0
    assert [c["person"] for c in floor["contacts"]] == [1, 2]
    assert all(abs(c["gap_mm"]) < 0.01 for c in floor["contacts"])
    # Person 2 lifted 12 cm: with two people the shared floor is halfway, each 6 cm off it.
    lifted = scene_layers()
    for layer, m in lifted[2].items():
        lifted[2][layer] = RenderMesh(m.name, m.vertices + np.float32([0, 0.12, 0]), m.faces)
    seen = {}

    def spy(meshes, camera, angle, settings, ground):
        seen.update(names=[m.name for m in meshes], ground=ground)
        return render_side_view(meshes, camera, angle, settings, ground=ground)

    monkeypatch.setattr(render_check, "render_side_view", spy)
    out = render_check.run(make_inputs(fit=lifted), RenderCheckConfig())
    contacts = out["render_check"]["floor"]["contacts"]
    assert [c["gap_mm"] for c in contacts] == pytest.approx([-60.0, 60.0], abs=0.1)
    assert out["render_check"]["side_view"]["rendered"] is True
    assert seen["ground"].height == pytest.approx(0.06, abs=1e-6)
    assert seen["names"][-2:] == ["p1/contact", "p2/contact"]
    markers = render_check.contact_markers(
        [render_check.FloorContact(1, (0, 0, 0), 10.0),
         render_check.FloorContact(2, (0, 0, 0), -45.0)], tolerance_mm=30.0)
    assert markers[0].color[1] > markers[0].color[0]  # within the tolerance: green
    assert markers[1].color[0] > markers[1].color[1]  # beyond it: red
