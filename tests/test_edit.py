"""Editing a reconstruction: each edit changes what it names and nothing else; re-posed
garments stay outside the body; the CLI writes a reconstruction that loads again."""

from __future__ import annotations

import json

import numpy as np
import pygltflib
import pytest
import torch

from smplicit import editing
from smplicit.core.dressing import DressConfig
from smplicit.core.model import SMPLicit
from smplicit.editing.outfit import make_pose
from smplicit.geometry.camera import Camera

DRESS = DressConfig(resolution=64, band_dtype="float32", projection_grad_dtype="float32")


@pytest.fixture(scope="module")
def model(anny_body):
    return SMPLicit(body=anny_body)


@pytest.fixture(scope="module")
def recon(model, tmp_path_factory):
    """A saved two-person reconstruction: a T-shirt under an open jacket over long pants, and
    long sleeves over shorts, in walking poses."""
    shape = model.body.default_shape(1)
    people = []
    for i, names in enumerate((("t-shirt", "open-jacket", "long-pants"),
                               ("long-sleeves", "shorts"))):
        codes = {}
        for name in names:
            code = model.prototype(name)
            codes["coat" if name == "open-jacket" else code.cluster] = code
        people.append((shape, make_pose("walk", seed=i), torch.tensor([[0.6 * i - 0.3, 0.9, 0]]),
                       codes))
    camera = Camera.look_at((0.0, 1.0, 3.5), (0.0, 0.9, 0.0), fov_y_deg=45, width=160,
                            height=120)
    scene = editing.new_scene(model, camera, people, DRESS)
    folder = tmp_path_factory.mktemp("recon")
    editing.save_reconstruction(scene, folder)
    return folder


def _vertices(scene):
    return {(pid, la): v.copy() for pid, p in scene.people.items()
            for la, (v, _) in p.layers.items()}


def _unchanged(before, after, except_):
    for key, v in before.items():
        if key in except_:
            continue
        assert key in after, f"{key} disappeared"
        np.testing.assert_array_equal(after[key], v, err_msg=f"{key} changed")


def test_a_saved_reconstruction_loads_with_its_people_codes_and_layers(recon):
    scene = editing.load_reconstruction(recon)
    assert sorted(scene.people) == [1, 2]
    assert sorted(scene.people[1].layers) == ["body", "coat", "pants", "upper"]
    assert sorted(scene.people[2].garments) == ["pants", "upper"]
    assert scene.dress.resolution == 64


def test_edits_mesh_in_the_precision_as_configured_not_as_the_fitting_cpu_resolved_it(
        recon, tmp_path):
    """A reconstruction fitted where bfloat16 is native, edited on a CPU that emulates it
    (50x slower), must not re-mesh in bfloat16 because ``auto`` meant that there."""
    params = json.loads((recon / "mesh_layers" / "parameters.json").read_text())
    assert params["meshing"]["precision"] == {"band_dtype": "float32",
                                              "projection_grad_dtype": "float32"}
    assert params["meshing"]["precision_resolved"] == params["meshing"]["precision"]
    assert editing.load_reconstruction(recon).dress.band_dtype == "float32"
    for resolved, expected in ((None, "auto"), ({"band_dtype": "bfloat16"}, "auto")):
        copy = tmp_path / f"copy-{expected}-{resolved is None}" / "mesh_layers"
        copy.mkdir(parents=True)
        (copy / "layered_meshes.npz").write_bytes(
            (recon / "mesh_layers" / "layered_meshes.npz").read_bytes())
        meshing = {**params["meshing"], "precision": {"band_dtype": "bfloat16",
                                                      "projection_grad_dtype": "bfloat16"}}
        if resolved is None:  # written before the configured knob was recorded
            del meshing["precision_resolved"]
        else:  # configured auto, resolved to bfloat16 on the fitting CPU
            meshing["precision"] = {"band_dtype": "auto", "projection_grad_dtype": "auto"}
            meshing["precision_resolved"] = resolved
        (copy / "parameters.json").write_text(json.dumps({**params, "meshing": meshing}))
        dress = editing.load_reconstruction(copy.parent).dress
        assert (dress.band_dtype, dress.projection_grad_dtype) == (expected, expected)


