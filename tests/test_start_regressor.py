"""Start regressor: probes read the body's pixels, training learns, files are tied to weights."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from smplicit.core.model import WEIGHTS_DIR, SMPLicit
from smplicit.core.start_regressor import (
    LATTICE,
    StartRegressor,
    load_start_regressor,
    probe_pixels,
    probe_points,
    read_probes,
    save_start_regressor,
)
from smplicit.geometry.camera import Camera

pytestmark = pytest.mark.skipif(not (WEIGHTS_DIR / "upper.pt").exists(),
                                reason="needs the shipped upper-body weights")


def test_probes_fill_the_box_and_follow_the_pose(anny_body):
    """The lattice fills the cluster's box; posed, its probes move with the body: the probes
    near the left wrist land near the posed left wrist's pixel, raised arm or not."""
    model = SMPLicit(anny_body)
    shape = anny_body.default_shape(1)
    pts = probe_points(model, "upper", shape)
    lo, hi = model.box("upper", shape)
    assert pts.shape == (int(np.prod(LATTICE["upper"])), 3)
    assert (pts > lo).all() and (pts < hi).all()
    camera = Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), fov_y_deg=60, width=200,
                            height=200)
    canon = anny_body.canonical(shape, "t")
    wrist = canon.joints[0, 20]  # left wrist in the T-pose
    probe = int(((pts - wrist) ** 2).sum(1).argmin())
    for angle in (0.0, -1.0):  # T-pose, then the left arm lowered
        pose = torch.zeros(1, 24, 3)
        pose[0, 16, 2] = angle
        with torch.no_grad():
            posed = anny_body(shape, pose)
        rows, cols, _, _ = probe_pixels(model, "upper", shape, posed, camera)
        from smplicit.geometry.camera import project_points

        uv, _ = project_points(posed.joints[:, 20:21], camera)
        assert abs(cols[probe] - uv[0, 0, 0]) < 12 and abs(rows[probe] - uv[0, 0, 1]) < 12


def test_read_probes_signs_and_unknowns():
    positive = np.zeros((4, 5), bool)
    negative = np.zeros((4, 5), bool)
    positive[1, 1], negative[2, 2] = True, True
    rows = np.array([1, 2, 3, -1, 0])
    cols = np.array([1, 2, 3, 0, 9])
    assert read_probes(positive, negative, rows, cols).tolist() == [1, -1, 0, 0, 0]


@pytest.mark.slow
def test_training_fits_its_examples(anny_body):
    """A short training on a few synthetic bodies learns its own examples (the training error
    falls well below that of predicting the latent mean); what it gives on unseen bodies
    needs far more of them (the shipped regressors: 150 bodies; next test)."""
    from smplicit.training.starts import StartTrainConfig, make_examples, train_regressor

    model = SMPLicit(anny_body)
    cfg = StartTrainConfig(cluster="pants", bodies=4, codes=16, steps=300, validation=0.25)
    data = make_examples(model, cfg)
    assert set(np.unique(data["probes"])) <= {-1.0, 0.0, 1.0}
    assert 0.05 < (data["probes"] > 0).mean() < 0.95  # the garments cover some probes
    _, figures = train_regressor(data, cfg)
    train_of_mean = float((data["z"][data["body"] < 3] ** 2).mean())
    assert figures["train_mse"] < 0.8 * train_of_mean, figures


@pytest.mark.skipif(not (WEIGHTS_DIR / "start_upper.pt").exists(),
                    reason="needs the shipped upper-body start regressor")
def test_shipped_regressor_reads_the_cut_on_unseen_bodies(anny_body):
    """On fresh bodies, poses, cameras and codes, the shipped upper-body regressor's z_cut is
    closer to the truth than the latent mean is."""
    from smplicit.training.starts import StartTrainConfig, body_examples

    model = SMPLicit(anny_body)
    start = model.cluster("upper").start
    assert start is not None
    cfg = StartTrainConfig(cluster="upper", codes=16)
    rng = np.random.default_rng(12345)
    gen = torch.Generator().manual_seed(12345)
    probes, axis, z = map(np.concatenate, zip(*[body_examples(model, "upper", rng, gen, cfg)
                                                 for _ in range(3)], strict=True))
    with torch.no_grad():
        pred = start.net(torch.from_numpy(probes), torch.from_numpy(axis)).numpy()
    err = ((pred[:, :6] - z[:, :6]) ** 2).mean()
    of_mean = (z[:, :6] ** 2).mean()
    assert err < 0.8 * of_mean, (err, of_mean)  # measured 0.48 against 0.82


