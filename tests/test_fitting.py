"""Eq. 2 fitting: a garment rendered from a known code is recovered from its silhouette."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from smplicit.core.model import WEIGHTS_DIR, GarmentCode, SMPLicit
from smplicit.fitting import FitConfig, GarmentTarget, fit_person
from smplicit.geometry.camera import Camera
from smplicit.render.render import render_index
from smplicit.render.scene import RenderMesh

pytestmark = pytest.mark.skipif(not (WEIGHTS_DIR / "upper.pt").exists(),
                                reason="needs the shipped upper-body weights")


def silhouettes(model, shape, pose, codes, camera):
    """(garment mask, body-visible mask, body depth) of one person wearing ``codes``."""
    body = model.body
    with torch.no_grad():
        posed = body(shape, pose)
    meshes = [RenderMesh("body", posed.vertices[0].numpy(), body.faces.numpy())]
    for code in codes:
        g = model.pose_mesh(model.mesh_canonical(code, shape, resolution=128), shape, pose)
        meshes.append(RenderMesh("garment", g.vertices, g.faces))
    index = render_index(meshes, camera)
    body_only = render_index(meshes[:1], camera)
    return index.mesh_index >= 1, index.mesh_index == 0, body_only.depth, posed


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.mark.slow
def test_fit_recovers_a_known_upper_garment(anny_body):
    """Long sleeves, fitted from the mean code (short sleeves) by Adam alone: the start search
    has its own test below."""
    model = SMPLicit(anny_body)
    shape = anny_body.default_shape(1)
    pose = torch.zeros(1, 24, 3)
    pose[0, 16, 2], pose[0, 17, 2] = -0.5, 0.5  # arms a little lowered
    camera = Camera.look_at((0.0, 0.0, 2.6), (0.0, 0.0, 0.0), fov_y_deg=50, width=160,
                            height=160)
    truth = model.prototype("long-sleeves")
    garment, body_visible, depth, posed = silhouettes(model, shape, pose, [truth], camera)
    assert garment.sum() > 500, "the known garment must be visible"
    target = GarmentTarget("upper", "upper", positive=garment, negative=~garment)
    start = model.mean_code("upper")
    cfg = FitConfig(iterations=50, init_from_prototypes=False, start="search", search_codes=0,
                    race_starts=1, positive_rays=300, negative_rays=300)
    before, _, _, _ = silhouettes(model, shape, pose, [start], camera)
    fits, _ = fit_person(model, shape, posed, [target], camera, depth, body_visible, cfg)
    assert len(fits) == 1 and fits[0].loss < fits[0].initial_loss
    assert fits[0].init == "mean"
    fitted = GarmentCode("upper", torch.tensor(fits[0].z_cut), torch.tensor(fits[0].z_style))
    after, _, _, _ = silhouettes(model, shape, pose, [fitted], camera)
    # Measured with the shipped weights, float32: 0.79 from the mean code -> 0.93 fitted (the
    # gap to 1 is the marching-cubes silhouette vs the exact level set the rays see).
    assert iou(after, garment) >= 0.88, (iou(before, garment), iou(after, garment))
    assert iou(after, garment) > iou(before, garment) + 0.08


def test_person_fraction_sends_negative_rays_through_the_persons_other_pixels(anny_body):
    """``FitConfig.person_fraction`` of the negative rays go through
    ``GarmentTarget.person_negative`` (here the visible skin: where a wrong sleeve would be);
    without it they fall there only as often as the skin's share of the negative pixels."""
    from smplicit.fitting import BodyDepth, build_problem

    model = SMPLicit(anny_body)
    shape = anny_body.default_shape(1)
    pose = torch.zeros(1, 24, 3)
    camera = Camera.look_at((0.0, 0.0, 2.6), (0.0, 0.0, 0.0), fov_y_deg=50, width=160,
                            height=160)
    garment, body_visible, depth, posed = silhouettes(
        model, shape, pose, [model.prototype("t-shirt")], camera)
    skin = body_visible & ~garment
    target = GarmentTarget("upper", "upper", positive=garment, negative=~garment,
                           person_negative=skin)

    def rays_on_skin(fraction: float) -> tuple[int, int]:
        cfg = FitConfig(negative_rays=200, person_fraction=fraction)
        problem = build_problem(model, shape, posed, target, camera,
                                BodyDepth(depth, body_visible), cfg, np.random.default_rng(0))
        neg = ~problem.is_positive.numpy()
        ray = problem.pixel.numpy()[neg]
        _, first = np.unique(ray, return_index=True)
        col, row = np.floor(problem.uv[neg][first]).astype(int).T
        return int(skin[row, col].sum()), len(first)

    on_skin, n_rays = rays_on_skin(0.4)
    off_skin_default, _ = rays_on_skin(0.0)
    # Rays whose points are all hidden by the body are dropped, hence the slack.
    assert on_skin >= 0.35 * n_rays, (on_skin, n_rays)
    assert on_skin > off_skin_default + 30, (on_skin, off_skin_default)


