"""Narrow-band UDF meshing on analytic fields: accuracy, agreement with dense, evaluations."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from smplicit.core.meshing import (
    MeshResult,
    UDFMeshing,
    drop_small_components,
    laplacian_smooth,
    mesh_udf,
    mesh_udf_dense,
    mirror_x,
)
from smplicit.core.network import UDF_UNITS_PER_METRE, DecoderConfig, GarmentDecoder
from smplicit.core.udf_eval import FoldedDecoder

UNIT_BOX = ([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])  # metres
UPPER_BOX = ([-0.8, -0.4, -0.3], [0.8, 0.6, 0.3])  # official upper-body box, metres


# --- Analytic fields (metres in, metres out), also used by benchmarks/bench_meshing.py ----


def sphere_udf(radius: float, centre=(0.0, 0.0, 0.0)):
    """|‖p - c‖ - r|: the UDF of a sphere surface."""
    c = torch.tensor(centre)
    return lambda p: ((p - c).norm(dim=1) - radius).abs()


def disc_udf(radius: float):
    """UDF of the disc {z = 0, x^2 + y^2 <= r^2}, an open surface with a boundary."""

    def udf(p):
        outside = torch.clamp(p[:, :2].norm(dim=1) - radius, min=0.0)
        return torch.sqrt(p[:, 2] ** 2 + outside**2)

    return udf


def open_cylinder_udf(p, centre, axis: int, radius: float, half_length: float):
    """UDF of an open (uncapped) circular cylinder surface; p (N, 3), metres."""
    q = p - torch.tensor(centre)
    t = q[:, axis]
    radial = torch.cat([q[:, :axis], q[:, axis + 1 :]], dim=1).norm(dim=1)
    beyond = torch.clamp(t.abs() - half_length, min=0.0)
    return torch.sqrt((radial - radius) ** 2 + beyond**2)


def tshirt_udf(p):
    """A T-shirt-sized open surface in the upper-body box: a torso tube (radius 0.17 m,
    0.62 m tall) and two sleeves (radius 0.065 m, 0.26 m long); about 0.9 m^2."""
    torso = open_cylinder_udf(p, (0.0, -0.04, 0.0), 1, 0.17, 0.31)
    left = open_cylinder_udf(p, (0.30, 0.19, 0.0), 0, 0.065, 0.13)
    right = open_cylinder_udf(p, (-0.30, 0.19, 0.0), 0, 0.065, 0.13)
    return torch.minimum(torso, torch.minimum(left, right))


class CountingField:
    """Wraps a field and records how many points it saw and the largest call."""

    def __init__(self, fn):
        self.fn, self.points, self.largest_call = fn, 0, 0

    def __call__(self, p):
        assert p.dtype == torch.float32 and p.ndim == 2 and p.shape[1] == 3
        self.points += len(p)
        self.largest_call = max(self.largest_call, len(p))
        return self.fn(p)


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    return float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


# --- Accuracy on analytic fields ---------------------------------------------------------


def test_sphere_shell_vertices_at_r_plus_minus_iso():
    radius, iso, res = 0.3, 0.01, 64
    mesh = mesh_udf(sphere_udf(radius), *UNIT_BOX, UDFMeshing(resolution=res, iso=iso, coarse=16))
    assert mesh.vertices.dtype == np.float32 and mesh.faces.dtype == np.int64
    dist = np.linalg.norm(mesh.vertices, axis=1)
    err = np.abs(np.abs(dist - radius) - iso)
    spacing = 1.0 / res
    assert err.max() < 0.15 * spacing  # linear interpolation across the kink, at worst
    assert np.median(err) < 0.01 * spacing
    outer, inner = dist > radius, dist < radius  # the shell's two sheets
    assert outer.sum() > 1000 and inner.sum() > 1000
    tm = mesh.to_trimesh()
    assert tm.is_watertight
    # Normals point to increasing UDF: outward on the outer sheet, inward on the inner.
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    facing = (tm.face_normals * centres).sum(axis=1)
    on_outer = np.linalg.norm(centres, axis=1) > radius
    assert (facing[on_outer] > 0).all() and (facing[~on_outer] < 0).all()
    expected = 4.0 / 3.0 * np.pi * ((radius + iso) ** 3 - (radius - iso) ** 3)
    assert tm.volume == pytest.approx(expected, rel=0.03)


def test_open_disc_meshes_to_a_thin_closed_shell():
    radius, iso = 0.3, 0.01
    udf = disc_udf(radius)
    mesh = mesh_udf(udf, *UNIT_BOX, UDFMeshing(resolution=64, iso=iso, coarse=16))
    err = (udf(torch.from_numpy(mesh.vertices)) - iso).abs()
    assert err.max() < 0.15 / 64 and err.median() < 1e-4
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    np.testing.assert_allclose(hi, [radius + iso, radius + iso, iso], atol=1.5 / 64)
    np.testing.assert_allclose(lo, -hi, atol=1e-3)
    tm = mesh.to_trimesh()
    assert tm.is_watertight and len(tm.split(only_watertight=False)) == 1
    assert tm.volume == pytest.approx(np.pi * radius**2 * 2 * iso, rel=0.1)


def test_tiny_components_are_dropped():
    iso = 0.01
    corner = -0.5 + 58 / 64  # a grid sample, so the 1-cell speck is seen
    big, speck = sphere_udf(0.3), sphere_udf(0.0, centre=(corner,) * 3)  # a point: tiny ball
    field = lambda p: torch.minimum(big(p), speck(p))
    kept = mesh_udf(field, *UNIT_BOX, UDFMeshing(resolution=64, iso=iso, coarse=16))
    everything = mesh_udf(
        field, *UNIT_BOX, UDFMeshing(resolution=64, iso=iso, coarse=16, min_component_ratio=0.0)
    )
    near_speck = lambda m: (np.linalg.norm(m.vertices - corner, axis=1) < 0.05).sum()
    assert near_speck(everything) > 0 and near_speck(kept) == 0
    # Both sheets of the big shell survive (the inner has ~80% of the outer's faces).
    assert len(kept.to_trimesh().split(only_watertight=False)) == 2
    assert kept.faces.max() == len(kept.vertices) - 1  # unreferenced vertices removed


def test_drop_small_components_by_face_ratio():
    verts = np.random.default_rng(0).normal(size=(7, 3))
    faces = np.array([[0, 1, 2], [0, 2, 3], [1, 2, 3], [4, 5, 6]])  # 3 faces + 1 face
    v, f = drop_small_components(verts, faces, 0.5)
    assert f.shape == (3, 3) and len(v) == 4
    np.testing.assert_array_equal(v[f], verts[faces[:3]])
    v, f = drop_small_components(verts, faces, 0.3)
    assert f.shape == (4, 3)


# --- Narrow band against dense, evaluations and memory -----------------------------------


@pytest.mark.parametrize(
    ("field", "box", "res", "coarse", "iso"),
    [
        (sphere_udf(0.3), UNIT_BOX, 64, 8, 0.01),
        (disc_udf(0.25), UNIT_BOX, 64, 16, 0.012),
        (tshirt_udf, UPPER_BOX, 64, 16, 0.015),
    ],
)
def test_narrow_band_matches_dense(field, box, res, coarse, iso):
    band = mesh_udf(field, *box, UDFMeshing(resolution=res, iso=iso, coarse=coarse))
    dense = mesh_udf_dense(field, *box, UDFMeshing(resolution=res, iso=iso))
    assert band.vertices.shape == dense.vertices.shape
    assert band.faces.shape == dense.faces.shape
    assert chamfer(band.vertices, dense.vertices) < 1e-6
    assert band.num_evaluated < 0.5 * dense.num_evaluated


def test_evaluations_are_chunked_and_far_below_the_grid():
    field = CountingField(tshirt_udf)
    res = 128
    cfg = UDFMeshing(resolution=res, iso=0.008, coarse=32, chunk_size=10_000)
    mesh = mesh_udf(field, *UPPER_BOX, cfg)
    assert len(mesh.faces) > 50_000
    assert mesh.num_evaluated == field.points
    assert field.largest_call <= 10_000
    assert field.points < 0.15 * (res + 1) ** 3


def test_smoothing_keeps_topology_and_the_surface():
    radius, iso = 0.3, 0.01
    raw = mesh_udf(sphere_udf(radius), *UNIT_BOX, UDFMeshing(resolution=64, iso=iso, coarse=16))
    smooth = mesh_udf(
        sphere_udf(radius),
        *UNIT_BOX,
        UDFMeshing(resolution=64, iso=iso, coarse=16, smooth_iterations=5),
    )
    np.testing.assert_array_equal(smooth.faces, raw.faces)
    assert np.isfinite(smooth.vertices).all()
    dist = np.abs(np.linalg.norm(smooth.vertices, axis=1) - radius)
    assert np.abs(dist - iso).max() < 0.5 / 64  # moved less than half a cell


def test_laplacian_smooth_moves_a_vertex_to_its_neighbours_mean():
    ring = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)
    verts = np.vstack([[0.0, 0.0, 1.0], ring])  # apex 0 above a square
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    out = laplacian_smooth(verts, faces, iterations=1, lamb=1.0)
    np.testing.assert_allclose(out[0], [0.0, 0.0, 0.0], atol=1e-12)


def test_empty_field_gives_an_empty_mesh():
    cfg = UDFMeshing(resolution=32, iso=0.01, coarse=8)
    mesh = mesh_udf(lambda p: torch.ones(len(p)), *UNIT_BOX, cfg)
    assert mesh.vertices.shape == (0, 3) and mesh.faces.shape == (0, 3)
    assert mesh.num_evaluated == 9**3  # only the coarse grid


def test_bad_arguments_raise():
    field = sphere_udf(0.3)
    with pytest.raises(ValueError, match="power of two"):
        mesh_udf(field, *UNIT_BOX, UDFMeshing(resolution=96, coarse=32))
    with pytest.raises(ValueError, match="multiple of coarse"):
        mesh_udf(field, *UNIT_BOX, UDFMeshing(resolution=100, coarse=32))
    with pytest.raises(ValueError, match="iso must be > 0"):
        mesh_udf(field, *UNIT_BOX, UDFMeshing(resolution=32, iso=0.0, coarse=8))
    with pytest.raises(ValueError, match=r"box_min must have shape \(3,\)"):
        mesh_udf(field, [0, 0], [1, 1, 1])
    with pytest.raises(ValueError, match="must exceed box_min"):
        mesh_udf(field, [0, 0, 0], [1, 0, 1])
    with pytest.raises(ValueError, match=r"udf_fn must map"):
        mesh_udf(lambda p: p, *UNIT_BOX, UDFMeshing(resolution=32, coarse=8))


# --- Mirror and the decoder --------------------------------------------------------------


def test_mirror_x_keeps_normals_outward():
    mesh = mesh_udf(
        sphere_udf(0.1, centre=(0.2, 0.0, 0.0)),
        *UNIT_BOX,
        UDFMeshing(resolution=32, iso=0.03, coarse=8),
    )
    mirrored = mirror_x(mesh)
    assert isinstance(mirrored, MeshResult)
    np.testing.assert_array_equal(mirrored.vertices[:, 0], -mesh.vertices[:, 0])
    np.testing.assert_array_equal(mirrored.vertices[:, 1:], mesh.vertices[:, 1:])
    np.testing.assert_array_equal(mirrored.faces, mesh.faces[:, ::-1])
    a, b = mesh.to_trimesh(), mirrored.to_trimesh()
    assert b.volume == pytest.approx(a.volume, rel=1e-6) and a.volume > 0
    assert b.centroid[0] == pytest.approx(-a.centroid[0], abs=1e-6)


def test_decoder_field_meshes_like_dense():
    torch.manual_seed(0)
    cfg = DecoderConfig(2, 3, 20)
    net = GarmentDecoder(cfg)
    verts = 0.2 * torch.randn(1, cfg.num_clusters, 3)
    with torch.no_grad():
        folded = FoldedDecoder.from_network(net, verts, torch.randn(1, 2), torch.randn(1, 3))
    raw = folded.udf_fn()
    level = float(torch.quantile(raw(torch.rand(4000, 3) - 0.5), 0.3))  # a level it crosses
    iso = 0.01
    field = lambda p: raw(p) - level + iso
    # A random network has no distance slope bound: a generous one, checked against dense.
    band = mesh_udf(
        field,
        *UNIT_BOX,
        UDFMeshing(
            resolution=32,
            iso=iso,
            coarse=8,
            lipschitz=UDF_UNITS_PER_METRE,
            band_margin=10.0,
        ),
    )
    dense = mesh_udf_dense(field, *UNIT_BOX, UDFMeshing(resolution=32, iso=iso))
    assert len(band.faces) > 100
    assert band.faces.shape == dense.faces.shape


def test_truncated_field_with_truncation_and_dilation_matches_dense():
    cutoff, iso = 0.01, 0.008  # a 10 mm-clamped field, metres

    def clamped(p):
        return torch.clamp(tshirt_udf(p), max=cutoff)

    dense = mesh_udf_dense(clamped, *UPPER_BOX, UDFMeshing(resolution=128, iso=iso))
    field = CountingField(clamped)
    band = mesh_udf(
        field,
        *UPPER_BOX,
        UDFMeshing(resolution=128, iso=iso, coarse=32, truncation=cutoff, dilate=2),
    )
    assert band.vertices.shape == dense.vertices.shape
    assert chamfer(band.vertices, dense.vertices) < 1e-6
    assert field.points < 0.2 * dense.num_evaluated
    with pytest.raises(ValueError, match="truncation must exceed iso"):
        mesh_udf(clamped, *UPPER_BOX, UDFMeshing(resolution=32, iso=iso, coarse=8, truncation=iso))


def test_dilation_per_level():
    """A tuple dilates each refinement level by its own number of rings (the last repeats):
    (2, 2) is 2; (2, 0) refines between 0 and 2 rings' worth of cells."""
    cutoff, iso = 0.01, 0.008

    def clamped(p):
        return torch.clamp(tshirt_udf(p), max=cutoff)

    def band(dilate):
        cfg = UDFMeshing(
            resolution=128, iso=iso, coarse=32, truncation=cutoff, dilate=dilate, track=False
        )
        return mesh_udf(clamped, *UPPER_BOX, cfg)

    two, twice, first, none = band(2), band((2, 2)), band((2, 0)), band(0)
    assert twice.num_evaluated == two.num_evaluated
    assert np.array_equal(twice.faces, two.faces)
    assert none.num_evaluated < first.num_evaluated < two.num_evaluated
    for bad in ((), (1, -1)):
        with pytest.raises(ValueError, match="dilate must be"):
            band(bad)


def test_surface_tracking_needs_no_rings_and_fewer_points():
    """The last level tracked from what the band found gives the dense mesh of a truncated
    field without the rings the untracked band needs, from fewer evaluations."""
    cutoff, iso = 0.01, 0.008

    def clamped(p):
        return torch.clamp(tshirt_udf(p), max=cutoff)

    dense = mesh_udf_dense(clamped, *UPPER_BOX, UDFMeshing(resolution=128, iso=iso))
    kwargs = {"resolution": 128, "iso": iso, "coarse": 32, "truncation": cutoff}
    tracked = mesh_udf(clamped, *UPPER_BOX, UDFMeshing(dilate=0, **kwargs))
    ringed = mesh_udf(clamped, *UPPER_BOX, UDFMeshing(dilate=2, track=False, **kwargs))
    for band in (tracked, ringed):
        assert band.faces.shape == dense.faces.shape
        assert chamfer(band.vertices, dense.vertices) < 1e-6
    assert tracked.num_evaluated < 0.6 * ringed.num_evaluated
