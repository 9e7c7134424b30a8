"""Training of one garment cluster on a tiny procedural set: loss, resume, export, fitting."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import assert_close
from test_network import make_case

from smplicit.core.clusters import get_spec
from smplicit.core.model import SMPLicit
from smplicit.core.network import DecoderConfig, encode_points_literal
from smplicit.core.udf_eval import FoldedDecoder, udf_literal
from smplicit.training.cluster import (
    ClusterModel,
    CodeFitConfig,
    TrainConfig,
    export_weights,
    fit_codes,
    folded_udf,
    latent_summary,
    train,
)
from smplicit.training.data import (
    SamplingConfig,
    body_region_points,
    make_training_set,
    udf_samples,
)

pytestmark = pytest.mark.usefixtures("one_thread")


TINY = TrainConfig(cluster="upper", n_garments=4, steps=30, batch_garments=2,
                   points_per_garment=256, checkpoint_every=10, seed=0)


@pytest.fixture(scope="module")
def tiny_data(anny_body):
    return make_training_set(anny_body, get_spec("upper"), 4, seed=0,
                             cfg=SamplingConfig(points_per_garment=2048), log_every=0)


@pytest.fixture(scope="module")
def trained(tiny_data, tmp_path_factory):
    return train(TINY, tiny_data, tmp_path_factory.mktemp("run"), log_every=1)


def _l1(model, data, index, z_cut, z_style, n_points: int) -> float:
    """Mean |C - D| (network units) over the first n_points samples of training garment
    ``index``."""
    t = lambda name: torch.from_numpy(getattr(data, name)[index : index + 1])
    with torch.no_grad():
        pred = model.udf(t("cluster_verts"), z_cut, z_style, t("points")[:, :n_points])
    return float((pred - t("udf")[:, :n_points]).abs().mean())


def test_tiny_set_shapes(tiny_data):
    assert len(tiny_data) == 4
    assert tiny_data.cluster_verts.shape == (4, 500, 3)
    assert tiny_data.points.shape == (4, 2048, 3) and tiny_data.udf.shape == (4, 2048)
    assert tiny_data.udf.min() >= 0 and tiny_data.udf.max() <= 0.1 + 1e-6


def test_train_decreases_l1(trained):
    history = trained["history"]
    assert [h["step"] for h in history] == list(range(1, 31))
    assert history[-1]["l1_mm"] < 0.8 * history[0]["l1_mm"], history


def test_checkpoint_and_resume_continue_from_saved_step(tiny_data, tmp_path):
    short = TrainConfig(**{**TINY.__dict__, "steps": 8, "checkpoint_every": 4})
    first = train(short, tiny_data, tmp_path, log_every=2)
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert ckpt["step"] == 8
    saved = {k: v.clone() for k, v in first["model"].state_dict().items()}

    # Resuming at the saved step runs nothing and gives back the saved state exactly.
    same = train(short, tiny_data, tmp_path, resume=True, log_every=2)
    for k, v in same["model"].state_dict().items():
        assert torch.equal(v, saved[k]), k
    assert torch.equal(same["codes"], first["codes"])

    # Resuming with more steps continues after step 8 with the saved history in front.
    longer = TrainConfig(**{**short.__dict__, "steps": 12})
    more = train(longer, tiny_data, tmp_path, resume=True, log_every=2)
    assert [h["step"] for h in more["history"]] == [2, 4, 6, 8, 10, 12]
    assert more["history"][:4] == first["history"]
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=True)["step"] == 12


def test_training_leaves_no_subnormal_weight(tiny_data, tmp_path):
    """Subnormal weights make x86 matmuls several times slower; a step zeroes them."""
    short = TrainConfig(**{**TINY.__dict__, "steps": 2, "checkpoint_every": 1})
    train(short, tiny_data, tmp_path, log_every=1)
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    ckpt["model"]["decoder.fc2.weight_v"][:, :50] = 1e-40
    torch.save(ckpt, tmp_path / "checkpoint.pt")
    longer = TrainConfig(**{**short.__dict__, "steps": 3})
    model = train(longer, tiny_data, tmp_path, resume=True, log_every=1)["model"]
    tiny = torch.finfo(torch.float32).tiny
    for name, p in model.named_parameters():
        assert not ((p != 0) & (p.abs() < tiny)).any(), name


def test_export_loads_weights_only_and_reproduces_the_model(trained, tiny_data, tmp_path,
                                                            anny_body):
    model = trained["model"]
    latents = latent_summary(model, tiny_data, trained["codes"])
    protos = {"tiny-shirt": {"z_cut": latents["z_cut_mean"].tolist(),
                             "z_style": latents["z_style_mean"].tolist()}}
    path = tmp_path / "upper.pt"
    export_weights(model, latents, protos, trained["history"], TINY, path)
    payload = torch.load(path, weights_only=True)  # plain tensors and strings only
    assert payload["format"] == "smplicit-cluster-weights/1" and payload["cluster"] == "upper"

    weights = SMPLicit(anny_body, weights_dir=tmp_path).cluster("upper")
    assert set(weights.prototypes) == {"tiny-shirt"}
    gen = torch.Generator().manual_seed(3)
    cverts = torch.from_numpy(tiny_data.cluster_verts[:2])
    pts = torch.from_numpy(tiny_data.points[:2, :300])
    z_cut, z_style = torch.randn(2, 6, generator=gen), torch.randn(2, 12, generator=gen)
    with torch.no_grad():
        expected = udf_literal(model.decoder, pts, cverts, z_cut, z_style)
        got = udf_literal(weights.decoder, pts, cverts, z_cut, z_style)
        u = torch.from_numpy(tiny_data.occlusion[:2])
        assert torch.equal(weights.cut_encoder(u), model.cut_encoder(u))
    assert torch.equal(got, expected)
    for k in ("z_style_mean", "z_style_std", "z_cut_mean", "z_cut_std", "z_cut_pca"):
        assert torch.equal(weights.latents[k], latents[k]), k


@pytest.mark.parametrize("cfg", [DecoderConfig(6, 12, 500), DecoderConfig(0, 4, 100)])
def test_folded_udf_matches_literal_decoder(cfg):
    case = make_case(cfg, batch=2, n_points=96, seed=5)
    z_style = case.z_style.clone().requires_grad_(True)
    z_cut = case.z_cut.clone().requires_grad_(True) if cfg.n_z_cut else None
    got = folded_udf(FoldedDecoder.from_network(case.net, case.cluster_verts, z_cut, z_style),
                     case.points)
    query = encode_points_literal(case.points, case.cluster_verts)
    expected = case.net(z_cut, z_style, query)[:, 0]
    assert got.shape == (2, 96)
    assert_close(got, expected, atol=1e-5)
    # Gradients w.r.t. the codes agree too.
    (g_fold,) = torch.autograd.grad(got.sum(), z_style)
    (g_lit,) = torch.autograd.grad(expected.sum(), z_style)
    assert_close(g_fold, g_lit, atol=1e-4, rtol=1e-4)


def test_fit_codes_lowers_the_loss_on_a_training_garment(trained, tiny_data):
    model = trained["model"]
    t = lambda name: torch.from_numpy(getattr(tiny_data, name)[:1])
    n = 512  # fitted on 512 of the garment's samples (the cost of a step), scored on them
    before = _l1(model, tiny_data, 0, torch.zeros(1, 6), torch.zeros(1, 12), n)
    z_cut, z_style = fit_codes(model, t("cluster_verts"), t("points")[:, :n], t("udf")[:, :n],
                               cfg=CodeFitConfig(steps=25))
    after = _l1(model, tiny_data, 0, z_cut, z_style, n)
    assert z_cut.shape == (1, 6) and z_style.shape == (1, 12)
    assert after < before, (before, after)
    assert all(p.requires_grad for p in model.parameters())  # unfrozen again


def test_fit_codes_recovers_a_code_the_model_itself_drew(trained, tiny_data):
    """Targets made by the decoder at a known z*: fitting from zero must close much of the gap."""
    model = trained["model"]
    gen = torch.Generator().manual_seed(7)
    cverts = torch.from_numpy(tiny_data.cluster_verts[:1])
    pts = torch.from_numpy(tiny_data.points[:1, :512])
    z_cut_true, z_style_true = torch.randn(1, 6, generator=gen), torch.randn(1, 12, generator=gen)
    with torch.no_grad():
        target = model.udf(cverts, z_cut_true, z_style_true, pts)
        before = float((model.udf(cverts, torch.zeros(1, 6), torch.zeros(1, 12), pts)
                        - target).abs().mean())
    z_cut, z_style = fit_codes(model, cverts, pts, target,
                               cfg=CodeFitConfig(steps=25, lr=5e-2, lambda_z=0.0))
    with torch.no_grad():
        after = float((model.udf(cverts, z_cut, z_style, pts) - target).abs().mean())
    assert after < 0.7 * before, (before, after)


def test_cluster_model_has_no_cut_encoder_for_shoes():
    model = ClusterModel("shoes")
    assert model.cut_encoder is None and model.z_cut(torch.zeros(1, 2, 32, 32)) is None


def test_body_samples_are_opt_in_and_lie_around_the_body(anny_body):
    """body_fraction = 0 draws exactly the original samples; > 0 puts that share of the points
    within a few sigma of the cluster region's body vertices, with their true distance."""
    import numpy as np

    spec = get_spec("upper")
    shape = anny_body.default_shape(1)
    region = body_region_points(anny_body, spec, shape)
    # A small sheet in front of the chest stands in for a garment.
    v = np.array([[-0.1, 0.0, 0.2], [0.1, 0.0, 0.2], [0.0, 0.2, 0.2]], np.float32)
    f = np.array([[0, 1, 2]])
    lo, hi = region.min(0), region.max(0)
    base = SamplingConfig(points_per_garment=1000)
    a = udf_samples(v, f, (lo, hi), base, np.random.default_rng(0))
    b = udf_samples(v, f, (lo, hi), base, np.random.default_rng(0), body_points=region)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    with_body = SamplingConfig(points_per_garment=1000, body_fraction=0.25)
    pts, d = udf_samples(v, f, (lo, hi), with_body, np.random.default_rng(0), body_points=region)
    assert pts.shape == (1000, 3) and d.shape == (1000,)
    from scipy.spatial import cKDTree

    near_body = cKDTree(region).query(pts[-250:])[0]
    assert np.median(near_body) < 3 * with_body.body_sigma
    assert np.mean(d[-250:] >= 0.1 - 1e-6) > 0.9  # far from the sheet: clipped at the cut-off
    with pytest.raises(ValueError, match="body_points"):
        udf_samples(v, f, (lo, hi), with_body, np.random.default_rng(0))