def _upper_case(model, anny_body, truth):
    shape = anny_body.default_shape(1)
    pose = torch.zeros(1, 24, 3)
    pose[0, 16, 2], pose[0, 17, 2] = -0.5, 0.5
    camera = Camera.look_at((0.0, 0.0, 2.6), (0.0, 0.0, 0.0), fov_y_deg=50, width=160,
                            height=160)
    garment, body_visible, depth, posed = silhouettes(model, shape, pose, [truth], camera)
    target = GarmentTarget("upper", "upper", positive=garment, negative=~garment)
    return shape, pose, camera, garment, body_visible, depth, posed, target


def _upper_problem(model, anny_body, truth, cfg):
    """The fitting problem (rays and their canonical points) of ``_upper_case``."""
    from smplicit.fitting import BodyDepth, build_problem

    shape, _, camera, _, visible, depth, posed, target = _upper_case(model, anny_body, truth)
    return build_problem(model, shape, posed, target, camera, BodyDepth(depth, visible), cfg,
                         np.random.default_rng(0))


@pytest.mark.slow
def test_the_start_search_finds_a_cut_that_adam_from_the_mean_misses(anny_body):
    """A crop top ("top"): Adam from the mean code stays near a longer cut; ranking sampled
    codes first and racing the best few reaches it."""
    model = SMPLicit(anny_body)
    shape, pose, camera, garment, visible, depth, posed, target = _upper_case(
        model, anny_body, model.prototype("top"))
    ious = {}
    for name, cfg in (("mean only", FitConfig(start="search", search_codes=0,
                                              init_from_prototypes=False, race_starts=1)),
                      ("search", FitConfig(init_from_prototypes=False, start="search",
                                           race_starts=4, screen_keep=16))):
        fit = fit_person(model, shape, posed, [target], camera, depth, visible, cfg)[0][0]
        code = GarmentCode("upper", torch.tensor(fit.z_cut), torch.tensor(fit.z_style))
        ious[name] = iou(silhouettes(model, shape, pose, [code], camera)[0], garment)
        if name == "search":
            assert fit.init.startswith("search"), fit.init  # a drawn code won the race
    # Measured: 0.84 from the mean alone, 0.92 with the search.
    assert ious["search"] >= 0.9 and ious["search"] > ious["mean only"] + 0.04, ious


