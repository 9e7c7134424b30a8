"""Scan fitting (paper Sec. 4.3): loading scans, the targets' rules, the decoder's fast
trunk, code recovery from a scan of the model's own mesh, label assignment, the surface
step, and the CLI end to end (slow)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
import trimesh
from conftest import assert_close

from smplicit.core.model import WEIGHTS_DIR, SMPLicit
from smplicit.scan.io import Scan, load_joints, load_labels, load_scan
from smplicit.scan.targets import (
    TargetConfig,
    disc_distance,
    garment_points,
    garment_targets,
    scene_index,
    surrounded,
)
from smplicit.synth.scans import SCAN_LABELS, ScanConfig, make_scan, scan_from_meshes

needs_weights = pytest.mark.skipif(not (WEIGHTS_DIR / "upper.pt").exists(),
                                   reason="needs the shipped garment weights")


@pytest.fixture(scope="module")
def model(anny_body):
    return SMPLicit(anny_body)


def _plane_with_hole(hole: float = 0.05, edge: float = 0.15, n: int = 20000, seed: int = 0):
    """Points on z = 0 in [-0.2, 0.2]^2 with a round hole of radius ``hole`` at the origin,
    cut at x = ``edge``."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.2, 0.2, (n, 2))
    xy = xy[(np.linalg.norm(xy, axis=1) > hole) & (xy[:, 0] < edge)]
    return np.c_[xy, np.zeros(len(xy))]


# -- loading ------------------------------------------------------------------------------


def test_scans_load_from_ply_obj_and_npz(tmp_path):
    rng = np.random.default_rng(0)
    points = rng.normal(0, 0.3, (500, 3)).astype(np.float32)
    labels = rng.integers(-1, len(SCAN_LABELS), 500)
    np.savez(tmp_path / "scan.npz", points=points, labels=labels, normals=np.ones_like(points))
    scan = load_scan(tmp_path / "scan.npz")
    assert_close(scan.points, points, atol=0.0)
    assert np.array_equal(scan.labels, labels) and scan.normals.shape == (500, 3)

    trimesh.PointCloud(points).export(tmp_path / "scan.ply")
    np.savetxt(tmp_path / "labels.txt", labels, fmt="%d")
    scan = load_scan(tmp_path / "scan.ply", labels=tmp_path / "labels.txt")
    assert_close(scan.points, points, atol=1e-6)
    assert np.array_equal(scan.labels, labels) and scan.normals is None

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    sphere.export(tmp_path / "scan.obj")
    np.save(tmp_path / "labels.npy", np.ones(len(sphere.vertices), np.int64))
    scan = load_scan(tmp_path / "scan.obj", labels=tmp_path / "labels.npy")
    assert scan.points.shape == sphere.vertices.shape
    assert_close(np.linalg.norm(scan.points, axis=1), np.full(len(scan.points), 0.5, np.float32),
                 atol=1e-5)
    # A mesh gives vertex normals: on a sphere, the radial direction.
    assert np.abs(np.einsum("ij,ij->i", scan.normals, scan.points / 0.5)).min() > 0.95

    joints = np.full((24, 3), np.nan)
    joints[0] = (0, 1, 0)
    np.save(tmp_path / "joints.npy", joints)
    assert np.isnan(load_joints(tmp_path / "joints.npy")[1:]).all()


