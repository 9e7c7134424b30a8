"""Rendering: safe variant choice, exact index pass vs analytic projection, RGB vs index pass."""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import assert_close
from scipy.ndimage import binary_erosion
from scipy.spatial import ConvexHull

from smplicit.geometry.camera import Camera, project_points
from smplicit.render import variant as variant_mod
from smplicit.render.render import (
    IndexPass,
    render_index,
    render_overlay,
    render_rgb,
    render_side_view,
    side_camera,
)
from smplicit.render.scene import (
    GroundPlane,
    LightRig,
    RenderMesh,
    RenderSettings,
    mesh_bounds,
    random_light_rig,
)
from smplicit.render.shapes import box_mesh

W, H = 128, 96


@pytest.fixture(scope="module")
def variant() -> str:
    """The variant this machine renders with; selected before anything imports mitsuba."""
    return variant_mod.select_variant()


@pytest.fixture(scope="module", params=["open3d", "mitsuba", "mitsuba-scalar"])
def index_backend(request, variant) -> dict:
    """Every index-pass implementation: open3d, Mitsuba with the selected variant, scalar."""
    if request.param == "mitsuba-scalar":
        return {"backend": "mitsuba", "variant": "scalar_rgb"}
    return {"backend": request.param}


@pytest.fixture(scope="module", params=["selected", "scalar_rgb"])
def rgb_variant(request, variant) -> str:
    return variant if request.param == "selected" else "scalar_rgb"


def _oblique_camera(**changes) -> Camera:
    cam = Camera.look_at((1.3, 1.0, 2.4), (0.0, 0.0, 0.0), fov_y_deg=45.0, width=W, height=H)
    return Camera(**dict(cam.to_dict(), **changes))


def _pixel_centres() -> np.ndarray:
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    return np.stack([jj, ii], -1)  # (H, W, 2) as (u, v)


# -- variant selection ----------------------------------------------------------------------
def test_selected_variant_renders_in_this_process(variant):
    assert variant in variant_mod.DEFAULT_PREFER
    mi = variant_mod.get_mitsuba(variant)
    assert mi.variant() == variant
    if variant.startswith("llvm_"):  # the libLLVM this process loaded is the verified one
        lib = variant_mod.loaded_llvm()
        assert lib and (variant_mod.llvm_version(lib) or 99) >= variant_mod.MIN_LLVM_VERSION
    img = render_rgb([box_mesh("cube")], _oblique_camera(), RenderSettings(spp=2, variant=variant))
    assert img.shape == (H, W, 3) and img.dtype == np.uint8


def test_probe_of_a_broken_llvm_fails_without_killing_us(tmp_path, variant):
    fake = tmp_path / "libLLVM-17.so"
    fake.write_bytes(b"not a shared library")
    ok, why = variant_mod.probe_variant("llvm_ad_rgb", str(fake))
    assert not ok and why
    llvm15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so"
    if os.path.exists(llvm15):  # the library known to abort on "Cannot select: fminimum"
        ok, why = variant_mod.probe_variant("llvm_ad_rgb", llvm15)
        assert not ok, why
        assert variant_mod.llvm_version(llvm15) == 15
        assert all(variant_mod.llvm_version(p) != 15 for p in variant_mod.llvm_candidates())


def test_fresh_process_pointed_at_a_bad_llvm_still_renders(tmp_path):
    """End to end in a clean interpreter (no disk cache, DRJIT_LIBLLVM_PATH at a library
    that aborts or cannot load): selection survives and the render succeeds."""
    llvm15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so"
    bad = llvm15 if os.path.exists(llvm15) else str(tmp_path / "libLLVM-15.so")
    if bad != llvm15:
        (tmp_path / "libLLVM-15.so").write_bytes(b"junk")
    code = ("from smplicit.render.render import render_rgb; "
            "from smplicit.render.scene import RenderSettings; "
            "from smplicit.render.shapes import box_mesh; "
            "from smplicit.render.variant import select_variant; "
            "from smplicit.geometry.camera import Camera; "
            "v = select_variant(); "
            "img = render_rgb([box_mesh('c')], Camera.look_at((1, 1, 3), (0, 0, 0), "
            "width=16, height=12), RenderSettings(spp=2)); print('VARIANT', v, img.shape)")
    env = {k: v for k, v in os.environ.items() if k != variant_mod.FORCE_ENV}
    env.update({variant_mod.LLVM_ENV: bad, "XDG_CACHE_HOME": str(tmp_path / "cache")})
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "(12, 16, 3)" in proc.stdout
    chosen = proc.stdout.split("VARIANT")[1].split()[0]
    assert chosen in variant_mod.DEFAULT_PREFER