def test_probe_samples_lie_around_other_garments_with_the_true_distance(anny_body):
    """probe_fraction > 0 puts that share of the points around the probe surfaces (other
    garments of the cluster), each with its true distance to *this* garment: a sheet where a
    longer garment would be reads the cut-off."""
    import numpy as np
    from scipy.spatial import cKDTree

    from smplicit.training.data import probe_surface_points

    v = np.array([[-0.1, 0.0, 0.2], [0.1, 0.0, 0.2], [0.0, 0.2, 0.2]], np.float32)
    f = np.array([[0, 1, 2]])
    # The "other garment": the same sheet 5 cm lower, out of the cut-off's reach.
    probe_mesh = (v - np.array([0.0, 0.25, 0.0], np.float32), f)
    rng = np.random.default_rng(0)
    probes = probe_surface_points([probe_mesh], 500, rng)
    assert probes.shape == (500, 3)
    assert np.all(np.abs(probes[:, 2] - 0.2) < 1e-6)  # on the probe sheet
    lo, hi = np.array([-0.3, -0.4, 0.0]), np.array([0.3, 0.3, 0.4])
    cfg = SamplingConfig(points_per_garment=1000, probe_fraction=0.3)
    pts, d = udf_samples(v, f, (lo, hi), cfg, np.random.default_rng(0), probe_points=probes)
    near_probe = cKDTree(probes).query(pts[-300:])[0]
    assert np.median(near_probe) < 3 * cfg.probe_sigma
    assert np.all(d[-300:] >= 0.1 - 1e-6)  # the true distance to this sheet, clipped
    with pytest.raises(ValueError, match="probe_points"):
        udf_samples(v, f, (lo, hi), cfg, np.random.default_rng(0))