def test_bad_files_give_errors_that_name_the_file(tmp_path):
    points = np.zeros((200, 3), np.float32)
    with pytest.raises(FileNotFoundError, match="missing.ply"):
        load_scan(tmp_path / "missing.ply")
    (tmp_path / "scan.xyz").write_text("1 2 3\n")
    with pytest.raises(ValueError, match=r"scan\.xyz.*unsupported"):
        load_scan(tmp_path / "scan.xyz")
    np.savez(tmp_path / "nopoints.npz", verts=points)
    with pytest.raises(ValueError, match=r"nopoints\.npz.*'points'.*verts"):
        load_scan(tmp_path / "nopoints.npz")
    (tmp_path / "broken.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(ValueError, match=r"broken\.ply"):
        load_scan(tmp_path / "broken.ply")
    np.savez(tmp_path / "flat.npz", points=np.zeros((200, 2)))
    with pytest.raises(ValueError, match=r"flat\.npz.*\(N, 3\)"):
        load_scan(tmp_path / "flat.npz")
    np.savez(tmp_path / "ok.npz", points=points)
    np.save(tmp_path / "short.npy", np.zeros(10, np.int64))
    with pytest.raises(ValueError, match=r"short\.npy.*\(200,\)"):
        load_scan(tmp_path / "ok.npz", labels=tmp_path / "short.npy")
    np.save(tmp_path / "unknown.npy", np.full(200, 42))
    with pytest.raises(ValueError, match=r"unknown\.npy.*\[42\]"):
        load_labels(tmp_path / "unknown.npy", 200)


# -- targets ------------------------------------------------------------------------------


def test_a_query_in_a_hole_is_unknown_and_one_beyond_an_edge_is_empty():
    cfg = TargetConfig()
    garment = garment_points(_plane_with_hole(), None, cfg)
    queries = np.array([[0.0, 0.0, 0.0],  # the hole's centre
                        [0.03, 0.0, 0.0],  # in the hole, off centre
                        [0.2, 0.0, 0.0],  # 5 cm beyond the edge
                        [0.0, 0.1, 0.001]])  # on the surface
    dist = disc_distance(queries, garment)
    # Discs: on the surface between points the distance is the 1 mm height, not the spacing.
    assert dist[3] == pytest.approx(0.001, abs=3e-4)
    assert dist[2] == pytest.approx(0.05, abs=3e-3)
    assert surrounded(queries[:3], dist[:3], garment, cfg).tolist() == [True, True, False]


def test_a_query_under_a_covering_layer_is_dropped():
    cfg = TargetConfig()
    pants = _plane_with_hole(hole=0.0)
    top = pants[pants[:, 1] > 0.0] + [0.0, 0.0, 0.02]  # a top 2 cm over the upper half
    points = np.concatenate([pants[pants[:, 1] <= 0.0], top])
    labels = np.r_[np.full((pants[:, 1] <= 0).sum(), SCAN_LABELS.index("pants")),
                   np.full(len(top), SCAN_LABELS.index("upper"))]
    body = np.array([[0.0, 0.0, -0.5]])
    scene = scene_index(points, labels, body, np.array([[0.0, 0.0, 1.0]]))
    garment = garment_points(points[labels == SCAN_LABELS.index("pants")], None, cfg)
    q = np.array([[0.0, 0.1, 0.019],  # just under the top, over the unseen pants
                  [0.0, -0.1, 0.005]])  # beside the visible pants
    target, known = garment_targets(q, "pants", garment, scene, cfg)
    assert known.tolist() == [False, True]
    assert target[1] == pytest.approx(0.005, abs=1e-3)
    _, known_top = garment_targets(q, "upper", garment_points(top, None, cfg), scene, cfg)
    assert known_top[0], "nothing covers a top: its queries are all known"


# -- the decoder's trunk --------------------------------------------------------------------


@needs_weights
def test_the_trunk_gives_the_decoders_distance_and_z_gradient(model, anny_body):
    from smplicit.scan.garment import frozen, point_features, trunk_constants, trunk_udf

    shape = anny_body.default_shape(1)
    code = model.prototype("t-shirt")
    rng = np.random.default_rng(1)
    lo, hi = (b.numpy() for b in model.box("upper", shape))
    points = torch.from_numpy(lo + (hi - lo) * rng.random((300, 3))).float()
    net = model.cluster("upper").decoder
    const = trunk_constants(net, model.cluster_verts("upper", shape))
    z_cut = code.z_cut[None].clone().requires_grad_(True)
    z_style = code.z_style[None].clone().requires_grad_(True)
    with frozen(net):
        fast = trunk_udf(net, const, z_cut, z_style, point_features(const, points))
        fast.sum().backward()
    grads = z_cut.grad.clone(), z_style.grad.clone()
    z_cut.grad = z_style.grad = None
    slow = model.forward("upper", z_cut, z_style, points[None], shape) * 10.0  # network units
    slow.sum().backward()
    assert_close(fast, slow.detach(), atol=2e-5)
    assert_close(grads[0], z_cut.grad, atol=1e-3, rtol=1e-4)
    assert_close(grads[1], z_style.grad, atol=1e-3, rtol=1e-4)
    assert all(p.requires_grad for p in net.parameters()), "frozen() must restore the flags"


# -- code recovery ------------------------------------------------------------------------


def _small_config(**changes):
    from smplicit.scan.fit import ScanFitConfig
    from smplicit.scan.garment import GarmentFitConfig
    from smplicit.scan.joint import JointFitConfig

    cfg = ScanFitConfig(mesh_resolution=64, joint=JointFitConfig(iterations=0),
                        garment=GarmentFitConfig(iterations=60, centres=3000, draws=8,
                                                 forward_candidates=40_000,
                                                 forward_queries=3000, race_iterations=10))
    return dataclasses.replace(cfg, **changes)


@needs_weights
def test_a_garment_is_recovered_from_a_scan_of_its_own_mesh(model, anny_body, one_thread):
    """A code that is no prototype (halfway between the T-shirt and the long sleeves),
    meshed by the model on a known posed body: its scan gives back its surface."""
    from smplicit.evaluation.metrics import chamfer_mm
    from smplicit.scan.body import BodyFit
    from smplicit.scan.outfit import fit_outfit, mesh_posed

    shape = anny_body.default_shape(1)
    pose = torch.zeros(1, 24, 3)
    pose[0, 16, 2], pose[0, 17, 2] = -0.6, 0.6  # arms lowered
    body = BodyFit(shape, pose, torch.zeros(1, 3), 0.0, "truth", None, 0.0)
    truth = SMPLicit.interpolate(model.prototype("t-shirt"), model.prototype("long-sleeves"), 0.5)
    true_mesh = mesh_posed(model, truth, body, 64)
    with torch.no_grad():
        body_v = anny_body(shape, pose).vertices[0].numpy()
    points, labels = scan_from_meshes([("upper", true_mesh.vertices, true_mesh.faces),
                                       ("skin", body_v, anny_body.faces.numpy())], 30000, seed=3)
    cfg = _small_config()
    outfit = fit_outfit(model, Scan(points.astype(np.float64), labels), body, cfg)
    assert list(outfit.codes) == ["upper"]
    fitted = outfit.meshes["upper"]
    mean = mesh_posed(model, model.mean_code("upper"), body, 64)
    err = chamfer_mm((fitted.vertices, fitted.faces), (true_mesh.vertices, true_mesh.faces),
                     20000).bidirectional_mean
    err_mean = chamfer_mm((mean.vertices, mean.faces), (true_mesh.vertices, true_mesh.faces),
                          20000).bidirectional_mean
    assert err < 3.0 and err < 0.5 * err_mean, (err, err_mean)
    assert outfit.codes["upper"].loss_mm < 2.0


# -- labels -------------------------------------------------------------------------------


@pytest.mark.parametrize("seed,lower", [(11, "long"), (12, "skirt")])
def test_missing_labels_are_assigned_to_the_right_garments(anny_body, seed, lower):
    from smplicit.scan.assign import AssignConfig, assign_labels

    scan = make_scan(anny_body, seed, "short", lower, ScanConfig(surface_points=30000))
    with torch.no_grad():
        body_v = anny_body(scan.shape, scan.pose, scan.transl).vertices[0].numpy()
    labels = assign_labels(scan.points.astype(np.float64), anny_body, scan.shape, body_v,
                           AssignConfig())
    lower_class = "skirt" if lower == "skirt" else "pants"
    for name, floor in (("upper", 0.85), (lower_class, 0.8), ("skin", 0.8)):
        truth = scan.labels == SCAN_LABELS.index(name)
        recall = np.mean(labels[truth] == SCAN_LABELS.index(name))
        assert recall >= floor, (name, recall)
    wrong = "pants" if lower == "skirt" else "skirt"
    assert np.mean(labels == SCAN_LABELS.index(wrong)) < 0.02


# -- surface step -------------------------------------------------------------------------


def test_the_surface_step_moves_a_mesh_onto_its_points_holes_included():
    from smplicit.scan.surface import SurfaceStepConfig, scan_to_mesh_mm, surface_step

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(20000, 3))
    pts = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    pts = pts[pts[:, 2] < 0.9] * 0.107  # a 7 mm larger sphere, a cap missing (a hole)
    garment = garment_points(pts, None, TargetConfig())
    before = scan_to_mesh_mm(pts, sphere.vertices, sphere.faces)
    moved = surface_step(sphere.vertices, sphere.faces, garment, SurfaceStepConfig(iterations=12))
    after = scan_to_mesh_mm(pts, moved, sphere.faces)
    assert before == pytest.approx(7.0, abs=0.3) and after < 1.0, (before, after)
    top = sphere.vertices[:, 2] > 0.099  # in the hole: no points there, it follows the rest
    assert np.linalg.norm(moved[top], axis=1).mean() > 0.103


