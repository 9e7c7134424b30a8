"""Who is fitted: one person per instance, repeats and unlabelled spectators left out with
their reasons, merged and binary instance maps split, no instance map at all."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import FAST

from pipeline.artifacts import read_artifact
from stages.person_masks import OwnershipConfig, PersonMasksConfig, assign_pixels, run


@pytest.fixture(scope="module")
def crowd(tmp_path_factory, anny_body):
    """Three labelled people and three unlabelled spectators behind them, through the stages
    before ``person_masks``: (inputs of person_masks, the scene)."""
    import run_pipeline
    from smplicit.synth.scenes import SceneConfig, generate_scene, write_scene

    root = tmp_path_factory.mktemp("crowd")
    cfg = SceneConfig(width=320, height=240, min_people=3, max_people=3, max_garments=2,
                      spp=1, coat_probability=0.0, spectators=3)
    scene = generate_scene("crowd", 4, cfg, anny_body)
    write_scene(scene, root / "data", gt_meshes=False)
    out = root / "out"
    assert run_pipeline.main(["--images", str(root / "data" / "images"), "--out", str(out),
                              "--no-progress", "--until", "person_masks", *FAST]) == 0
    item = out / "crowd"
    inputs = {
        "estimated_bodies": read_artifact(
            item / "body_registration" / "estimated_bodies.json", "json"),
        "garment_masks": read_artifact(item / "cloth_segmentation" / "garment_masks.npz", "npz"),
        "instances": read_artifact(item / "cloth_segmentation" / "instances.npz", "npz"),
    }
    return inputs, scene


def _verdicts(result) -> tuple[list[int], dict[int, str]]:
    pm = result["person_masks"]
    reasons = dict(zip(pm["left_out_ids"].tolist(), pm["left_out_reasons"].tolist(),
                       strict=True))
    return pm["ids"].tolist(), reasons


def _owned(result, pid: int) -> np.ndarray:
    pm = result["person_masks"]
    return pm["owned"][pm["ids"].tolist().index(pid)]


def _iou(a, b) -> float:
    return float((a & b).sum()) / max(float((a | b).sum()), 1.0)


def test_spectators_with_no_labels_are_left_out(crowd):
    inputs, scene = crowd
    kept, reasons = _verdicts(run(inputs, PersonMasksConfig()))
    assert kept == [p.id for p in scene.people]
    assert reasons == {p.id: "no labelled pixels under it" for p in scene.spectators}


def test_without_an_instance_map_the_same_people_are_kept(crowd):
    inputs, scene = crowd
    inputs = {**inputs, "instances": {**inputs["instances"], "present": np.array(False)}}
    result = run(inputs, PersonMasksConfig())
    kept, reasons = _verdicts(result)
    assert kept == [p.id for p in scene.people]
    assert set(reasons) == {p.id for p in scene.spectators}
    for p in scene.people:  # derived masks follow the people
        truth = scene.instance_segmentation == p.id
        assert _iou(_owned(result, p.id), truth) > 0.8, p.id


def test_a_repeated_detection_is_left_out_and_a_displaced_one_loses_its_instance(crowd):
    inputs, scene = crowd
    bodies = copy.deepcopy(inputs["estimated_bodies"])
    first = bodies["people"][0]
    repeat = {**copy.deepcopy(first), "id": 50}
    repeat["transl"] = [t + 0.01 for t in first["transl"]]
    displaced = {**copy.deepcopy(first), "id": 51}
    displaced["transl"] = [first["transl"][0] + 0.12, first["transl"][1], first["transl"][2]]
    bodies["people"] += [repeat, displaced]
    result = run({**inputs, "estimated_bodies": bodies}, PersonMasksConfig())
    kept, reasons = _verdicts(result)
    assert kept == [p.id for p in scene.people]
    assert reasons[50].startswith(f"repeat of person {first['id']}")
    assert reasons[51] == f"its instance {first['id']} went to person {first['id']}"


@pytest.mark.parametrize("merge", ["two neighbours", "binary"])
def test_a_merged_instance_is_split_between_its_people(crowd, merge):
    inputs, scene = crowd
    true_map = scene.instance_segmentation
    ids = [p.id for p in scene.people]
    if merge == "binary":
        merged_map = np.where(true_map > 0, 255, 0).astype(np.uint8)
        sharing = ids
    else:
        merged_map = np.where(np.isin(true_map, ids[:2]), ids[0], true_map).astype(np.uint8)
        sharing = ids[:2]
    instances = {"present": np.array(True), "instance_map": merged_map,
                 "ids": np.unique(merged_map[merged_map > 0]).astype(np.int32)}
    result = run({**inputs, "instances": instances}, PersonMasksConfig())
    kept, _ = _verdicts(result)
    assert kept == ids
    pm = result["person_masks"]
    for pid in ids:
        region = pm["region"][ids.index(pid)]
        assert region == ("shared instance" if pid in sharing else "instance"), pid
        assert _iou(_owned(result, pid), true_map == pid) > 0.8, pid
    assert not (pm["owned"].sum(0) > 1).any()  # nobody's pixels twice


def _boxes(H=40, W=60):
    """Two bodies side by side (index 0 left, 1 right) as an index pass sees them."""
    owner = np.zeros((H, W), np.int32)
    owner[5:35, 5:25] = 1
    owner[5:35, 35:55] = 2
    return owner


def test_assign_pixels_splits_only_what_the_winner_cannot_explain():
    owner = _boxes()
    labelled = owner > 0
    merged = np.where(labelled, 7, 0)
    whole = [owner == 1, owner == 2]
    own = assign_pixels(owner, 2, labelled, merged, np.array([7]), lambda i: whole[i],
                        OwnershipConfig())
    assert own.region == ["shared instance", "shared instance"]
    assert (own.owned[0] == (owner == 1)).all() and (own.owned[1] == (owner == 2)).all()
    # The same map, but body 1 is a ghost lying inside body 0's whole silhouette: body 0
    # explains the instance alone and keeps all of it.
    ghost = np.zeros_like(owner)
    ghost[5:35, 5:25] = 1
    ghost[5:35, 15:25] = 2
    instance = np.where(ghost > 0, 7, 0)
    whole = [ghost > 0, ghost == 2]
    own = assign_pixels(ghost, 2, ghost > 0, instance, np.array([7]), lambda i: whole[i],
                        OwnershipConfig())
    assert own.region == ["instance", "derived"]
    assert own.owned[0].sum() == (ghost > 0).sum() and not own.owned[1].any()
    assert own.lost_to == {1: (7, 0)}


def test_the_stage_keeps_nobody_when_nothing_is_labelled(crowd):
    inputs, _ = crowd
    masks = dict(inputs["garment_masks"])
    masks["background"] = np.ones_like(np.asarray(masks["background"]))
    for key in ("masks", "skin"):
        if key in masks:
            masks[key] = np.zeros_like(np.asarray(masks[key]))
    result = run({**inputs, "garment_masks": masks,
                  "instances": {**inputs["instances"], "present": np.array(False)}},
                 PersonMasksConfig())
    kept, reasons = _verdicts(result)
    assert kept == [] and len(reasons) == len(inputs["estimated_bodies"]["people"])
    assert result["person_masks"]["owned"].shape[0] == 0


@pytest.mark.slow
def test_the_pipeline_fits_and_draws_only_the_labelled_people(crowd, tmp_path):
    """Spectators and a repeated detection cost nothing downstream: not refined, fitted,
    meshed, drawn or scored, and each is listed in summary.json with its reason."""
    import json
    import shutil

    import run_pipeline

    _, scene = crowd
    from smplicit.synth.scenes import write_scene

    data = tmp_path / "data"
    write_scene(scene, data, gt_meshes=False)
    estimates_path = data / "body_estimates" / "crowd.json"
    estimates = json.loads(estimates_path.read_text())
    repeat = {**estimates["people"][0], "id": 60}
    estimates["people"].append(repeat)
    estimates_path.write_text(json.dumps(estimates))
    out = tmp_path / "out"
    assert run_pipeline.main(["--images", str(data / "images"), "--out", str(out),
                              "--no-progress", *FAST]) == 0
    labelled = [p.id for p in scene.people]
    item = out / "crowd"
    bodies = json.loads((item / "body_refinement" / "bodies.json").read_text())
    assert [p["id"] for p in bodies["people"]] == labelled
    fits = json.loads((item / "fit_garments" / "garment_fits.json").read_text())
    assert [p["id"] for p in fits["people"]] == labelled
    meshes = np.load(item / "mesh_layers" / "layered_meshes.npz")
    drawn = {int(k.split("__")[0].removeprefix("p")) for k in meshes.files}
    assert drawn == set(labelled), sorted(meshes.files)
    check = json.loads((item / "render_check" / "render_check.json").read_text())
    assert [p["id"] for p in check["people"]] == labelled
    summary = json.loads((out / "summary.json").read_text())
    left = {p["person"]: p["reason"] for p in summary["people_left_out"]}
    expected = {p.id: "no labelled pixels under it" for p in scene.spectators}
    expected[60] = f"repeat of person {labelled[0]} (bodies 0 mm apart on average)"
    assert left == expected
    shutil.rmtree(out)


@pytest.mark.slow
def test_a_tiny_jpeg_photo_from_frankmocap_is_fitted(anny_body, tmp_path):
    """A whole person in a 150 x 229 JPEG, FrankMocap's file listing the detection twice:
    the repeat merged, the person registered, fitted and meshed."""
    import json

    import run_pipeline
    from smplicit.synth.original_layout import write_original_layout
    from smplicit.synth.scenes import SceneConfig, generate_scene, write_scene

    cfg = SceneConfig(width=150, height=229, min_people=1, max_people=1, min_garments=2,
                      max_garments=2, spp=1, coat_probability=0.0)
    write_scene(generate_scene("tiny", 31, cfg, anny_body), tmp_path / "native",
                gt_meshes=False)
    write_original_layout(tmp_path / "native", tmp_path / "original", anny_body, repeats=True,
                          jpeg_quality=80)
    out = tmp_path / "out"
    assert run_pipeline.main(["--images", str(tmp_path / "original" / "images"), "--out",
                              str(out), "--no-progress", *FAST]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [(p["detection_index"], p["reason"].split(" (")[0]) for p in
            summary["people_left_out"]] == [(1, "repeats detection 0")]
    check = json.loads((out / "tiny" / "render_check" / "render_check.json").read_text())
    [person] = check["people"]
    assert person["id"] == 1 and len(person["garments"]) >= 2
    assert person["mean_iou"] > 0.5, person


@pytest.mark.parametrize("skirt_share", [0.2, 0.6])
def test_a_stray_skirt_on_a_person_in_pants_is_not_fitted(crowd, skirt_share):
    """``lower_share``: a person whose parse shows pants and a lesser skirt (a parser's blob,
    a neighbour's skirt bleeding in) is fitted with pants alone, the skirt's pixels unknown
    for them (neither pants nor not); a skirt of a comparable size is kept as its own."""
    from smplicit.fitting import FitConfig
    from smplicit.formats.label_maps import GarmentMasks
    from stages.fit_garments import garment_targets
    from stages.person_masks import masks_for_person

    inputs, _ = crowd
    first = run(inputs, PersonMasksConfig())["person_masks"]
    mine = first["owned"][0]
    rows = np.nonzero(mine.any(1))[0]
    data = {k: np.array(v) for k, v in inputs["garment_masks"].items()}
    classes = [str(c) for c in data["classes"]]
    pants, skirt = classes.index("pants"), classes.index("skirt")
    lower = mine & (np.arange(mine.shape[0])[:, None] >= np.median(rows))
    cut = np.quantile(np.nonzero(lower)[0], 1 - skirt_share / (1 + skirt_share))
    data["masks"][:, lower] = False
    data["masks"][pants, lower] = True
    stray = lower & (np.arange(mine.shape[0])[:, None] >= cut)
    data["masks"][pants, stray] = False
    data["masks"][skirt, stray] = True
    share = stray.sum() / (lower & ~stray).sum()
    assert abs(share - skirt_share) < 0.1
    result = run({**inputs, "garment_masks": data},
                 PersonMasksConfig())["person_masks"]
    assert result["ids"].tolist() == first["ids"].tolist()
    masks = GarmentMasks.from_npz(data)
    targets = {t.garment_class: t for t in garment_targets(
        masks_for_person(masks, result, 0), result["owned"], 0, FitConfig())}
    if skirt_share < 0.35:
        assert result["lower_dropped"][0] == "skirt->pants"
        assert "skirt" not in targets
        mine_stray = stray & result["owned"][0]
        assert not targets["pants"].positive[mine_stray].any()
        assert not targets["pants"].negative[mine_stray].any()
        assert targets["pants"].positive[lower & ~stray & result["owned"][0]].all()
    else:
        assert result["lower_dropped"][0] == ""
        assert {"pants", "skirt"} <= set(targets)
    assert all(m == "" for m in result["lower_dropped"][1:])


def test_a_few_pants_pixels_under_a_skirt_are_kept(crowd):
    """The rule drops a stray skirt only: pants pixels under a skirt lie behind it (a blob,
    leggings), and fitted they stay hidden there."""
    from smplicit.formats.label_maps import GarmentMasks
    from stages.person_masks import lower_drop

    inputs, _ = crowd
    mine = run(inputs, PersonMasksConfig())["person_masks"]["owned"][0]
    data = {k: np.array(v) for k, v in inputs["garment_masks"].items()}
    classes = [str(c) for c in data["classes"]]
    rows = np.arange(mine.shape[0])[:, None]
    lower = mine & (rows >= np.median(np.nonzero(mine.any(1))[0]))
    few = lower & (rows >= np.quantile(np.nonzero(lower)[0], 0.85))
    data["masks"][:, lower] = False
    data["masks"][classes.index("skirt"), lower & ~few] = True
    data["masks"][classes.index("pants"), few] = True
    masks = GarmentMasks.from_npz(data)
    assert lower_drop(masks, mine, 0.35) == ""
    data["masks"][:, lower] = False  # the other way round: the skirt is the stray one
    data["masks"][classes.index("pants"), lower & ~few] = True
    data["masks"][classes.index("skirt"), few] = True
    assert lower_drop(GarmentMasks.from_npz(data), mine, 0.35) == "skirt->pants"
    assert lower_drop(GarmentMasks.from_npz(data), mine, 0.0) == ""
