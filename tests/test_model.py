"""The user-facing SMPLicit model on small exported random weights: UDF, latent tools,
prototypes, weight-file errors, reconstruction (posed body, mirrored right shoe)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import assert_close

from smplicit.core.clusters import cluster_box, get_spec
from smplicit.core.model import SMPLicit
from smplicit.core.network import UDF_UNITS_PER_METRE
from smplicit.core.udf_eval import udf_literal
from smplicit.training.cluster import ClusterModel, TrainConfig, export_weights, latent_summary

pytestmark = pytest.mark.usefixtures("one_thread")


N_CODES = 8  # "training garments" behind the latent statistics


def _random_cluster(cluster: str, seed: int) -> tuple[ClusterModel, dict]:
    """A random decoder whose output varies over space (He-scaled rows, random biases, as in
    test_network.make_case), and latent statistics of random codes."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = ClusterModel(cluster)
    with torch.no_grad():
        for name, p in model.decoder.named_parameters():
            if name.endswith("weight_g"):
                p.fill_(2.0**0.5)
            elif name.endswith("bias"):
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))
    codes = 0.3 * torch.randn(N_CODES, model.spec.decoder.n_z_style, generator=gen)
    rng = np.random.default_rng(seed)
    data = SimpleNamespace(occlusion=rng.random((N_CODES, 2, 32, 32)).astype(np.float32))
    return model, latent_summary(model, data, codes)


def _shift_to_surface(model: ClusterModel, latents: dict, body) -> None:
    """Move fc4's bias so that the mean code's field crosses the iso level in the middle of
    the cluster box on the average body: the random field then meshes to a surface."""
    spec = model.spec
    shape = body.default_shape(1)
    with torch.no_grad():
        canon = body.canonical(shape, spec.canonical_pose).vertices[0]
        lo, hi = cluster_box(spec, canon, body.region_mask(spec.box_region))
        idx = body.vertex_clusters(spec.encode_region, spec.num_clusters)
        grid = torch.stack(torch.meshgrid(*[torch.linspace(float(a), float(b), 12)
                                            for a, b in zip(lo, hi)], indexing="ij"), -1)
        z_cut = latents.get("z_cut_mean")
        values = model.udf(canon[idx][None], None if z_cut is None else z_cut[None],
                           latents["z_style_mean"][None], grid.reshape(1, -1, 3))
        iso = spec.iso_mm / 1000 * UDF_UNITS_PER_METRE
        model.decoder.fc4.bias -= values.median() - iso


@pytest.fixture(scope="module")
def weights_dir(tmp_path_factory, anny_body):
    folder = tmp_path_factory.mktemp("weights")
    for cluster, seed in (("upper", 0), ("shoes", 1)):
        model, latents = _random_cluster(cluster, seed)
        if cluster == "shoes":
            _shift_to_surface(model, latents, anny_body)
        zc = latents.get("z_cut_mean")
        mean = {"z_cut": None if zc is None else zc.tolist(),
                "z_style": latents["z_style_mean"].tolist()}
        names = ("t-shirt", "top") if cluster == "upper" else ("shoe",)
        export_weights(model, latents, {n: mean for n in names}, [],
                       TrainConfig(cluster=cluster), folder / f"{cluster}.pt")
    torch.save({"step": 0}, folder / "checkpoint.pt")  # a stray file that is no cluster
    return folder


@pytest.fixture(scope="module")
def model(weights_dir, anny_body):
    return SMPLicit(anny_body, weights_dir=weights_dir)


def test_available_and_prototype_names(model, weights_dir):
    assert (weights_dir / "checkpoint.pt").exists()  # not a cluster: ignored
    assert model.available() == ["shoes", "upper"]
    assert set(model.prototype_names()) == {"t-shirt", "top", "shoe"}
    code = model.prototype("t-shirt")
    assert code.cluster == "upper" and code.z_cut.shape == (6,) and code.z_style.shape == (12,)
    assert model.prototype("shoe").z_cut is None