def test_removing_the_coat_leaves_every_other_vertex_identical(recon):
    scene = editing.load_reconstruction(recon)
    before = _vertices(scene)
    assert editing.remove_garment(scene, 1, "coat") == ["coat"]
    after = _vertices(scene)
    assert (1, "coat") not in after and "coat" not in scene.people[1].garments
    _unchanged(before, after, except_={(1, "coat")})
    with pytest.raises(ValueError, match="no garment layer 'coat'"):
        editing.remove_garment(scene, 1, "coat")


def test_swapping_a_garment_for_another_persons_changes_that_layer_only(model, recon):
    scene = editing.load_reconstruction(recon)
    before = _vertices(scene)
    theirs = scene.people[2].garments["upper"]
    editing.put_garment(model, scene, 1, "upper", {**theirs, "offset": None})
    after = _vertices(scene)
    _unchanged(before, after, except_={(1, "upper")})
    assert scene.people[1].garments["upper"]["z_style"] == theirs["z_style"]
    # Long sleeves now, under the jacket: the new upper reaches further along the arms
    # than the T-shirt did, and stays outside the body.
    assert len(after[(1, "upper")]) != len(before[(1, "upper")])
    inside = editing.penetration(scene.people[1])["upper"]
    assert inside["p99_mm"] <= 2.0, inside


def test_moving_along_sleeve_length_lengthens_the_sleeves(model, anny_body):
    shape = anny_body.default_shape(1)
    t_pose = torch.zeros(1, 24, 3)
    camera = Camera.look_at((0.0, 0.3, 3.0), (0.0, 0.3, 0.0), fov_y_deg=50, width=64, height=48)
    scene = editing.new_scene(model, camera, [(shape, t_pose, torch.zeros(1, 3),
                                               {"upper": model.prototype("t-shirt")})], DRESS)
    reach = {}
    for amount in (-0.4, 0.0, 0.5):
        trial = editing.new_scene(model, camera, [(shape, t_pose, torch.zeros(1, 3), {})], DRESS)
        trial.people[1].garments = dict(scene.people[1].garments)
        trial.people[1].layers["upper"] = scene.people[1].layers["upper"]
        if amount:
            editing.move_garment(model, trial, 1, "upper", "sleeve-length", amount)
        reach[amount] = float(np.abs(trial.people[1].layers["upper"][0][:, 0]).max())
    # In the T-pose the arms lie along x: a sleeve's reach is the largest |x|.
    assert reach[-0.4] < reach[0.0] - 0.03 < reach[0.5] - 0.06, reach
    with pytest.raises(ValueError, match="no direction 'flare'"):
        editing.move_garment(model, scene, 1, "upper", "flare", 1.0)


def test_a_named_direction_is_computed_once_and_read_back_the_same(model, tmp_path,
                                                                   monkeypatch):
    from smplicit.editing import garments as garments_mod
    from smplicit.synth import garments as synth

    monkeypatch.setenv("SMPLICIT_CACHE_DIR", str(tmp_path))
    code = model.prototype("t-shirt")
    first = garments_mod.latent_direction(model, code, "sleeve-length")
    assert (tmp_path / "latent_directions.json").is_file()

    def no_garments(*args, **kwargs):
        raise AssertionError("the cached direction was built again")

    monkeypatch.setattr(synth, "make_garment", no_garments)
    again = garments_mod.latent_direction(model, code, "sleeve-length")
    assert torch.equal(first, again) and float(first.norm()) > 0
    with pytest.raises(AssertionError, match="built again"):  # another direction: not cached
        garments_mod.latent_direction(model, code, "length")