def test_regressor_file_is_tied_to_its_weights(anny_body, tmp_path):
    """A regressor next to the weights it was trained for loads; next to other weights (or
    for another lattice) it is refused, and the fit searches instead."""
    weights_dir = tmp_path / "weights"
    weights_dir.mkdir()
    shutil.copy(WEIGHTS_DIR / "pants.pt", weights_dir / "pants.pt")
    model = SMPLicit(anny_body, weights_dir=weights_dir)
    weights = model.cluster("pants")
    assert weights.start is None  # none there yet
    net = StartRegressor(int(np.prod(LATTICE["pants"])), 18)
    save_start_regressor(weights_dir / "start_pants.pt", "pants", net, weights.path, {})
    loaded = load_start_regressor(weights)
    assert loaded is not None
    torch.testing.assert_close(loaded.net.net[0].weight, net.net[0].weight, atol=0, rtol=0)
    save_start_regressor(weights_dir / "start_pants.pt", "pants", net,
                         WEIGHTS_DIR / "skirt.pt", {})
    assert load_start_regressor(weights) is None


@pytest.mark.skipif(not (WEIGHTS_DIR / "start_upper.pt").exists(),
                    reason="needs the shipped upper-body start regressor")
@pytest.mark.parametrize("truth_name", ["long-sleeves", "top"])
def test_shipped_regressor_reads_a_rendered_garment(anny_body, truth_name):
    """From the silhouette of a rendered garment mesh (not the rays it was trained on), the
    shipped regressor's code covers the garment better than the mean code does."""
    from test_fitting import iou, silhouettes

    from smplicit.fitting import FitConfig, GarmentTarget, regressed_starts

    model = SMPLicit(anny_body)
    shape = anny_body.default_shape(1)
    pose = torch.zeros(1, 24, 3)
    pose[0, 16, 2], pose[0, 17, 2] = -0.9, 0.9  # arms lowered
    camera = Camera.look_at((0.0, 0.3, 3.2), (0.0, 0.1, 0.0), fov_y_deg=50, width=192,
                            height=192)
    truth = model.prototype(truth_name)
    garment, _, _, posed = silhouettes(model, shape, pose, [truth], camera)
    target = GarmentTarget("upper", "upper", positive=garment, negative=~garment)
    code = regressed_starts(model, shape, posed, camera, target, FitConfig(start="regress"))
    assert code is not None and code.name == "regressed"
    assert regressed_starts(model, shape, posed, camera, target, FitConfig(start="search")) is None
    got, _, _, _ = silhouettes(model, shape, pose, [code], camera)
    mean, _, _, _ = silhouettes(model, shape, pose, [model.mean_code("upper")], camera)
    assert iou(got, garment) > iou(mean, garment) + 0.03, (iou(got, garment),
                                                             iou(mean, garment))


@pytest.mark.slow
@pytest.mark.skipif(not (WEIGHTS_DIR / "start_upper.pt").exists(),
                    reason="needs the shipped upper-body start regressor")
def test_the_regressed_start_finds_the_crop_top_too(anny_body):
    """The case the search exists for (``test_fitting``: Adam from the mean misses a crop
    top): starting from the regressed code and its draws reaches it as well."""
    from test_fitting import _upper_case, iou, silhouettes

    from smplicit.core.model import GarmentCode
    from smplicit.fitting import FitConfig, fit_person

    model = SMPLicit(anny_body)
    shape, pose, camera, garment, visible, depth, posed, target = _upper_case(
        model, anny_body, model.prototype("top"))
    cfg = FitConfig(start="regress", init_from_prototypes=False)
    fit = fit_person(model, shape, posed, [target], camera, depth, visible, cfg)[0][0]
    assert fit.init.startswith("regressed"), fit.init
    code = GarmentCode("upper", torch.tensor(fit.z_cut), torch.tensor(fit.z_style))
    assert iou(silhouettes(model, shape, pose, [code], camera)[0], garment) >= 0.9