def test_training_set_probes_come_from_the_other_garment_of_each_body(anny_body):
    """The garments of one body probe each other. With probes at sigma 0.1 mm a garment's
    probe points read its distance to the *other* garment's surface (millimetres to
    centimetres); a garment alone on its body falls back to probing itself (~0)."""
    import numpy as np

    spec = get_spec("hair")
    cfg = SamplingConfig(points_per_garment=1024, probe_fraction=0.25, probe_sigma=1e-4)
    pair = make_training_set(anny_body, spec, 2, seed=3, cfg=cfg, log_every=0,
                             garments_per_shape=2)
    alone = make_training_set(anny_body, spec, 2, seed=3, cfg=cfg, log_every=0,
                              garments_per_shape=1)
    assert np.array_equal(pair.shape[0], pair.shape[1])  # one body, two garments
    assert not np.array_equal(alone.shape[0], alone.shape[1])
    n_probe = 256
    assert pair.params[0] != pair.params[1]
    for i in range(2):
        # Network units: 0.005 = 0.5 mm, beyond any 0.1 mm offset (~5 sigma).
        assert np.mean(pair.udf[i, -n_probe:] > 0.005) > 0.5  # off this garment
        assert np.all(alone.udf[i, -n_probe:] < 0.005)  # on itself