def test_a_reposed_outfit_stays_outside_the_body(model, recon):
    scene = editing.load_reconstruction(recon)
    before = _vertices(scene)
    editing.repose_person(model, scene, 2, make_pose("walk", seed=7))
    after = _vertices(scene)
    _unchanged(before, after, except_={(2, la) for la in ("body", "upper", "pants")})
    assert not np.allclose(after[(2, "body")], before[(2, "body")])
    for layer, stats in editing.penetration(scene.people[2]).items():
        assert stats["p99_mm"] <= 2.0, (layer, stats)
    # The person keeps where they stand and face.
    assert torch.equal(scene.people[2].pose[0, 0], torch.from_numpy(
        np.asarray(json.loads((recon / "mesh_layers" / "parameters.json").read_text())
                   ["people"][1]["pose"][0], np.float32)))


@pytest.mark.parametrize("remesh", [False, True])
def test_a_taller_body_takes_its_garments_with_it(model, recon, remesh):
    scene = editing.load_reconstruction(recon)
    names = list(model.body.phenotype_names)
    shape = scene.people[2].shape.clone()
    top_before = float(scene.people[2].layers["upper"][0][:, 1].max())
    shape[0, names.index("height")] = 0.9
    editing.reshape_person(model, scene, 2, shape, remesh=remesh)
    body_v = scene.people[2].layers["body"][0]
    assert float(body_v[:, 1].max()) > float(_vertices(editing.load_reconstruction(recon))
                                             [(2, "body")][:, 1].max()) + 0.05
    assert float(scene.people[2].layers["upper"][0][:, 1].max()) > top_before + 0.04
    for layer, stats in editing.penetration(scene.people[2]).items():
        assert stats["p99_mm"] <= 2.0, (layer, stats)


def test_the_cli_writes_an_editable_reconstruction_and_refuses_bad_edits(recon, tmp_path,
                                                                          capsys):
    from smplicit.cli.edit import main

    out = tmp_path / "edited"
    assert main([str(recon), "--out", str(out), "--remove", "1:coat", "--spp", "1",
                 "--swap", "2:pants=long-pants"]) == 0
    report = json.loads((out / "edit.json").read_text())
    assert [r["changed_layers"] for r in report["edits"]] == [["coat"], ["pants"]]
    for name in ("person1.glb", "person2.glb", "render.png"):
        assert (out / name).stat().st_size > 0
    gltf = pygltflib.GLTF2().load(str(out / "person2.glb"))
    assert [m.name for m in gltf.meshes] == ["body", "upper", "pants"]
    assert gltf.skins and all(len(s.joints) == 24 for s in gltf.skins)
    again = editing.load_reconstruction(out)
    assert sorted(again.people[1].layers) == ["body", "pants", "upper"]
    assert [e["edit"] for e in again.history] == ["remove", "swap"]
    assert main([str(recon), "--out", str(tmp_path / "bad"), "--remove", "1:skirt"]) == 2
    assert "no garment layer 'skirt'" in capsys.readouterr().err
    assert main([str(tmp_path), "--out", str(tmp_path / "bad")]) == 2
    assert "not a reconstruction" in capsys.readouterr().err


def test_a_garment_swapped_in_takes_the_colours_of_the_one_it_replaces(model, recon, tmp_path):
    scene = editing.load_reconstruction(recon)
    upper = scene.people[1].layers["upper"][0]
    scene.people[1].colors["upper"] = np.tile(np.array([[200, 20, 20]], np.uint8),
                                              (len(upper), 1))
    editing.save_reconstruction(scene, tmp_path)
    scene = editing.load_reconstruction(tmp_path)  # the colours round-trip through the npz
    assert (scene.people[1].colors["upper"] == [200, 20, 20]).all()
    editing.put_garment(model, scene, 1, "upper",
                        editing.code_record(model.prototype("long-sleeves"), "upper"))
    colors = scene.people[1].colors["upper"]
    assert colors.shape == scene.people[1].layers["upper"][0].shape
    assert (colors == [200, 20, 20]).all()
    assert "coat" not in scene.people[1].colors  # it had none, and gets none
    editing.remove_garment(scene, 1, "upper")
    assert "upper" not in scene.people[1].colors