def test_forward_is_differentiable_in_z_and_returns_metres(model, anny_body):
    gen = torch.Generator().manual_seed(0)
    shape = anny_body.default_shape(2)
    z_cut = torch.randn(2, 6, generator=gen).requires_grad_(True)
    z_style = torch.randn(2, 12, generator=gen).requires_grad_(True)
    points = torch.rand(2, 50, 3, generator=gen) - 0.5
    d = model.forward("upper", z_cut, z_style, points, shape)
    assert d.shape == (2, 50) and d.dtype == torch.float32
    d.sum().backward()
    for z in (z_cut, z_style):
        assert z.grad is not None and torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0
    # Metres: the literal decoder's network units divided by UDF_UNITS_PER_METRE.
    w = model.cluster("upper")
    with torch.no_grad():
        units = udf_literal(w.decoder, points, model.cluster_verts("upper", shape),
                            z_cut, z_style)
    assert_close(d.detach(), units / UDF_UNITS_PER_METRE, atol=1e-6)


def test_sample_interpolate_and_pca_edit_shapes(model):
    gen = torch.Generator().manual_seed(0)
    a, b = model.sample("upper", generator=gen), model.sample("upper", generator=gen)
    assert a.z_cut.shape == (6,) and a.z_style.shape == (12,)
    assert not torch.equal(a.z_style, b.z_style)
    shoe = model.sample("shoes", generator=gen)
    assert shoe.z_cut is None and shoe.z_style.shape == (4,)
    mid = SMPLicit.interpolate(a, b, 0.5)
    assert_close(mid.z_cut, 0.5 * (a.z_cut + b.z_cut), atol=1e-7)
    assert_close(SMPLicit.interpolate(a, b, 0.0).z_style, a.z_style, atol=0.0)
    with pytest.raises(ValueError, match="cannot interpolate"):
        SMPLicit.interpolate(a, shoe, 0.5)
    lat = model.cluster("upper").latents
    edited = model.pca_edit(a, 1, 2.0)
    assert edited.z_cut.shape == (6,) and torch.equal(edited.z_style, a.z_style)
    step = edited.z_cut - a.z_cut  # 2 std along the unit direction pc1
    assert_close(step @ lat["z_cut_pca"][1], 2.0 * lat["z_cut_pca_var"][1].sqrt(), atol=1e-5)
    with pytest.raises(ValueError, match="no z_cut"):
        model.pca_edit(shoe, 0, 1.0)


def test_unknown_prototype_is_a_key_error_listing_the_names(model):
    with pytest.raises(KeyError) as info:
        model.prototype("ball-gown")
    message = str(info.value)
    assert "ball-gown" in message and "t-shirt" in message and "shoe" in message


def test_corrupted_or_missing_weights_name_the_file(tmp_path, anny_body, weights_dir):
    bad = tmp_path / "upper.pt"
    bad.write_bytes(b"this is not a torch file")
    with pytest.raises(ValueError, match=str(bad)):
        SMPLicit(anny_body, weights_dir=tmp_path).cluster("upper")
    torch.save({"format": "something-else/0"}, tmp_path / "pants.pt")
    with pytest.raises(ValueError, match="pants.pt"):
        SMPLicit(anny_body, weights_dir=tmp_path).cluster("pants")
    with pytest.raises(FileNotFoundError, match="skirt.pt"):
        SMPLicit(anny_body, weights_dir=tmp_path).cluster("skirt")
    truncated = tmp_path / "t" / "shoes.pt"
    truncated.parent.mkdir()
    truncated.write_bytes((weights_dir / "shoes.pt").read_bytes()[:2000])
    with pytest.raises(ValueError, match="shoes.pt"):
        SMPLicit(anny_body, weights_dir=truncated.parent).cluster("shoes")


def test_reconstruct_shoes_gives_a_mirrored_right_shoe(model, anny_body):
    shape = anny_body.default_shape(1)
    rec = model.reconstruct([model.prototype("shoe")], shape, resolution=32)
    assert [g.name for g in rec.garments] == ["shoe", "shoe-right"]
    left, right = rec.garments
    assert len(left.faces) > 0 and len(right.faces) == len(left.faces)
    # Zero pose: posing is the identity, so the right shoe is the left one mirrored in x.
    assert_close(right.vertices, left.vertices * np.array([-1, 1, 1], np.float32), atol=1e-5)
    assert np.array_equal(right.faces, left.faces[:, ::-1])
    assert left.vertices[:, 0].mean() > 0 > right.vertices[:, 0].mean()  # +x = body's left