def test_user_garment_folder_is_read_and_sampled_with_probes(anny_body, tmp_path):
    """The documented folder format (NAME.obj + NAME.json with the body shape) trains like
    the procedural set; a missing JSON or shape is an error naming the file."""
    import json

    import numpy as np
    import trimesh

    from smplicit.synth.garments import sample_garment
    from smplicit.training.data import load_garment_folder, samples_from_meshes

    spec = get_spec("upper")
    shape = anny_body.default_shape(1)
    for i in range(2):
        g = sample_garment(anny_body, shape, "upper", i)
        trimesh.Trimesh(g.vertices, g.faces, process=False).export(tmp_path / f"g{i}.obj")
        (tmp_path / f"g{i}.json").write_text(json.dumps({"shape": shape[0].tolist()}))
    meshes = load_garment_folder(tmp_path)
    assert len(meshes) == 2 and meshes[0][3] is None
    cfg = SamplingConfig(points_per_garment=1024, body_fraction=0.1, probe_fraction=0.25,
                         probe_sigma=1e-4)
    data = samples_from_meshes(anny_body, spec, meshes, seed=0, cfg=cfg)
    assert data.points.shape == (2, 1024, 3) and data.occlusion.shape[0] == 2
    assert data.occlusion.sum() > 0  # U from the body vertices near each mesh
    assert np.all((data.udf >= 0) & (data.udf <= 0.1 + 1e-6))
    # Each garment's probe points lie on the other garment: off this one for the most part.
    assert np.mean(data.udf[:, -256:] > 0.005) > 0.3
    (tmp_path / "g1.json").unlink()
    with pytest.raises(FileNotFoundError, match="g1.obj"):
        load_garment_folder(tmp_path)
    (tmp_path / "g1.json").write_text("{}")
    with pytest.raises(ValueError, match="g1.json: missing 'shape'"):
        load_garment_folder(tmp_path)


def test_opening_samples_lie_in_an_open_jackets_gap(anny_body):
    """An open jacket's opening points lie where its closed twin has surface and it has none:
    the front strip of ``front_gap``; a closed garment has none."""
    from smplicit.synth.garment_params import PROTOTYPES
    from smplicit.synth.garments import make_garment
    from smplicit.training.data import opening_points, udf_samples, unsigned_distance

    spec = get_spec("upper")
    shape = anny_body.default_shape(1)
    rng = np.random.default_rng(0)
    params = PROTOTYPES["open-jacket"]
    jacket = make_garment(anny_body, shape, "upper", params)
    pts = opening_points(anny_body, shape, spec, jacket, rng)
    assert pts is not None and len(pts) > 50
    assert np.abs(pts[:, 0]).max() < params.front_gap / 2 + 0.01  # within the split ...
    canon = anny_body.canonical(shape, spec.canonical_pose).vertices[0].numpy()
    assert pts[:, 2].min() > np.median(canon[:, 2])  # ... on the front
    assert unsigned_distance(pts, jacket.vertices, jacket.faces).min() > 0.008
    tee = make_garment(anny_body, shape, "upper", PROTOTYPES["t-shirt"])
    assert opening_points(anny_body, shape, spec, tee, rng) is None

    cfg = SamplingConfig(points_per_garment=2000, opening_fraction=0.25)
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    got, d = udf_samples(jacket.vertices, jacket.faces, (lo, hi), cfg, rng, opening=pts)
    assert got.shape == (2000, 3)
    tail = got[-500:]  # the opening share comes last
    assert np.abs(tail[:, 0]).max() < params.front_gap / 2 + 0.03 and d[-500:].mean() > 0.05