def test_the_surface_step_stretches_a_mesh_over_points_beyond_its_rim():
    """A garment fitted 6 cm short (a closed tube, points down its wall 6 cm past its end):
    moving along the normals cannot reach them; the stretch pulls the rim over them."""
    from smplicit.scan.surface import SurfaceStepConfig, scan_to_mesh_mm, surface_step

    tube = trimesh.creation.cylinder(radius=0.1, height=0.2, sections=64)
    verts, faces = trimesh.remesh.subdivide_to_size(tube.vertices, tube.faces, max_edge=0.008)
    rng = np.random.default_rng(0)
    angle, z = rng.uniform(0, 2 * np.pi, 30000), rng.uniform(-0.1, 0.16, 30000)
    pts = np.stack([0.1 * np.cos(angle), 0.1 * np.sin(angle), z], 1)
    garment = garment_points(pts, None, TargetConfig())
    normal_only = surface_step(verts, faces, garment, SurfaceStepConfig(stretch=False))
    stretched = surface_step(verts, faces, garment, SurfaceStepConfig())
    assert scan_to_mesh_mm(pts, normal_only, faces) > 3.0
    assert scan_to_mesh_mm(pts, stretched, faces) < 1.0
    assert stretched[:, 2].max() > 0.155 and normal_only[:, 2].max() < 0.14
    wall = (np.abs(verts[:, 2]) < 0.08) & (np.linalg.norm(verts[:, :2], axis=1) > 0.099)
    radius = np.linalg.norm(stretched[wall, :2], axis=1)  # the wall the points lie on stays
    assert np.abs(radius - 0.1).max() < 0.002