def test_reconstruct_poses_body_and_garments(model, anny_body):
    from smplicit.synth.poses import sample_pose

    shape = anny_body.default_shape(1)
    pose = sample_pose(np.random.default_rng(3), arm_style="down", leg_style="walk")
    transl = torch.tensor([[0.3, 0.0, 2.0]])
    rec = model.reconstruct([model.prototype("shoe")], shape, pose, transl, resolution=32)
    with torch.no_grad():
        expected = anny_body(shape, pose, transl)
    assert_close(rec.body.vertices, expected.vertices, atol=1e-6)
    foot = get_spec("shoes").box_region
    posed_verts = rec.body.vertices[0].numpy()
    for garment, part in zip(rec.garments, ("left_foot", "right_foot")):
        assert garment.name.startswith("shoe")
        foot_centre = posed_verts[anny_body.region_mask(part).numpy()].mean(0)
        assert np.linalg.norm(garment.vertices.mean(0) - foot_centre) < 0.12, (garment.name,
                                                                              foot)


def test_generate_writes_a_layered_glb(model, anny_body, tmp_path):
    import trimesh

    from smplicit.editing.outfit import assign_layers, generate, make_pose, parse_shape, write_glb

    shape = parse_shape("gender=0.2,height=0.7", anny_body)
    assert shape.shape == (1, 6) and shape[0, 0] == 0.2 and shape[0, 4] == 0.7
    with pytest.raises(ValueError, match="gender, age"):
        parse_shape("sex=1", anny_body)
    with pytest.raises(ValueError, match="known: "):
        generate(model, ["ball-gown"], shape, make_pose("t"))
    tshirt, top = model.prototype("t-shirt"), model.prototype("top")
    assert assign_layers([tshirt, top]) == ["upper", "coat"]
    with pytest.raises(ValueError, match="one per layer"):
        assign_layers([tshirt, top, tshirt])

    outfit = generate(model, ["shoe"], shape, make_pose("walk", seed=1), resolution=32)
    assert list(outfit.layers) == ["body", "shoes"] and outfit.garment_layer == {"shoe": "shoes"}
    path = tmp_path / "outfit.glb"
    write_glb(outfit, path)
    scene = trimesh.load(path)
    assert set(scene.geometry) == {"body", "shoes"}
    shoes = scene.geometry["shoes"]
    assert len(shoes.faces) == len(outfit.layers["shoes"][1])  # both shoes in one node
    assert shoes.vertices[:, 0].min() < 0 < shoes.vertices[:, 0].max()


def test_evaluation_meshing_matches_mesh_canonical(model, anny_body):
    """mesh_checks.mesh_raw + mesh_checks.delivered_mesh is exactly SMPLicit.mesh_canonical."""
    from smplicit.evaluation.mesh_checks import delivered_mesh, largest_component_fraction, mesh_raw

    shape = anny_body.default_shape(1)
    code = model.prototype("shoe")
    v, f = mesh_raw(model, code, shape, 32)
    delivered = model.mesh_canonical(code, shape, resolution=32)
    v2, f2 = delivered_mesh(model, "shoes", shape, 32, v, f)
    assert len(f2) > 0
    assert np.array_equal(f2, delivered.faces)
    # The projection runs on another number of vertices (raw keeps the small components),
    # so its float32 sums may round differently in the last bit.
    assert np.allclose(v2, delivered.vertices, rtol=0, atol=1e-6)
    n, frac = largest_component_fraction(f, len(v))
    assert n >= 1 and 0 < frac <= 1


