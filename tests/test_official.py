"""Official SMPLicit checkpoints and cluster files on SMPL: loading, conventions, meshing,
safety, and the pipeline switch ``garments.model=official``."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from smplicit.body import BodyConfig, build_body_model
from smplicit.body.base import canonical_pose
from smplicit.core.model import GarmentModelConfig, SMPLicit, build_garment_model
from smplicit.core.network import DecoderConfig, GarmentDecoder, official_state_dict_shapes
from smplicit.core.official import OFFICIAL_CLUSTERS, load_cluster_indices
from smplicit.formats.safe_pickle import UnsafePickleError

SLAB_MM = 20.0  # the hand-made checkpoints output distance-to-a-plane minus this


def _slab_decoder(cluster: str) -> GarmentDecoder:
    """A decoder in the official layout that computes, in network units (10 per metre),
    ``10 * (|p_y - mean_k v_k,y| - SLAB_MM mm)``: a 40 mm slab around the horizontal plane
    through the mean height of the cluster vertices. Every other unit is switched off by a
    zero weight_g (weight_v stays random: a zero weight_v would divide by zero)."""
    torch.manual_seed(0)
    net = GarmentDecoder(DecoderConfig.preset(cluster))
    k = net.cfg.num_clusters
    with torch.no_grad():
        for layer in (net.fc0_cloth, net.fc1_cloth, net.fc0_query, net.fc1_query, net.fc0,
                      net.fc1, net.fc2, net.fc3, net.fc4):
            layer.weight_g.zero_()
            layer.bias.zero_()

        def route(layer, rows_cols_values):
            for row, col, value in rows_cols_values:
                layer.weight_v[row].zero_()
                layer.weight_v[row].view(-1)[col] = value
                layer.weight_g[row] = abs(value)

        # fc0_query: channel 0 = mean_k (p_y - v_k,y), channel 1 = its negative.
        ys = torch.arange(k) * 3 + 1
        for row, sign in ((0, 1.0), (1, -1.0)):
            net.fc0_query.weight_v[row].zero_()
            net.fc0_query.weight_v[row, ys, 0] = sign / k
            net.fc0_query.weight_g[row] = net.fc0_query.weight_v[row].norm()
        route(net.fc1_query, [(0, 0, 1.0), (1, 1, 1.0)])
        route(net.fc0, [(0, 128, 1.0), (1, 129, 1.0)])  # the point features follow 128 style
        for layer in (net.fc1, net.fc2, net.fc3):
            route(layer, [(0, 0, 1.0), (1, 1, 1.0)])
        net.fc4.weight_v[0].zero_()
        net.fc4.weight_v[0, :2, 0] = 10.0
        net.fc4.weight_g[0] = net.fc4.weight_v[0].norm()
        net.fc4.bias[0] = -10.0 * SLAB_MM / 1000
    return net


@pytest.fixture(scope="module")
def official_files(tmp_path_factory):
    """checkpoints/ and clusters/ as the official repository lays them out, with cluster
    files in the three layouts seen in the wild (dict, object array indexed by K, plain)."""
    root = tmp_path_factory.mktemp("official")
    ckpt, clusters = root / "checkpoints", root / "clusters"
    ckpt.mkdir()
    clusters.mkdir()
    rng = np.random.default_rng(0)
    for cluster, official in OFFICIAL_CLUSTERS.items():
        torch.save(_slab_decoder(cluster).state_dict(), ckpt / official.checkpoint)
    idx500 = np.sort(rng.choice(6890, 500, replace=False))
    np.save(clusters / "indexs_clusters_tshirt_smpl.npy", {500: idx500}, allow_pickle=True)
    by_count = np.empty(501, dtype=object)
    by_count[500] = np.sort(rng.choice(6890, 500, replace=False))
    np.save(clusters / "clusters_lowerbody.npy", by_count, allow_pickle=True)
    np.save(clusters / "clusters_hairs.npy", {500: idx500[::-1].copy(), 100: idx500[:100]},
            allow_pickle=True)
    np.save(clusters / "clusters_shoes.npy", np.sort(rng.choice(6890, 100, replace=False)))
    return ckpt, clusters


@pytest.fixture(scope="module")
def smpl(synthetic_smpl_path):
    return build_body_model(BodyConfig(model="smpl", smpl_path=str(synthetic_smpl_path)))


def test_hand_made_checkpoints_have_the_official_keys(official_files):
    ckpt, _ = official_files
    for cluster, official in OFFICIAL_CLUSTERS.items():
        state = torch.load(ckpt / official.checkpoint, weights_only=True)
        expected = official_state_dict_shapes(DecoderConfig.preset(cluster))
        assert {k: tuple(v.shape) for k, v in state.items()} == expected


def test_official_model_conventions(official_files, smpl):
    ckpt, clusters = official_files
    model = SMPLicit(smpl, ckpt, official=True)  # clusters/ beside checkpoints/ by default
    assert model.clusters_dir == clusters
    assert model.available() == ["hair", "pants", "shoes", "skirt", "upper"]
    shape = torch.zeros(1, 10)
    for cluster, official in OFFICIAL_CLUSTERS.items():
        lo, hi = model.box(cluster, shape)
        assert lo.tolist() == pytest.approx(official.box_min)
        assert hi.tolist() == pytest.approx(official.box_max)
        assert model.mesh_iso_mm(cluster, shape) == pytest.approx(-official.threshold)
    # P_beta: the file's vertices of the zero-pose SMPL (upper) / the A*-pose SMPL (pants).
    idx = load_cluster_indices(clusters / "indexs_clusters_tshirt_smpl.npy", 500, 6890)
    t_pose = smpl(shape).vertices[0]
    assert torch.equal(model.cluster_verts("upper", shape)[0], t_pose[idx])
    a_pose = canonical_pose("a")
    assert a_pose[0, 1, 2] == pytest.approx(0.04) and a_pose[0, 2, 2] == pytest.approx(-0.04)
    idx = load_cluster_indices(clusters / "clusters_lowerbody.npy", 500, 6890)
    assert torch.allclose(model.cluster_verts("pants", shape)[0],
                          smpl(shape, a_pose).vertices[0][idx])
    assert model.mean_code("upper").z_style.abs().sum() == 0  # fits start from zero codes
    with pytest.raises(ValueError, match="no latent statistics"):
        model.sample("upper")


def test_official_meshing_follows_the_level_and_box(official_files, smpl):
    ckpt, _ = official_files
    model = SMPLicit(smpl, ckpt, official=True)
    shape = torch.zeros(1, 10)
    for cluster in ("upper", "pants"):
        plane_y = float(model.cluster_verts(cluster, shape)[0, :, 1].mean())
        code = model.mean_code(cluster)
        mesh = model.mesh_canonical(code, shape, resolution=64)
        assert len(mesh.vertices) > 100, cluster
        # Marching cubes of a linear field at the official level: both sheets of the slab,
        # within the official box.
        offset_mm = np.abs(np.abs(mesh.vertices[:, 1] - plane_y) * 1000 - SLAB_MM)
        assert offset_mm.max() < 0.2 + -OFFICIAL_CLUSTERS[cluster].threshold, cluster
        lo, hi = (np.array(b) for b in (OFFICIAL_CLUSTERS[cluster].box_min,
                                        OFFICIAL_CLUSTERS[cluster].box_max))
        assert np.all(mesh.vertices >= lo - 1e-4) and np.all(mesh.vertices <= hi + 1e-4)
        assert np.ptp(mesh.vertices[:, 0]) > 0.9 * (hi - lo)[0]


def test_cluster_files_are_checked(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    evil = np.empty(1, dtype=object)
    evil[0] = Evil()
    np.save(tmp_path / "evil.npy", evil, allow_pickle=True)
    # print itself, whichever module provides it (an imported ray replaces builtins.print)
    with pytest.raises(UnsafePickleError, match=r"refusing to unpickle \S*print"):
        load_cluster_indices(tmp_path / "evil.npy", 500, 6890)
    np.save(tmp_path / "short.npy", {500: np.arange(499)}, allow_pickle=True)
    with pytest.raises(ValueError, match=r"short.npy: expected 500 integer vertex indices"):
        load_cluster_indices(tmp_path / "short.npy", 500, 6890)
    np.save(tmp_path / "anny.npy", {500: np.arange(13000, 13500)}, allow_pickle=True)
    with pytest.raises(ValueError, match="use body.model=smpl"):
        load_cluster_indices(tmp_path / "anny.npy", 500, 6890)
    with pytest.raises(ValueError, match="no entry for 500"):
        np.save(tmp_path / "other.npy", {100: np.arange(100)}, allow_pickle=True)
        load_cluster_indices(tmp_path / "other.npy", 500, 6890)
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match="junk.npy: not a .npy file"):
        load_cluster_indices(tmp_path / "junk.npy", 500, 6890)


def test_official_needs_smpl_and_matching_checkpoints(official_files, anny_body, smpl,
                                                      tmp_path):
    ckpt, clusters = official_files
    with pytest.raises(ValueError, match="use body.model=smpl"):
        SMPLicit(anny_body, ckpt, official=True)
    bad = tmp_path / "checkpoints"
    bad.mkdir()
    state = _slab_decoder("upper").state_dict()
    state.pop("fc4.bias")
    torch.save(state, bad / "upperclothes.pth")
    (bad / "pants.pth").write_bytes(pickle.dumps({"x": 1}) + b"junk")
    model = SMPLicit(smpl, bad, official=True, clusters_dir=clusters)
    with pytest.raises(ValueError, match="upperclothes.pth: does not match the official upper"):
        model.cluster("upper")
    with pytest.raises(ValueError, match="pants.pth: not a checkpoint"):
        model.cluster("pants")
    with pytest.raises(ValueError, match="garments.model must be"):
        GarmentModelConfig(model="offical")
    cfg = GarmentModelConfig(model="official", weights_dir=str(ckpt))
    assert build_garment_model(smpl, cfg).available() == ["hair", "pants", "shoes", "skirt",
                                                           "upper"]


@pytest.mark.slow
def test_pipeline_runs_with_smpl_and_official_checkpoints(official_files, smpl,
                                                          synthetic_smpl_path, anny_body,
                                                          tmp_path):
    """The original layout (FrankMocap pickles of SMPL bodies) with body.model=smpl and
    garments.model=official: FrankMocap's parameters are used as they are, every garment
    goes through the official checkpoints, and the parameters record which files."""
    import json

    from conftest import FAST

    import run_pipeline
    from smplicit.synth.original_layout import write_original_layout
    from smplicit.synth.scenes import SceneConfig, generate_scene, write_scene

    ckpt, _ = official_files
    native, original = tmp_path / "native", tmp_path / "original"
    cfg = SceneConfig(width=160, height=120, max_people=2, max_garments=2, spp=1)
    write_scene(generate_scene("smpl_0", 3, cfg, anny_body), native, gt_meshes=False)
    est_path = native / "body_estimates" / "smpl_0.json"
    estimates = json.loads(est_path.read_text())
    for person in estimates["people"]:  # the same poses, on the SMPL body
        person.update(body_model="smpl", shape=[0.0] * 10)
    est_path.write_text(json.dumps(estimates))
    write_original_layout(native, original, smpl)
    out = tmp_path / "out"
    code = run_pipeline.main([
        "--images", str(original / "images"), "--out", str(out), "--no-progress", *FAST,
        "body.model=smpl", f"body.smpl_path={synthetic_smpl_path}", "garments.model=official",
        f"garments.weights_dir={ckpt}"])
    assert code == 0
    bodies = json.loads((out / "smpl_0/body_registration/estimated_bodies.json").read_text())
    assert {p["body_model"] for p in bodies["people"]} == {"smpl"}
    assert all(p["registration"]["method"].startswith("smpl parameters") for p in
               bodies["people"])
    params = json.loads((out / "smpl_0/mesh_layers/parameters.json").read_text())
    assert params["meshing"]["garments"]["model"] == "official"
    fitted = {g["cluster"] for p in params["people"] for g in p["garments"]}
    assert fitted and set(params["weights_sha256"]) == fitted
    assert all(len(h) == 64 for h in params["weights_sha256"].values())


def test_projection_lands_on_the_zero_level(official_files, smpl):
    """``project_to_surface`` on the slab field: points outside move onto |y - y0| = 20 mm
    (Newton on a distance converges in one step), steps are clipped, points inside stay."""
    from smplicit.core.model import project_to_surface

    ckpt, _ = official_files
    model = SMPLicit(smpl, ckpt, official=True)
    shape = torch.zeros(1, 10)
    code = model.mean_code("upper")
    folded = model.folded([code], shape)
    y0 = float(model.cluster_verts("upper", shape)[0, :, 1].mean())
    points = np.array([[0.1, y0 + 0.025, 0.0], [-0.2, y0 - 0.030, 0.1], [0.0, y0 + 0.010, 0.0],
                       [0.0, y0 + 0.2, 0.0]], np.float32)
    moved = project_to_surface(folded, points, max_step=0.02)
    assert moved[:2, 1] - y0 == pytest.approx([0.020, -0.020], abs=1e-5)
    assert np.allclose(moved[:, [0, 2]], points[:, [0, 2]], atol=1e-6)  # along the gradient
    assert moved[2, 1] == pytest.approx(points[2, 1])  # inside the slab: field < 0, no step
    assert moved[3, 1] - y0 == pytest.approx(0.2 - 2 * 0.02, abs=1e-5)  # two clipped steps
    # project_shell: a sheet 16 mm outside each face of the slab, its normals pointing away
    # (as marching cubes winds a shell), at iso 5 mm: the first step goes 5 mm against the
    # normals, the field step is clipped at 10 mm, so it stops 1 mm short of the face (6 mm
    # without the first step, 11 mm with it the wrong way).
    from smplicit.core.model import project_shell

    xs = np.linspace(-0.05, 0.05, 4, dtype=np.float32)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)  # (16, 2) x, z
    quads = [(i * 4 + j, i * 4 + j + 1, (i + 1) * 4 + j + 1, (i + 1) * 4 + j)
             for i in range(3) for j in range(3)]
    faces = np.array([f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))], np.int64)
    for side in (1, -1):
        sheet = np.insert(grid, 1, y0 + side * 0.036, axis=1).astype(np.float32)
        wound = faces if np.cross(sheet[faces[0, 1]] - sheet[faces[0, 0]],
                                  sheet[faces[0, 2]] - sheet[faces[0, 0]])[1] * side > 0 \
            else faces[:, ::-1].copy()  # normals away from the slab, as marching cubes winds
        moved = project_shell(folded, sheet, wound, iso_mm=5.0)
        assert moved[:, 1] - y0 == pytest.approx(np.full(16, side * 0.021), abs=1e-5)
        assert np.allclose(moved[:, [0, 2]], sheet[:, [0, 2]], atol=1e-6)