# -- end to end (slow) --------------------------------------------------------------------


@pytest.mark.slow
@needs_weights
def test_the_body_fit_finds_the_pose_of_a_scan(anny_body, one_thread):
    from smplicit.scan.body import fit_body

    scan = make_scan(anny_body, 13, "short", "short", ScanConfig(surface_points=40000))
    fit = fit_body(anny_body, scan.points.astype(np.float64), scan.labels)
    with torch.no_grad():
        error = (anny_body(fit.shape, fit.pose, fit.transl).vertices
                 - anny_body(scan.shape, scan.pose, scan.transl).vertices).norm(dim=2).mean()
    assert float(error) < 0.025, float(error)


@pytest.mark.slow
@needs_weights
def test_the_cli_fits_an_unlabelled_scan_and_writes_its_outputs(tmp_path, anny_body):
    from smplicit.cli.fit_scan import main

    scan = make_scan(anny_body, 14, "long", "long", ScanConfig(surface_points=40000))
    np.savez(tmp_path / "scan.npz", points=scan.points)  # no labels
    assert main([str(tmp_path / "scan.npz"), "--out", str(tmp_path / "out"), "--resolution", "64",
                 "--threads", "2"]) == 0
    out = json.loads((tmp_path / "out" / "scan_fit.json").read_text())
    assert out["labels"]["source"] == "assigned"
    found = {g["class"]: g for g in out["garments"]}
    assert {"upper", "pants"} <= set(found), list(found)
    for g in found.values():
        d = g["scan_to_garment_mm"]
        assert d["after_surface_step"] < d["model"] and d["model"] < 15.0, d
    assert (tmp_path / "out" / "scan_fit.glb").stat().st_size > 1000
    assert np.load(tmp_path / "out" / "labels.npy").shape == (len(scan.points),)
    assert not list((tmp_path / "out").glob("*.tmp-*"))