def test_the_nearest_point_pass_gives_the_full_value_and_gradient(anny_body):
    """``data_term`` evaluates with gradient only each ray's nearest point; value and
    gradient must equal those of the loss over every point. With ``nearest_dtype: bfloat16``
    (``auto``'s choice where bfloat16 is native) only the choice of those points is made in
    bfloat16: close, not equal (a near tie can pick another point)."""
    from smplicit.fitting import data_term, decoder_trunk, fit_loss, stack_codes

    model = SMPLicit(anny_body)
    cfg = FitConfig(nearest_dtype="float32")
    problem = _upper_problem(model, anny_body, model.prototype("t-shirt"), cfg)
    net = model.cluster("upper").decoder
    gen = torch.Generator().manual_seed(3)
    codes = [model.sample("upper", generator=gen) for _ in range(3)]
    fast_cut, fast_style = stack_codes(codes)
    fast = data_term(net, problem, fast_cut, fast_style, cfg)
    fast.sum().backward()
    full_cut, full_style = stack_codes(codes)
    u = decoder_trunk(net, problem.cluster_verts, full_cut, full_style, problem.features)
    full = fit_loss(u, problem, cfg)
    full.sum().backward()
    assert float(full.min()) > 0  # the codes differ from the truth: there is a gradient
    torch.testing.assert_close(fast, full, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(fast_style.grad, full_style.grad, rtol=1e-4, atol=1e-8)
    torch.testing.assert_close(fast_cut.grad, full_cut.grad, rtol=1e-4, atol=1e-8)
    assert float(full_style.grad.abs().max()) > 0
    bf_cut, bf_style = stack_codes(codes)
    bf = data_term(net, problem, bf_cut, bf_style, replace(cfg, nearest_dtype="bfloat16"))
    bf.sum().backward()
    assert bf.dtype == torch.float32
    torch.testing.assert_close(bf, full.detach(), rtol=0.03, atol=1e-6)
    cosine = torch.nn.functional.cosine_similarity(bf_style.grad.flatten(),
                                                   full_style.grad.flatten(), dim=0)
    assert float(cosine) > 0.98
    with pytest.raises(ValueError, match="nearest_dtype"):
        FitConfig(nearest_dtype="float16")


def test_the_windowed_nearest_pass_finds_the_nearest_inside_its_window(anny_body):
    """Between full passes ``nearest_points`` looks only at the samples around each ray's last
    nearest point (``nearest_window``): with a window as long as a ray it is the full pass; a
    step of Adam later, a window of 3 finds the full pass's point on nearly every ray."""
    from smplicit.fitting import data_term, nearest_points, ray_window, stack_codes

    model = SMPLicit(anny_body)
    cfg = FitConfig(nearest_dtype="float32")
    problem = _upper_problem(model, anny_body, model.prototype("t-shirt"), cfg)
    net = model.cluster("upper").decoder
    gen = torch.Generator().manual_seed(4)
    z_cut, z_style = stack_codes([model.sample("upper", generator=gen) for _ in range(2)])
    full = nearest_points(net, problem, z_cut, z_style, cfg)
    everything = ray_window(problem, full, cfg.samples_per_ray)
    assert len(everything) == len(problem.pixel)
    assert torch.equal(
        nearest_points(net, problem, z_cut, z_style, cfg, candidates=everything), full)
    window = ray_window(problem, full, 3)
    # 7 samples a ray at most, two codes' windows merged; hidden samples are already dropped.
    assert len(window) < 0.75 * len(problem.pixel)
    data = data_term(net, problem, z_cut, z_style, cfg, nearest=full)
    data.sum().backward()
    with torch.no_grad():  # one Adam-sized step
        z_style -= 0.02 * z_style.grad.sign()
        z_cut -= 0.02 * z_cut.grad.sign()
    moved_full = nearest_points(net, problem, z_cut, z_style, cfg)
    moved_window = nearest_points(net, problem, z_cut, z_style, cfg, candidates=window)
    assert float((moved_full != full).float().mean()) > 0.01  # the step moved some points
    assert float((moved_window == moved_full).float().mean()) > 0.95
    torch.testing.assert_close(data_term(net, problem, z_cut, z_style, cfg,
                                         nearest=moved_window),
                               data_term(net, problem, z_cut, z_style, cfg), rtol=0.05,
                               atol=1e-6)


@pytest.mark.slow
def test_the_two_stage_search_keeps_the_best_starts(anny_body):
    """All codes screened on a small share of the rays, the best ``screen_keep`` ranked on
    the search's share: the best start is the one ranking every code there finds."""
    from smplicit.fitting import best_starts, problem_subset

    model = SMPLicit(anny_body)
    cfg = FitConfig(nearest_dtype="float32", search_dtype="float32", race_starts=4,
                    screen_keep=16)
    problem = _upper_problem(model, anny_body, model.prototype("top"), cfg)
    ranking = problem_subset(problem, cfg.search_ray_fraction, seed=1)
    net = model.cluster("upper").decoder
    gen = torch.Generator().manual_seed(6)
    codes = [model.mean_code("upper")] + [model.sample("upper", generator=gen)
                                          for _ in range(47)]
    one_stage, _ = best_starts(net, problem, ranking, codes, replace(cfg, screen_ray_fraction=0))
    two_stage, _ = best_starts(net, problem, ranking, codes, cfg, seed=2)
    assert len(two_stage) == cfg.race_starts and two_stage[0] == one_stage[0]
    assert len(set(two_stage) & set(one_stage)) >= 3, (one_stage, two_stage)


@pytest.mark.slow
def test_the_bfloat16_screening_orders_codes_as_float32_does(anny_body):
    """The search ranks its codes in bfloat16 (``search_dtype``); the order must be float32's
    where it matters: the same best code and nearly the same ranking."""
    from smplicit.fitting import start_losses

    model = SMPLicit(anny_body)
    cfg = FitConfig()
    problem = _upper_problem(model, anny_body, model.prototype("top"), cfg)
    net = model.cluster("upper").decoder
    gen = torch.Generator().manual_seed(5)
    codes = [model.sample("upper", generator=gen) for _ in range(24)]
    exact = start_losses(net, problem, codes, replace(cfg, search_dtype="float32"))
    fast = start_losses(net, problem, codes, replace(cfg, search_dtype="bfloat16"))
    assert fast.dtype == torch.float32 and exact.std() > 0.1 * exact.mean()  # codes differ
    assert int(fast.argmin()) == int(exact.argmin())
    ranks = lambda x: x.argsort().argsort().double()
    assert torch.corrcoef(torch.stack([ranks(fast), ranks(exact)]))[0, 1] > 0.95
    with pytest.raises(ValueError, match="search_dtype"):
        FitConfig(search_dtype="float16")


def test_the_paper_objective_scores_each_code(anny_body):
    """``objective: paper`` (Eq. 2 as written) gives one finite, positive term per code, and
    the true code scores better than a different cut."""
    from smplicit.fitting import start_losses

    model = SMPLicit(anny_body)
    truth = model.prototype("t-shirt")
    cfg = replace(FitConfig(), objective="paper")
    problem = _upper_problem(model, anny_body, truth, cfg)
    net = model.cluster("upper").decoder
    scores = start_losses(net, problem, [truth, model.prototype("long-sleeves")], cfg)
    assert scores.shape == (2,) and bool(torch.isfinite(scores).all()) and float(scores.min()) > 0
    assert float(scores[0]) < float(scores[1])


def test_per_class_values_fit_each_class_with_its_own(anny_body):
    """``FitConfig.per_class``: a class's garments use its own values (here a coat that
    stops after 3 iterations, or never moves from its start with 0) and leave the other
    garments of the person exactly as they fit without it, listed before them or not."""
    model = SMPLicit(anny_body)
    shape, _, camera, _, visible, depth, posed, target = _upper_case(
        model, anny_body, model.prototype("t-shirt"))
    coat = GarmentTarget("coat", "upper", target.positive, target.negative)
    base = FitConfig(iterations=12, race_iterations=4, positive_rays=120, negative_rays=80,
                     search_codes=8, per_class={}, stop_patience=0)  # no upper offset either

    def fit(cfg, targets):
        return {f.garment_class: f for f in
                fit_person(model, shape, posed, targets, camera, depth, visible, cfg)[0]}

    alone = fit(base, [target])["upper"]
    short = fit(replace(base, per_class={"coat": {"iterations": 3}}), [coat, target])
    assert short["upper"].z_style == alone.z_style and short["upper"].z_cut == alone.z_cut
    assert (short["upper"].iterations, short["coat"].iterations) == (12, 3)
    # The jacket's starts alone (no regressed ones), so that the start is known.
    still = fit(replace(base, per_class={"coat": {"iterations": 0, "coat_regress": False}}),
                [target, coat])["coat"]
    jacket = model.prototype("open-jacket")  # or one of its sleeve variants, same z_style
    assert still.init.startswith("open-jacket") and np.allclose(still.z_style,
                                                                jacket.z_style.numpy())
    with pytest.raises(ValueError, match="per_class.coat: colour"):
        FitConfig(per_class={"coat": {"colour": 1}})


def _fit_coat(model, case, cfg):
    """``_upper_case``'s garment fitted as a coat: (the fit, the IoU of its silhouette with the
    garment's)."""
    shape, pose, camera, garment, visible, depth, posed, target = case
    coat = GarmentTarget("coat", "upper", target.positive, target.negative)
    fit = fit_person(model, shape, posed, [coat], camera, depth, visible, cfg)[0][0]
    code = GarmentCode("upper", torch.tensor(fit.z_cut), torch.tensor(fit.z_style))
    return fit, iou(silhouettes(model, shape, pose, [code], camera)[0], garment)


@pytest.mark.slow
def test_a_coat_without_sleeves_is_reached_from_the_sleeve_starts(anny_body):
    """A sleeveless open shirt worn as a coat: from the long-sleeved open jacket alone Adam
    keeps sleeves on it; with the jacket's sleeve variants as starts the race finds it."""
    model = SMPLicit(anny_body)
    truth = model.pca_edit(model.prototype("open-jacket"), 0, 2.5)  # between two starts
    case = _upper_case(model, anny_body, truth)
    ious = {}
    for name, starts in (("jacket only", ()), ("sleeve starts", (-3.0, -1.5, 1.5, 3.0))):
        # The jacket's own starts, without the regressed ones.
        fit, ious[name] = _fit_coat(model, case, FitConfig(coat_sleeve_starts=starts,
                                                           coat_regress=False))
        if name == "sleeve starts":
            assert fit.init.startswith("open-jacket+pc0"), fit.init  # a variant won the race
    # Measured: 0.73 from the jacket alone, 0.90 with the sleeve starts.
    assert ious["sleeve starts"] >= 0.85 and ious["sleeve starts"] > ious["jacket only"] + 0.1, ious


@pytest.mark.slow
def test_a_cropped_jacket_worn_as_a_coat_is_reached_from_the_regressed_start(anny_body):
    """A cropped open jacket labelled coat: the open jacket's starts all keep its long torso,
    and Adam does not shorten it; ``coat_regress`` also ranks the start regressor's code for
    the coat's mask, and the race finds the cut."""
    model = SMPLicit(anny_body)
    truth = model.pca_edit(model.prototype("open-jacket"), 1, 3.0)  # the torso shortened
    case = _upper_case(model, anny_body, truth)
    ious = {}
    for regress in (False, True):
        fit, ious[regress] = _fit_coat(model, case, FitConfig(coat_regress=regress))
        assert fit.init.startswith("regressed") == regress, fit.init
    # Measured: 0.62 from the jacket's starts, 0.92 with the regressed ones.
    assert ious[True] >= 0.85 and ious[True] > ious[False] + 0.15, ious

def _hair_case(model, anny_body, truth, offset):
    """Hair ``truth`` moved by ``offset`` (3,) metres in its canonical frame, seen from in
    front of the head and a little above: (shape, camera, garment mask, body-visible, depth,
    posed)."""
    from smplicit.core.model import GarmentMesh

    shape, pose = anny_body.default_shape(1), torch.zeros(1, 24, 3)
    camera = Camera.look_at((0.0, 0.5, 0.8), (0.0, 0.42, 0.0), fov_y_deg=40, width=128,
                            height=128)
    with torch.no_grad():
        posed = anny_body(shape, pose)
    mesh = model.mesh_canonical(truth, shape, resolution=128)
    moved = GarmentMesh(mesh.cluster, mesh.name, mesh.vertices + np.float32(offset), mesh.faces)
    hair = model.pose_mesh(moved, shape, pose)
    meshes = [RenderMesh("body", posed.vertices[0].numpy(), anny_body.faces.numpy()),
              RenderMesh("hair", hair.vertices, hair.faces)]
    index, body_only = render_index(meshes, camera), render_index(meshes[:1], camera)
    return shape, camera, index.mesh_index == 1, index.mesh_index == 0, body_only.depth, posed


@pytest.mark.slow
def test_an_offset_moves_the_hair_back_onto_its_pixels(anny_body):
    """Hair 3 cm above where the body puts it (a head estimated low): z alone cannot lift
    it; with ``offset_max`` the fit finds the offset and covers the pixels. (At 2 cm the two
    fits tie in float32: data terms 0.00934 without, 0.00941 with the offset.)"""
    model = SMPLicit(anny_body)
    truth, offset = model.prototype("long-hair"), (0.0, 0.03, 0.0)
    shape, camera, garment, visible, depth, posed = _hair_case(model, anny_body, truth, offset)
    assert garment.sum() > 400
    target = GarmentTarget("hair", "hair", positive=garment, negative=~garment)
    fitted = {}
    for name, offset_max in (("z alone", 0.0), ("offset", 0.04)):
        cfg = FitConfig(per_class={"hair": {"negative_weight": 2.0, "offset_max": offset_max}})
        fit = fit_person(model, shape, posed, [target], camera, depth, visible, cfg)[0][0]
        code = GarmentCode("hair", torch.tensor(fit.z_cut), torch.tensor(fit.z_style))
        fitted[name] = (fit, _hair_case(model, anny_body, code, fit.offset or (0, 0, 0))[2])
    assert fitted["z alone"][0].offset is None and fitted["z alone"][0].paired_loss is None
    # Fitted with and without the offset, the one with it scored lower and was kept. The
    # twin without it is the z-alone fit run in a batch of two, where float32 kernels may sum
    # in another order: equal up to what 50 Adam steps make of that.
    with_offset = fitted["offset"][0]
    assert with_offset.paired_loss > with_offset.loss
    np.testing.assert_allclose(with_offset.paired_loss, fitted["z alone"][0].loss, rtol=0.02)
    found = np.asarray(with_offset.offset)
    ious = {name: iou(mask, garment) for name, (_, mask) in fitted.items()}
    # Measured (float32): offset (-0.004, 0.028, -0.003) m, data term 0.0184 -> 0.0091 (the
    # long-hair prototype itself is not reached from the mean in 50 iterations).
    assert abs(found[1] - offset[1]) < 0.008 and np.abs(found[[0, 2]]).max() < 0.006, found
    assert ious["offset"] >= 0.7 and ious["offset"] > ious["z alone"] + 0.08, ious


def test_the_nearest_point_pass_carries_the_offsets_gradient(anny_body):
    """With offsets the point branch runs on the shifted points: ``data_term``'s value and
    its gradient to the offsets equal those of the loss over every point; mirrored points
    (the right shoe) move by the mirror image."""
    from smplicit.fitting import (
        data_term,
        decoder_trunk,
        fit_loss,
        offset_points,
        point_branch_features,
        stack_codes,
    )

    model = SMPLicit(anny_body)
    cfg = FitConfig(nearest_dtype="float32")  # exact: the points picked in float32
    problem = _upper_problem(model, anny_body, model.prototype("t-shirt"), cfg)
    net = model.cluster("upper").decoder
    codes = [model.prototype("t-shirt"), model.prototype("long-sleeves")]
    deltas = []
    for full in (False, True):
        delta = torch.tensor([[0.01, -0.02, 0.005], [-0.01, 0.015, 0.0]], requires_grad=True)
        z_cut, z_style = stack_codes(codes)
        if full:
            features = point_branch_features(problem.point_mlp, offset_points(problem, delta))
            value = fit_loss(decoder_trunk(net, problem.cluster_verts, z_cut, z_style, features),
                             problem, cfg)
        else:
            value = data_term(net, problem, z_cut, z_style, cfg, delta)
        value.sum().backward()
        deltas.append((value.detach(), delta.grad))
    torch.testing.assert_close(deltas[0][0], deltas[1][0], rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(deltas[0][1], deltas[1][1], rtol=1e-4, atol=1e-8)
    assert float(deltas[0][1].abs().max()) > 0
    mirrored = problem.mirrored.clone()
    mirrored[:5] = True
    shifted = offset_points(replace(problem, mirrored=mirrored), torch.tensor([[0.1, 0.2, 0.3]]))[0]
    torch.testing.assert_close(shifted[:5] - problem.canon_points[:5],
                               torch.tensor([0.1, -0.2, -0.3]).expand(5, 3))
    torch.testing.assert_close(shifted[5:] - problem.canon_points[5:],
                               torch.tensor([-0.1, -0.2, -0.3]).expand(len(shifted) - 5, 3))


def test_a_raced_garment_twins_with_the_offset_after_its_race(anny_body):
    """With ``offset_max`` a raced garment goes on from the race's winner twice, without and
    with the offset; ``offset_keep_ratio`` decides: 0 keeps the fit without (exactly the fit
    of ``offset_max: 0``), a large one the fit with (from the same winner)."""
    model = SMPLicit(anny_body)
    shape, _, camera, _, visible, depth, posed, target = _upper_case(
        model, anny_body, model.prototype("t-shirt"))
    base = FitConfig(iterations=12, race_iterations=4, positive_rays=120, negative_rays=80,
                     search_codes=8)

    def fit(**values):
        cfg = replace(base, per_class={"upper": values})
        return fit_person(model, shape, posed, [target], camera, depth, visible, cfg)[0][0]

    plain = fit()
    never = fit(offset_max=0.03, offset_keep_ratio=0.0)
    always = fit(offset_max=0.03, offset_keep_ratio=1e9)
    assert plain.offset is None and plain.paired_loss is None
    assert never.offset is None and never.z_style == plain.z_style and never.loss == plain.loss
    assert always.offset is not None and always.init == plain.init
    assert never.paired_loss == always.loss and always.paired_loss == plain.loss
    assert 0 < np.abs(always.offset).max() <= 0.03


def test_settled_needs_a_plateau_after_enough_values():
    from smplicit.fitting import has_settled

    falling = [1.0 * 0.95**i for i in range(20)]  # 5 % an iteration: never settled
    assert not any(has_settled(falling[:n], 8, 0.01) for n in range(len(falling) + 1))
    flat = [1.0] * 12 + [0.995] * 8
    assert not has_settled(flat[:12], 8, 0.01)  # too few values before the last 8
    assert has_settled(flat, 8, 0.01)  # 0.5 % in 8 iterations
    assert not has_settled(flat[:12] + [0.98] * 8, 8, 0.01)  # 2 %


def test_a_garment_stops_once_its_loss_settles(anny_body):
    """With ``stop_patience`` a fit ends when its data term stops improving, close to where
    the full schedule ends; 0 runs every iteration."""
    model = SMPLicit(anny_body)
    shape, _, camera, _, visible, depth, posed, target = _upper_case(
        model, anny_body, model.prototype("t-shirt"))
    base = FitConfig(iterations=40, race_iterations=4, positive_rays=120, negative_rays=80,
                     start="search", search_codes=8, per_class={})

    def fit(cfg):
        return fit_person(model, shape, posed, [target], camera, depth, visible, cfg)[0][0]

    full, early = fit(replace(base, stop_patience=0)), fit(replace(base, stop_patience=4))
    assert full.iterations == 40
    assert 4 + 4 + 5 <= early.iterations < 40
    assert early.loss < 1.1 * full.loss
    with pytest.raises(ValueError, match="race_refresh"):
        FitConfig(race_refresh=0)



@pytest.mark.slow
@pytest.mark.parametrize("length", [1.0, 0.0])
def test_a_head_of_long_hair_seen_from_the_front_is_fitted_long(anny_body, length):
    """The benchmark's synthetic hair (a sheet down the back at length 1, a cap at 0) seen
    from the front, the person turned 30 degrees (straight on, the sheet hides behind the
    back and nothing tells its length): the fit ends within 5 cm of the true hair's lowest
    point, long hair long and short hair short. Measured: -0.2 cm for both."""
    import math

    from smplicit.synth.garment_params import HairParams
    from smplicit.synth.garments import garment_to_posed, make_garment

    model = SMPLicit(anny_body)
    shape, pose = anny_body.default_shape(1), torch.zeros(1, 24, 3)
    pose[0, 16, 2], pose[0, 17, 2] = -0.9, 0.9  # arms lowered
    with torch.no_grad():
        posed = anny_body(shape, pose)
    hair = make_garment(anny_body, shape, "hair", HairParams(length=length, volume=0.6))
    hair_vertices = garment_to_posed(anny_body, hair, shape, pose)
    a = math.radians(30.0)
    camera = Camera.look_at((1.4 * math.sin(a), 0.35, 1.4 * math.cos(a)), (0.0, 0.3, 0.0),
                            fov_y_deg=45, width=160, height=160)
    meshes = [RenderMesh("body", posed.vertices[0].numpy(), anny_body.faces.numpy()),
              RenderMesh("hair", hair_vertices, hair.faces)]
    index, body_only = render_index(meshes, camera), render_index(meshes[:1], camera)
    garment = index.mesh_index == 1
    assert garment.sum() > 150
    target = GarmentTarget("hair", "hair", positive=garment, negative=~garment)
    fit = fit_person(model, shape, posed, [target], camera, body_only.depth,
                     index.mesh_index == 0, FitConfig())[0][0]
    code = GarmentCode("hair", torch.tensor(fit.z_cut), torch.tensor(fit.z_style))
    fitted = model.pose_mesh(model.mesh_canonical(code, shape, resolution=128), shape, pose)
    gap = float(fitted.vertices[:, 1].min() - hair_vertices[:, 1].min())
    assert abs(gap) < 0.05, (fit.init, gap)


def test_the_code_prior_pulls_towards_zero_the_latent_mean_or_each_start():
    from smplicit.fitting import CodePrior

    latents = {"z_cut_mean": torch.tensor([0.2, -0.1]), "z_cut_std": torch.tensor([0.1, 0.5]),
               "z_style_mean": torch.tensor([0.3]), "z_style_std": torch.tensor([0.2])}
    starts_cut, starts_style = torch.tensor([[0.0, 0.0], [1.0, 1.0]]), torch.tensor([[0.0], [2.0]])
    z_cut, z_style = torch.tensor([[0.2, 0.4], [1.1, 1.0]]), torch.tensor([[0.1], [2.0]])
    zero = CodePrior.of(latents, starts_cut, starts_style, "zero")
    torch.testing.assert_close(zero.penalty(z_cut, z_style),
                               (z_cut**2).sum(1) + (z_style**2).sum(1))
    latent = CodePrior.of(latents, starts_cut, starts_style, "latent")
    torch.testing.assert_close(latent.penalty(z_cut, z_style), torch.tensor(
        [0.0 + 1.0 + 1.0, 81.0 + 4.84 + 72.25]))
    start = CodePrior.of(latents, starts_cut, starts_style, "start")
    torch.testing.assert_close(start.penalty(z_cut, z_style), torch.tensor(
        [4.0 + 0.64 + 0.25, 1.0 + 0.0 + 0.0]))
    torch.testing.assert_close(start.select(1).penalty(z_cut[1:], z_style[1:]),
                               torch.tensor([1.0]))
    starts_cut.add_(5.0)  # the prior keeps the starts as they were, not the live tensors
    torch.testing.assert_close(start.select(1).penalty(z_cut[1:], z_style[1:]),
                               torch.tensor([1.0]))
    # Weights without latent statistics (official checkpoints): every kind is |z|^2.
    bare = CodePrior.of({}, None, starts_style, "start")
    torch.testing.assert_close(bare.penalty(None, z_style), (z_style**2).sum(1))
    with pytest.raises(ValueError, match="prior"):
        FitConfig(prior="mean")