def test_fallback_to_scalar_logs_why(monkeypatch, caplog, variant):
    monkeypatch.setattr(variant_mod, "_usable_cache", {})
    monkeypatch.setattr(variant_mod, "_selected", {})
    monkeypatch.delenv(variant_mod.FORCE_ENV, raising=False)
    monkeypatch.setattr(variant_mod, "probe_variant", lambda *a, **k: (False, "simulated abort"))
    with caplog.at_level(logging.WARNING, logger=variant_mod.__name__):
        chosen = variant_mod.select_variant(use_disk_cache=False)
    assert chosen == "scalar_rgb"
    assert "simulated abort" in caplog.text and "scalar_rgb" in caplog.text


def test_llvm_version_parsing():
    assert variant_mod.llvm_version("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert variant_mod.llvm_version("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert variant_mod.llvm_version("/nowhere/libLLVM-14.0.6.so.1") == 14
    assert variant_mod.llvm_version("/nowhere/llvm-18/lib/libLLVM.so") == 18


# -- index pass -------------------------------------------------------------------------------
def test_cube_silhouette_matches_analytic_projection(index_backend):
    cube = box_mesh("cube", (0.05, -0.02, 0.0), (1.0, 1.0, 1.0))
    cam = _oblique_camera(cx=58.3, cy=51.1)
    idx = render_index([cube], cam, **index_backend)
    assert idx.mesh_index.shape == (H, W) and idx.mesh_index.dtype == np.int32
    assert idx.depth.dtype == np.float32
    uv, depth = project_points(torch.tensor(cube.vertices[None], dtype=torch.float64), cam)
    assert (depth > 0).all()
    hull = ConvexHull(uv[0].numpy())  # a convex body projects to its vertices' hull
    inside = (_pixel_centres() @ hull.equations[:, :2].T + hull.equations[:, 2] <= 0).all(-1)
    mask = idx.mesh_index == 0
    iou = (mask & inside).sum() / (mask | inside).sum()
    assert iou >= 0.99, iou
    assert np.isinf(idx.depth[~mask]).all() and (idx.mesh_index[~mask] == -1).all()


def test_nearer_mesh_wins_and_depth_is_exact(index_backend):
    cam = Camera(fx=120.0, fy=120.0, cx=W / 2, cy=H / 2, width=W, height=H, R=np.eye(3),
                 t=(0.0, 0.0, 0.0))
    far = _quad("far", (0.0, 0.0, 2.9), (2.0, 1.5))
    near = _quad("near", (0.3, 0.1, 1.5), (0.4, 0.3))
    idx = render_index([far, near], cam, **index_backend)
    uv, _ = project_points(torch.tensor([[[0.3, 0.1, 1.5], [-0.6, -0.4, 2.9]]]), cam)
    (un, vn), (uf, vf) = uv[0].floor().int().tolist()
    assert idx.mesh_index[vn, un] == 1 and idx.mesh_index[vf, uf] == 0
    assert abs(idx.depth[vn, un] - 1.5) < 1e-3 and abs(idx.depth[vf, uf] - 2.9) < 1e-3
    near_px, far_px = idx.mesh_index == 1, idx.mesh_index == 0
    assert near_px.sum() > 50 and far_px.sum() > 1000
    assert np.abs(idx.depth[near_px] - 1.5).max() < 1e-3
    assert np.abs(idx.depth[far_px] - 2.9).max() < 1e-3


def test_splatted_points_cover_the_mesh_and_the_nearer_cloud_wins():
    """Points of two spheres, splatted with discs about their spacing, give each sphere's
    ray-cast silhouette (an offset sphere half behind the other), nearer points in front;
    a cloud partly off the picture still covers its pixels inside it."""
    from smplicit.render.shapes import sphere_mesh
    from smplicit.render.splat import splat_index

    cam = Camera(fx=120.0, fy=120.0, cx=W / 2, cy=H / 2, width=W, height=H, R=np.eye(3),
                 t=(0.0, 0.0, 0.0))
    near = sphere_mesh("near", (-0.1, 0.0, 2.0), 0.3, rings=48, segments=96)
    far = sphere_mesh("far", (0.25, 0.05, 2.6), 0.35, rings=48, segments=96)
    edge = sphere_mesh("edge", (1.3, 0.0, 2.0), 0.3, rings=48, segments=96)
    exact = render_index([near, far, edge], cam)
    splat = splat_index([m.vertices for m in (near, far, edge)], cam, radius_m=0.03)
    assert splat.mesh_index.shape == (H, W) and splat.backend == "splat"
    for i in range(3):
        a, b = exact.mesh_index == i, splat.mesh_index == i
        assert a.sum() > 100
        assert (a & b).sum() / (a | b).sum() >= 0.85, i
    agree = (exact.mesh_index >= 0) & (splat.mesh_index == exact.mesh_index)
    assert np.median(np.abs(splat.depth[agree] - exact.depth[agree])) < 0.05  # nearest in a disc
    assert splat_index([near.vertices + (0, 0, -5.0)], cam).mesh_index.max() == -1  # behind


def test_a_window_casts_only_its_pixels(index_backend):
    """``window=`` gives the full pass's labels and depths inside it, background outside."""
    cam = Camera(fx=120.0, fy=120.0, cx=W / 2, cy=H / 2, width=W, height=H, R=np.eye(3),
                 t=(0.0, 0.0, 0.0))
    meshes = [_quad("far", (0.0, 0.0, 2.9), (2.0, 1.5)), _quad("near", (0.3, 0.1, 1.5), (0.4, 0.3))]
    full = render_index(meshes, cam, **index_backend)
    top, bottom, left, right = 10, H - 7, -5, W // 2  # a side past the image is clipped
    part = render_index(meshes, cam, window=(top, bottom, left, right), **index_backend)
    inside = np.zeros((H, W), bool)
    inside[top:bottom, :right] = True
    assert (full.mesh_index[inside] >= 0).any() and (full.mesh_index[~inside] >= 0).any()
    np.testing.assert_array_equal(part.mesh_index[inside], full.mesh_index[inside])
    np.testing.assert_array_equal(part.depth[inside], full.depth[inside])
    assert (part.mesh_index[~inside] == -1).all() and np.isinf(part.depth[~inside]).all()


def _quad(name: str, center, size) -> RenderMesh:
    """Rectangle facing the camera (normal along world z), two triangles."""
    x, y = size[0] / 2, size[1] / 2
    verts = np.array([[-x, -y, 0], [x, -y, 0], [x, y, 0], [-x, y, 0]]) + np.asarray(center)
    return RenderMesh(name, verts, np.array([[0, 1, 2], [0, 2, 3]]))


def _tilted_grid(n: int = 21) -> tuple[RenderMesh, np.ndarray]:
    """A 1.2 x 0.9 m grid of (n x n) vertices tilted 40 degrees about world Y, plane normal."""
    s, t = np.meshgrid(np.linspace(-0.6, 0.6, n), np.linspace(-0.45, 0.45, n))
    a = math.radians(40.0)
    verts = np.stack([s * math.cos(a), t, s * math.sin(a)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    q = i * n + j
    faces = np.concatenate([np.stack([q, q + 1, q + n], -1), np.stack([q + 1, q + n + 1, q + n],
                                                                      -1)]).reshape(-1, 3)
    return RenderMesh("grid", verts, faces, (0.9, 0.9, 0.2)), np.array([-math.sin(a), 0,
                                                                        math.cos(a)])


def test_projected_vertices_hit_their_mesh_with_offset_principal_point(index_backend):
    grid, normal = _tilted_grid()
    eye = np.array([0.2, 0.3, 1.8])
    cam = Camera(**dict(Camera.look_at(eye, (0.0, 0.0, 0.0), width=W, height=H).to_dict(),
                        fx=100.0, fy=93.0, cx=51.7, cy=55.2))
    idx = render_index([grid], cam, **index_backend)
    uv, depth = project_points(torch.tensor(grid.vertices[None], dtype=torch.float64), cam)
    uv, depth = uv[0].numpy(), depth[0].numpy()
    interior = np.ones((21, 21), bool)
    interior[[0, -1], :] = interior[:, [0, -1]] = False
    ok = interior.ravel() & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    assert ok.sum() > 200
    cols, rows = np.floor(uv[ok]).astype(int).T
    assert (idx.mesh_index[rows, cols] == 0).all()
    # depth at the pixel centre: the plane n.X = 0 seen along the centre's ray
    rays = np.stack([(cols + 0.5 - cam.cx) / cam.fx, (rows + 0.5 - cam.cy) / cam.fy,
                     np.ones(len(rows))], -1)
    n_cam = cam.R_array @ normal
    expect = (n_cam @ cam.t_array) / (rays @ n_cam)
    assert np.abs(idx.depth[rows, cols] - expect).max() < 1e-3
    assert np.abs(idx.depth[rows, cols] - depth[ok]).max() < 0.05  # same surface


def test_index_backends_agree_on_every_pixel(variant):
    meshes = [box_mesh("a", (0.0, 0.0, 0.0), (0.8, 0.6, 0.7), yaw_deg=20.0),
              box_mesh("b", (0.3, 0.25, 0.4), (0.4, 0.4, 0.4), yaw_deg=-35.0),
              _tilted_grid()[0]]
    cam = _oblique_camera(cx=70.2, cy=40.9)
    ref = render_index(meshes, cam, backend="mitsuba")
    fast = render_index(meshes, cam, backend="open3d")
    assert ref.backend.startswith("mitsuba:") and fast.backend == "open3d"
    assert (ref.mesh_index != fast.mesh_index).sum() <= 2  # ties on shared edges at most
    same = (ref.mesh_index == fast.mesh_index) & (ref.mesh_index >= 0)
    assert np.abs(ref.depth[same] - fast.depth[same]).max() < 1e-4
    assert set(np.unique(ref.mesh_index)) == {-1, 0, 1, 2}


# -- RGB pass ---------------------------------------------------------------------------------
def test_rgb_covers_exactly_the_index_pass(rgb_variant):
    meshes = [box_mesh("a", (0.0, 0.0, 0.0), (0.8, 0.6, 0.7), (0.9, 0.5, 0.3), 20.0),
              box_mesh("b", (0.5, 0.3, 0.4), (0.3, 0.3, 0.3), (0.3, 0.8, 0.4), -35.0)]
    cam = _oblique_camera(cx=72.6, cy=41.3)  # principal point well off centre
    sky_only = LightRig(env_radiance=(1.0, 1.0, 1.0))  # every camera path that hits gets light
    img = render_rgb(meshes, cam, RenderSettings(spp=8, background=(0.0, 0.0, 0.0),
                                                 variant=rgb_variant), lights=sky_only)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    idx = render_index(meshes, cam)
    hit = idx.mesh_index >= 0
    drawn = img.max(-1) > 0
    assert drawn[binary_erosion(hit)].all()  # every pixel fully inside is shaded
    # pixels two away from any hit centre are background (one away: a silhouette corner can
    # poke into a pixel whose own and neighbours' centres all miss)
    assert not drawn[binary_erosion(~hit, iterations=2)].any()
    assert ((drawn ^ hit).sum()) < 0.05 * hit.sum()


def test_mitsuba_draws_a_point_where_project_points_puts_it(rgb_variant):
    cam = Camera(fx=140.0, fy=140.0, cx=44.4, cy=61.7, width=W, height=H, R=np.eye(3),
                 t=(0.0, 0.0, 0.0))
    for target in ([0.25, -0.15, 2.0], [-0.2, 0.1, 1.5]):
        square = box_mesh("dot", target, (0.04, 0.04, 0.001), (1.0, 1.0, 1.0))
        img = render_rgb([square], cam, RenderSettings(spp=64, background=(0.0, 0.0, 0.0),
                                                       variant=rgb_variant))
        weight = img.astype(np.float64).sum(-1)
        centroid = (_pixel_centres() * weight[..., None]).sum((0, 1)) / weight.sum()
        uv, _ = project_points(torch.tensor([[target]], dtype=torch.float64), cam)
        assert np.abs(centroid - uv[0, 0].numpy()).max() < 0.5, (centroid, uv)


def test_rgb_with_ground_lights_and_side_view(variant):
    mesh = box_mesh("slab", (0.0, 0.5, 0.0), (0.9, 0.6, 0.08), (0.8, 0.2, 0.2))
    cam = Camera.look_at((0.0, 0.9, 2.5), (0.0, 0.5, 0.0), width=W, height=H)
    lights = random_light_rig(7, mesh_bounds([mesh]), cam)
    assert lights == random_light_rig(7, mesh_bounds([mesh]), cam)  # seeded
    img = render_rgb([mesh], cam, RenderSettings(spp=4, seed=3), lights, GroundPlane())
    assert img[-1].mean() > 10  # the floor is lit
    again = render_rgb([mesh], cam, RenderSettings(spp=4, seed=3), lights, GroundPlane())
    assert (img == again).all()  # the sampler seed makes renders reproducible
    side = render_side_view([mesh], cam, settings=RenderSettings(spp=2, background=(1.0, 1.0, 1.0)))
    assert side.shape == (H, W, 3)
    front_px = (render_index([mesh], cam).mesh_index == 0).sum()
    side_px = (render_index([mesh], side_camera([mesh], cam)).mesh_index == 0).sum()
    assert side_px < 0.3 * front_px  # the thin slab seen edge-on


def test_merged_meshes_shade_as_the_separate_ones(variant, monkeypatch):
    """render_rgb draws its meshes as one smooth and one faceted Mitsuba mesh: the image is
    the one of the meshes drawn separately (flat colours, vertex colours, faceted)."""
    from smplicit.render import render as render_mod
    from smplicit.render.scene import merge_for_shading
    from smplicit.render.shapes import sphere_mesh

    ball = sphere_mesh("ball", (-0.35, 0.1, 0.0), 0.3, (0.2, 0.4, 0.9))
    painted = sphere_mesh("painted", (0.35, 0.1, 0.1), 0.25)
    painted = RenderMesh("painted", painted.vertices, painted.faces, vertex_colors=np.clip(
        0.5 + painted.vertices - painted.vertices.mean(0), 0.0, 1.0))
    meshes = [ball, painted, box_mesh("box", (0.0, -0.35, 0.0), (0.9, 0.2, 0.5),
                                      (0.8, 0.6, 0.2), 15.0),
              box_mesh("lid", (0.0, 0.45, -0.3), (0.3, 0.1, 0.3), (0.9, 0.1, 0.1))]
    merged = merge_for_shading(meshes)
    assert [m.smooth for m in merged] == [True, False]
    assert sum(len(m.faces) for m in merged) == sum(len(m.faces) for m in meshes)
    cam = _oblique_camera()
    settings = RenderSettings(spp=8, background=(1.0, 1.0, 1.0), variant=variant)
    one = render_rgb(meshes, cam, settings)
    monkeypatch.setattr(render_mod, "merge_for_shading", lambda m: m)
    apart = render_rgb(meshes, cam, settings)
    diff = np.abs(one.astype(int) - apart.astype(int)).max(-1)
    assert (one != 255).any(-1).mean() > 0.1  # the scene is in the picture
    assert (diff > 3).mean() < 1e-3, diff.max()


def test_overlay_blends_labelled_pixels_only():
    image = np.full((4, 5, 3), 100, np.uint8)
    labels = -np.ones((4, 5), np.int32)
    labels[1, 2], labels[3, 4] = 0, 1
    idx = IndexPass(labels, np.where(labels >= 0, 1.0, np.inf).astype(np.float32), "test")
    out = render_overlay(image, idx, colors=[(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)], alpha=0.5)
    assert out.dtype == np.uint8 and out.shape == image.shape
    assert_close(out[1, 2], np.array([178, 50, 50], np.uint8), atol=0)
    assert_close(out[3, 4], np.array([50, 50, 178], np.uint8), atol=0)
    assert (out[labels < 0] == 100).all()


def test_bad_inputs_raise_clear_errors(variant):
    with pytest.raises(ValueError, match="face indices"):
        RenderMesh("bad", np.zeros((3, 3)), np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match="color"):
        RenderMesh("bad", np.zeros((3, 3)), np.array([[0, 1, 2]]), (2.0, 0.0, 0.0))
    cube = box_mesh("cube")
    with pytest.raises(ValueError, match="square pixels"):
        render_rgb([cube], _oblique_camera(fy=100.0), RenderSettings(spp=1))
    with pytest.raises(ValueError, match="background"):
        RenderSettings(spp=1, background=(255, 255, 255))
    with pytest.raises(ValueError, match="spp"):
        RenderSettings(spp=0)
    with pytest.raises(ValueError, match="RenderMesh"):
        render_index([], _oblique_camera())