@pytest.mark.parametrize("cluster", ["shoes", "upper"])
def test_evaluate_cluster_runs_end_to_end_on_tiny_weights(model, cluster, tmp_path):
    import json

    from smplicit.evaluation.cluster import evaluate_cluster
    from smplicit.evaluation.config import EvalConfig
    from smplicit.evaluation.json_io import write_json
    from smplicit.evaluation.table import format_table

    cfg = EvalConfig(cluster=cluster, n_garments=1, fit_steps=3, resolutions=(32,),
                     n_samples=2, sample_resolution=32, pca_steps=(-1.0, 1.0),
                     pca_components=1, chamfer_samples=500)
    result = evaluate_cluster(cfg, model=model, log=lambda *_: None)
    assert len(result.reconstruction) == 1 and result.reconstruction[0].resolution == 32
    assert result.validity.n == 2 and 0.0 <= result.validity.valid_fraction <= 1.0
    assert len(result.directions) == (0 if cluster == "shoes" else 1)
    assert {"fit_seconds", "total_seconds"} <= set(result.timing)
    assert cluster in format_table([result])
    write_json(tmp_path / "eval.json", {"clusters": [result]})
    data = json.loads((tmp_path / "eval.json").read_text())  # NaN written as null
    assert data["clusters"][0]["cluster"] == cluster


def _two_sheets_and_a_blob(inner_subdivisions: int, outer_subdivisions: int = 3):
    """The two sheets of a closed 3 mm shell (spheres of 10 and 9.4 cm) and a far blob:
    (V, 3), (F, 3) and the face count of each part, in that order."""
    import trimesh

    outer = trimesh.creation.icosphere(outer_subdivisions, radius=0.10)
    inner = trimesh.creation.icosphere(inner_subdivisions, radius=0.094)
    blob = trimesh.creation.icosphere(1, radius=0.02)
    blob.apply_translation([0.5, 0.0, 0.0])
    mesh = trimesh.util.concatenate([outer, inner, blob])
    counts = [len(m.faces) for m in (outer, inner, blob)]
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), counts


def test_shell_fraction_joins_nested_sheets_but_not_far_blobs():
    from smplicit.evaluation.mesh_checks import largest_component_fraction, shell_fraction

    v, f, (n_outer, n_inner, _) = _two_sheets_and_a_blob(inner_subdivisions=3)
    n, largest = largest_component_fraction(f, len(v))
    assert n == 3 and largest < 0.5
    expected = (n_outer + n_inner) / len(f)
    assert shell_fraction(v, f, gap=0.01) == pytest.approx(expected)
    assert shell_fraction(v, f, gap=0.001) == pytest.approx(largest)


@pytest.mark.parametrize("inner, outer", [(2, 3), (4, 5)])  # (4, 5): 2562 inner vertices,
def test_nested_sheets_are_dropped_and_far_components_kept(inner, outer):  # probed 1 in 5
    from smplicit.core.meshing import drop_nested_sheets

    v, f, (n_outer, _, n_blob) = _two_sheets_and_a_blob(inner, outer)
    v2, f2 = drop_nested_sheets(v, f, gap=0.01)
    assert len(f2) == n_outer + n_blob  # the inner sheet went, the blob not
    assert np.linalg.norm(v2, axis=1).max() > 0.5  # the blob's vertices are still referenced
    assert set(np.unique(f2)) == set(range(len(v2)))
    radii = np.linalg.norm(v2[np.unique(f2[:n_outer])], axis=1)
    assert np.allclose(radii, 0.10, atol=1e-6)  # what is left of the sphere is the outer one
    _, f3 = drop_nested_sheets(v, f, gap=0.001)  # sheets 6 mm apart: not within 1 mm
    assert len(f3) == len(f)


def test_held_out_probes_keep_the_garment_and_probe_other_garments(anny_body):
    """Probes leave the held-out garment (its body, its parameters, its mesh) as in a
    probe-free run, and the probe points read the
    distance to it from other garments' surfaces (not ~0, as on itself)."""
    import numpy as np

    from smplicit.core.clusters import get_spec
    from smplicit.evaluation.held_out import held_out_garments
    from smplicit.training.data import SamplingConfig

    spec = get_spec("hair")
    plain = held_out_garments(anny_body, spec, 1, 1000, SamplingConfig(points_per_garment=512))
    cfg = SamplingConfig(points_per_garment=512, probe_fraction=0.25, probe_sigma=1e-4)
    probed = held_out_garments(anny_body, spec, 1, 1000, cfg, probe_garments=2)
    a, b = plain[0], probed[0]
    assert a.params == b.params and np.array_equal(a.vertices, b.vertices)
    assert np.mean(b.udf[-128:] > 0.005) > 0.5  # probe points lie off this garment
