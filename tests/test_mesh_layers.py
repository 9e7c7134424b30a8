"""Layer resolution on analytic shells, and the ``mesh_layers`` stage on one Anny person.

The geometry tests use a sphere "body" (radius 0.30 m) and concentric "garment" shells;
the stage test uses randomly initialised garment decoders exported to a tmp folder, whose
output bias is shifted so that the iso level cuts through the meshing box (a random decoder
is nearly linear there: each garment is a tilted sheet through the body, which exercises
every step of the plumbing and the layer resolution).
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch
import trimesh

from pipeline import Graph, Item, Runner, StageStatus
from pipeline.artifacts import read_artifact, write_artifact
from smplicit.core.dressing import body_inside_again
from smplicit.core.model import GarmentModelConfig
from smplicit.fitting.outline_refine import OutlineConfig
from smplicit.geometry.layers import (
    edge_lengths,
    layer_clearance,
    layer_offsets,
    normal_offsets,
    pull_under_layers,
    push_outside,
    push_over_layers,
    vertex_normals,
)
from stages.common import garment_model
from stages.mesh_export import layered_from_npz

CLEARANCE = 0.003
BODY_R, INNER_R, OUTER_R = 0.30, 0.35, 0.40


# -- analytic geometry ------------------------------------------------------------------------
def sphere(radius: float, subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


@pytest.fixture(scope="module")
def body_sphere():
    verts, faces = sphere(BODY_R, 5)  # 10242 vertices, ~1.1 cm apart
    return verts, verts / np.linalg.norm(verts, axis=1, keepdims=True), faces


def radii(v: np.ndarray) -> np.ndarray:
    return np.linalg.norm(v, axis=1)


def scaled(v: np.ndarray, mask: np.ndarray, radius: float) -> np.ndarray:
    out = v.copy()
    out[mask] *= radius / radii(v[mask])[:, None]
    return out


def push_outside_reference(vertices, surface, normals, clearance):
    """Literal push_outside: one vertex at a time, brute-force nearest surface vertex."""
    clearance = np.broadcast_to(np.asarray(clearance, np.float64), (len(surface),))
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    out = np.array(vertices, np.float64)
    for i, v in enumerate(out):
        s = int(np.argmin(((surface - v) ** 2).sum(1)))
        offset = float((v - surface[s]) @ unit[s])
        if offset < clearance[s]:
            out[i] = v + (clearance[s] - offset) * unit[s]
    return out


def test_vertex_normals_of_a_sphere_point_outwards(body_sphere):
    verts, radial, faces = body_sphere
    normals = vertex_normals(verts, faces)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert np.einsum("ij,ij->i", normals, radial).min() > np.cos(np.radians(2.0))


def test_push_outside_on_a_plane_is_exact():
    xs = np.linspace(-1.0, 1.0, 21)
    plane = np.stack(np.meshgrid(xs, xs, [0.0], indexing="ij"), -1).reshape(-1, 3)
    normals = np.tile([0.0, 0.0, 2.0], (len(plane), 1))  # not unit: normalised inside
    points = np.array([[0.1, 0.2, -0.5], [0.3, -0.4, 0.001], [0.0, 0.0, 0.003],
                       [0.5, 0.5, 0.2]], np.float32)
    out = push_outside(points, plane, normals, CLEARANCE)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[:, 2], [CLEARANCE, CLEARANCE, CLEARANCE, 0.2], atol=1e-7)
    np.testing.assert_array_equal(out[:, :2], points[:, :2])  # moved along the normal only
    np.testing.assert_array_equal(out[3], points[3])


def test_push_outside_matches_the_literal_reference(body_sphere):
    verts, radial, _ = body_sphere
    rng = np.random.default_rng(0)
    for n in (1, 17, 300):
        direction = rng.normal(size=(n, 3))
        points = direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(
            0.2, 0.36, (n, 1))
        clearance = rng.uniform(0.0, 0.03, len(verts))
        fast = push_outside(points, verts, radial, clearance, iterations=1)
        np.testing.assert_allclose(fast, push_outside_reference(points, verts, radial,
                                                                clearance), atol=1e-12)
        np.testing.assert_allclose(push_outside(points, verts, radial, 0.01, iterations=1),
                                   push_outside_reference(points, verts, radial, 0.01),
                                   atol=1e-12)


def test_later_passes_resolve_a_concave_crease():
    """Two overlapping spheres: a vertex pushed out of one sphere near their crease lands in
    the other; one pass leaves it there, further passes bring it out."""
    verts, _ = sphere(BODY_R, 5)
    centres = np.array([[0.2, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    keep = [np.linalg.norm(verts + c - other, axis=1) > BODY_R
            for c, other in (centres, centres[::-1])]
    surface = np.concatenate([verts[k] + c for k, c in zip(keep, centres)])
    normals = np.concatenate([verts[k] for k in keep])
    rng = np.random.default_rng(0)
    angle, radius = rng.uniform(0, 2 * np.pi, 400), rng.uniform(0.15, 0.25, 400)
    points = np.stack([rng.uniform(-0.03, 0.03, 400), radius * np.cos(angle),
                       radius * np.sin(angle)], 1)  # inside, around the crease

    def union_gap(p):  # distance outside the nearer sphere
        return np.linalg.norm(p[:, None] - centres[None], axis=2).min(1) - BODY_R

    assert union_gap(push_outside(points, surface, normals, CLEARANCE, 1)).min() < 0
    assert union_gap(push_outside(points, surface, normals, CLEARANCE)).min() >= (
        CLEARANCE - 1e-4)


def test_body_is_kept_inside_a_garment(body_sphere):
    verts, radial, _ = body_sphere
    garment, _ = sphere(INNER_R, 4)
    inside = garment[:, 2] < -0.2  # a cap sunk into the body
    garment = scaled(garment, inside, 0.25)
    out = push_outside(garment, verts, radial, CLEARANCE)
    np.testing.assert_array_equal(out[~inside], garment[~inside])  # untouched: bit for bit
    np.testing.assert_allclose(radii(out[inside]), BODY_R + CLEARANCE, atol=2e-4)
    _, offset = normal_offsets(out, verts, radial)
    assert offset.min() >= CLEARANCE - 1e-9  # exactly the clearance, by construction


def test_layer_offsets_need_the_spread_on_a_dense_body(body_sphere):
    verts, radial, _ = body_sphere
    shell, faces = sphere(INNER_R, 3)  # 642 vertices: far coarser than the body
    bare = layer_offsets(verts, radial, shell)
    assert np.isinf(bare).mean() > 0.5  # most body vertices get no shell vertex
    spread = 1.5 * np.percentile(edge_lengths(shell, faces), 90)
    offsets = layer_offsets(verts, radial, shell, spread)
    assert np.isfinite(offsets).all()
    np.testing.assert_allclose(offsets, INNER_R - BODY_R, atol=1e-3)
    assert offsets.max() <= INNER_R - BODY_R + 1e-12
    # a half shell: the far side of the body stays bare (-inf), only the body counts there
    half = layer_offsets(verts, radial, shell[shell[:, 2] > 0.1], spread)
    assert np.isinf(half[verts[:, 2] < -0.1]).all() and np.isfinite(half[verts[:, 2] > 0.1]).all()


def test_outer_shell_is_pushed_outside_the_inner_one(body_sphere):
    verts, radial, _ = body_sphere
    inner, inner_faces = sphere(INNER_R, 3)
    outer, _ = sphere(OUTER_R, 4)
    cap, sunk = outer[:, 2] > 0.15, outer[:, 2] < -0.3
    outer = scaled(scaled(outer, cap, 0.33), sunk, 0.28)  # into the inner shell; into the body
    spread = 1.5 * np.percentile(edge_lengths(inner, inner_faces), 90)
    target = layer_clearance(verts, radial, [inner], CLEARANCE, [spread])
    out = push_outside(outer.astype(np.float32), verts, radial, target)
    untouched = ~(cap | sunk)
    np.testing.assert_array_equal(out[untouched], outer.astype(np.float32)[untouched])
    assert radii(out).min() >= INNER_R + CLEARANCE - 2e-4  # outside the inner shell
    np.testing.assert_allclose(radii(out[cap | sunk]), INNER_R + CLEARANCE, atol=1e-3)
    # without inner layers only the body counts
    alone = push_outside(outer, verts, radial, layer_clearance(verts, radial, [], CLEARANCE))
    np.testing.assert_allclose(radii(alone[cap]), 0.33, atol=1e-12)
    assert radii(alone[sunk]).min() >= BODY_R + CLEARANCE - 2e-4


def test_push_over_layers_moves_only_over_the_region(body_sphere):
    """A top (radius 0.33) under a bottom (0.35): over the region (the upper half of the body)
    it goes out over the bottom; elsewhere, and where the bottom lies over the rest of the
    body only, it stays bit for bit."""
    verts, radial, _ = body_sphere
    region = verts[:, 2] > 0.0
    bottom, bottom_faces = sphere(INNER_R, 3)
    top = sphere(0.33, 4)[0].astype(np.float32)
    spread = 1.5 * np.percentile(edge_lengths(bottom, bottom_faces), 90)
    out = push_over_layers(top, verts, radial, region, [bottom], CLEARANCE, [spread])
    over = top[:, 2] > 0.02  # nearest body vertex clearly in the region
    under = top[:, 2] < -0.02
    np.testing.assert_allclose(radii(out[over]), INNER_R + CLEARANCE, atol=1e-3)
    np.testing.assert_array_equal(out[under], top[under])
    assert out.dtype == np.float32
    # the bottom only over the other half: nothing under the region's top, nothing moves
    lower = bottom[bottom[:, 2] < -0.05]
    np.testing.assert_array_equal(
        push_over_layers(top, verts, radial, region, [lower], CLEARANCE, [spread]), top)
    # a top already outside the bottom stays where it is
    far = sphere(0.45, 3)[0]
    np.testing.assert_array_equal(
        push_over_layers(far, verts, radial, region, [bottom], CLEARANCE, [spread]), far)
    with pytest.raises(ValueError, match=r"region must be \(10242,\) bool"):
        push_over_layers(top, verts, radial, region[:-1], [bottom], CLEARANCE)
    with pytest.raises(ValueError, match="one spread per inner layer"):
        push_over_layers(top, verts, radial, region, [bottom], CLEARANCE, [])


def test_pull_under_layers_stops_at_the_floor(body_sphere):
    """A bottom (0.37) outside a top (0.35): over the region it goes in to clearance under
    the top, but not below its floor (0.36 where the floor is raised); elsewhere, and where no
    top lies over it, it stays bit for bit."""
    verts, radial, _ = body_sphere
    region = verts[:, 2] > 0.0
    top = sphere(INNER_R, 3)[0]
    top = top[top[:, 0] < 0.1]  # the top covers the x < 0.1 side only
    bottom = sphere(0.37, 4)[0].astype(np.float32)
    spread = 1.5 * np.percentile(edge_lengths(*sphere(INNER_R, 3)), 90)
    out = pull_under_layers(bottom, verts, radial, region, [top], CLEARANCE, None, [spread])
    under = (bottom[:, 2] > 0.02) & (bottom[:, 0] < 0.05)
    free = (bottom[:, 2] < -0.02) | (bottom[:, 0] > 0.22)  # past the top and its spread
    np.testing.assert_allclose(radii(out[under]), INNER_R - CLEARANCE, atol=1e-3)
    np.testing.assert_array_equal(out[free], bottom[free])
    floor = np.where(verts[region][:, 1] > 0, 0.06, CLEARANCE)  # 0.36 on the y > 0 side
    raised = pull_under_layers(bottom, verts, radial, region, [top], CLEARANCE, floor, [spread])
    high = under & (bottom[:, 1] > 0.02)
    np.testing.assert_allclose(radii(raised[high]), BODY_R + 0.06, atol=1e-3)
    with pytest.raises(ValueError, match="one spread per outer layer"):
        pull_under_layers(bottom, verts, radial, region, [top], CLEARANCE, None, [])
    with pytest.raises(ValueError, match=r"floor must be a float or \(\d+,\) per region"):
        pull_under_layers(bottom, verts, radial, region, [top], CLEARANCE, floor[:-1])


def test_layer_functions_check_their_arguments(body_sphere):
    verts, radial, _ = body_sphere
    with pytest.raises(ValueError, match=r"vertices must be a float array \(N, 3\)"):
        push_outside(np.zeros((4, 2)), verts, radial, CLEARANCE)
    with pytest.raises(ValueError, match="surface_normals must match"):
        push_outside(np.zeros((4, 3)), verts, radial[:-1], CLEARANCE)
    with pytest.raises(ValueError, match=r"clearance must be a float or \(10242,\)"):
        push_outside(np.zeros((4, 3)), verts, radial, np.zeros(3))
    with pytest.raises(ValueError, match="iterations must be >= 1"):
        push_outside(np.zeros((4, 3)), verts, radial, CLEARANCE, iterations=0)
    with pytest.raises(ValueError, match="spread must be >= 0"):
        layer_offsets(verts, radial, verts, -1.0)
    with pytest.raises(ValueError, match="one spread per inner layer"):
        layer_clearance(verts, radial, [verts], CLEARANCE, [])
    assert push_outside(np.zeros((0, 3)), verts, radial, CLEARANCE).shape == (0, 3)


# -- the stage --------------------------------------------------------------------------------
RESOLUTION = 32  # the plumbing does not need more; resolution 128 is timed in benchmarks


def export_random_cluster(body, cluster: str, folder, level_shift: float | None) -> None:
    """A random decoder of ``cluster`` exported to ``folder/<cluster>.pt``. level_shift None:
    as initialised (its field lies below the iso level everywhere: no surface); else the
    output bias is moved so that the median of the field over the box is iso + level_shift
    (0: a sheet through the box; large: the field never reaches iso)."""
    from smplicit.core.clusters import cluster_box
    from smplicit.core.network import UDF_UNITS_PER_METRE
    from smplicit.training.cluster import ClusterModel, TrainConfig, export_weights

    torch.manual_seed(0)
    model = ClusterModel(cluster)
    spec, sizes = model.spec, model.spec.decoder
    if level_shift is not None:
        shape = body.default_shape(1)
        with torch.no_grad():
            canon = body.canonical(shape, spec.canonical_pose).vertices[0]
            lo, hi = cluster_box(spec, canon, body.region_mask(spec.box_region))
            cluster_verts = canon[body.vertex_clusters(spec.encode_region, spec.num_clusters)]
            points = lo + (hi - lo) * torch.rand(1, 2048, 3, generator=torch.Generator()
                                                 .manual_seed(0))
            z_cut = torch.zeros(1, sizes.n_z_cut) if sizes.n_z_cut else None
            udf = model.udf(cluster_verts[None], z_cut, torch.zeros(1, sizes.n_z_style), points)
            from smplicit.core.model import SMPLicit  # the level the stage meshes at

            iso_mm = SMPLicit(body).mesh_iso_mm(cluster, shape, RESOLUTION)
            iso = iso_mm / 1000 * UDF_UNITS_PER_METRE
            model.decoder.fc4.bias += iso + level_shift - udf.median()
    latents = {"z_style_mean": torch.zeros(sizes.n_z_style),
               "z_style_std": torch.ones(sizes.n_z_style)}
    export_weights(model, latents, {}, [], TrainConfig(cluster=cluster), folder / f"{cluster}.pt")


def one_person_bodies(body) -> dict:
    from smplicit.geometry.camera import Camera

    camera = Camera.look_at((0.0, -0.3, 3.0), (0.0, -0.3, 0.0), width=128, height=96)
    return {"format": "smplicit-bodies/1", "source": "native", "image": "one.png",
            "image_size": [128, 96], "camera": camera.to_dict(), "registration_required": False,
            "people": [{"id": 3, "body_model": body.name, "shape": body.default_shape(1)[0]
                        .tolist(), "pose": np.zeros((24, 3)).tolist(),
                        "transl": [0.1, 0.0, 0.2], "score": 1.0}],
            "dropped": [], "unusable_detections": []}


def fit(cls: str, cluster: str, n_cut: int, n_style: int, value: float = 0.0) -> dict:
    return {"class": cls, "cluster": cluster, "z_cut": [value] * n_cut if n_cut else None,
            "z_style": [value] * n_style, "loss": 0.01, "iterations": 10}


def garment_fits() -> dict:
    return {"format": "smplicit-garment-fits/1", "people": [{"id": 3, "garments": [
        fit("coat", "upper", 6, 12), fit("upper", "upper", 6, 12),  # one sheet: all overlap
        fit("shoes", "shoes", 0, 4), fit("hair", "hair", 6, 12), fit("pants", "pants", 6, 12)]}]}


def blank_pixels(width: int = 128, height: int = 96) -> dict:
    """``garment_masks`` and ``person_masks`` of an image of background only: step 5 has no
    garment pixels to move outlines to (``tests/test_outline_refine.py`` tests it)."""
    from smplicit.formats.label_maps import garment_masks, load_scheme

    masks = garment_masks(np.zeros((height, width), np.uint8), load_scheme("cihp"))
    return {"garment_masks": masks.to_npz(),
            "person_masks": {"ids": np.array([3], np.int32),
                             "owned": np.zeros((1, height, width), bool)},
            "image": np.full((height, width, 3), (90, 120, 150), np.uint8)}


@pytest.fixture(scope="module")
def stage_run(anny_body, tmp_path_factory):
    """The stage run once in the runner; its outputs read back from disk."""
    from stages import mesh_layers

    root = tmp_path_factory.mktemp("mesh_layers")
    weights = root / "weights"
    for cluster, shift in (("upper", 0.0), ("shoes", 0.0), ("hair", 1.0), ("pants", None)):
        export_random_cluster(anny_body, cluster, weights, shift)
    bodies = one_person_bodies(anny_body)
    (root / "in").mkdir()
    inputs = {"bodies": root / "in" / "bodies.json", "garment_fits": root / "in" / "fits.json",
              "garment_masks": root / "in" / "masks.npz",
              "person_masks": root / "in" / "people.npz", "image": root / "in" / "one.png"}
    write_artifact(inputs["bodies"], "json", bodies)
    write_artifact(inputs["garment_fits"], "json", garment_fits())
    for name, value in blank_pixels().items():
        write_artifact(inputs[name], "png" if name == "image" else "npz", value)
    graph = Graph([mesh_layers.STAGE], item_inputs={"bodies": "json", "garment_fits": "json",
                                                    "garment_masks": "npz",
                                                    "person_masks": "npz",
                                                    "image": "image_rgb"})
    cfg = mesh_layers.MeshLayersConfig(garments=GarmentModelConfig(weights_dir=str(weights)),
                                       resolution=RESOLUTION)
    item = Item("one", inputs)
    summary = Runner(graph, root / "out", [item], {"mesh_layers": cfg}).run()
    assert summary.status("one", "mesh_layers") is StageStatus.RAN, summary.table()
    again = Runner(graph, root / "out", [item], {"mesh_layers": cfg}).run()
    folder = root / "out" / "one" / "mesh_layers"
    return {"cfg": cfg, "bodies": bodies, "again": again, "folder": folder,
            "npz": read_artifact(folder / "layered_meshes.npz", "npz"),
            "bundle": read_artifact(folder / "meshes.bundle", "bundle"),
            "parameters": read_artifact(folder / "parameters.json", "json")}


def test_layered_meshes_follow_the_contract(stage_run):
    npz = stage_run["npz"]
    layers = ("body", "upper", "coat", "shoes")
    garments = layers[1:]
    assert set(npz) == ({f"p3__{la}__{x}" for la in layers for x in "vf"}
                        | {f"p3__{la}__c" for la in garments})
    for la in layers:
        assert npz[f"p3__{la}__v"].dtype == np.float32 and npz[f"p3__{la}__f"].dtype == np.int32
        assert len(npz[f"p3__{la}__f"]) > 0
    # The parse labels no pixel: no garment is seen as its class, so each takes the default
    # colour (and the body, with no skin pixels, none), and the record says so.
    records = stage_run["parameters"]["vertex_colors"]["3"]
    for la in garments:
        assert npz[f"p3__{la}__c"].shape == npz[f"p3__{la}__v"].shape
        assert (npz[f"p3__{la}__c"] == 128).all() and records[la]["fill"] == "default", la
    assert set(layered_from_npz(npz)[3]) == set(layers)  # parses as render_check reads it
    assert stage_run["again"].status("one", "mesh_layers") is StageStatus.CACHED


def test_body_layer_is_the_posed_body(stage_run, anny_body):
    person = stage_run["bodies"]["people"][0]
    with torch.no_grad():
        posed = anny_body(torch.tensor([person["shape"]]), torch.tensor([person["pose"]]),
                          torch.tensor([person["transl"]]))
    np.testing.assert_array_equal(stage_run["npz"]["p3__body__v"], posed.vertices[0].numpy())
    np.testing.assert_array_equal(stage_run["npz"]["p3__body__f"], posed.faces.numpy())


def test_bundle_has_a_glb_with_named_nodes_and_objs(stage_run):
    bundle = stage_run["bundle"]
    assert set(bundle) == {"person3.glb"} | {f"person3_{la}.obj"
                                             for la in ("body", "upper", "coat", "shoes")}
    scene = trimesh.load(io.BytesIO(bundle["person3.glb"]), file_type="glb")
    assert set(scene.graph.nodes_geometry) == {"body", "upper", "coat", "shoes"}
    assert len(scene.geometry["coat"].faces) == len(stage_run["npz"]["p3__coat__f"])


def test_parameters_rebuild_and_report_empty_layers(stage_run):
    params, bodies = stage_run["parameters"], stage_run["bodies"]
    assert params["format"] == "smplicit-mesh-parameters/1"
    assert params["camera"] == bodies["camera"] and params["body_model"] == "anny"
    assert params["meshing"]["resolution"] == RESOLUTION
    assert params["meshing"]["outline"]["rounds"] == OutlineConfig().rounds
    assert set(params["weights_sha256"]) == {"upper", "shoes", "hair", "pants"}
    (person,) = params["people"]
    source = bodies["people"][0]
    assert [person[k] for k in ("id", "shape", "pose", "transl")] == [
        3, source["shape"], source["pose"], source["transl"]]
    garments = {g["class"]: g for g in person["garments"]}
    assert [g["class"] for g in person["garments"]] == ["upper", "coat", "pants", "hair", "shoes"]
    assert garments["coat"]["cluster"] == "upper" and garments["coat"]["z_cut"] == [0.0] * 6
    assert garments["shoes"]["z_cut"] is None and garments["shoes"]["z_style"] == [0.0] * 4
    assert person["layers"] == ["body", "upper", "coat", "shoes"]
    assert person["empty_layers"] == ["pants", "hair"]
    assert "does not cross the iso level" in garments["hair"]["reason"]
    assert "does not cross the iso level" in garments["pants"]["reason"]
    # step 5 ran for the meshed garments, with no garment pixels to move them to
    outline = garments["coat"]["outline"]
    assert (outline["outline_vertices"], outline["max_shift_px"]) == ([], 0.0)
    assert outline["pushed_out_of_body"] >= 0  # step 6
    assert "outline" not in garments["hair"]  # no mesh
    assert params["empty_layers"] == [{"person": 3, "layer": "pants"},
                                      {"person": 3, "layer": "hair"}]
    json.dumps(params, allow_nan=False)


def test_layers_are_resolved(stage_run, anny_body):
    """Zero pose: the world frame is the canonical T-pose moved by transl, so the canonical
    invariants can be checked on the output."""
    from stages.mesh_layers import SPREAD_EDGES

    npz = stage_run["npz"]
    body_v, faces = npz["p3__body__v"].astype(np.float64), npz["p3__body__f"]
    normals = vertex_normals(body_v, faces)
    tol = 1e-4  # float32 posing of canonical vertices
    upper_v, upper_f = npz["p3__upper__v"], npz["p3__upper__f"]
    for layer in ("upper", "coat", "shoes"):
        _, offset = normal_offsets(npz[f"p3__{layer}__v"], body_v, normals)
        assert offset.min() >= CLEARANCE - tol, layer
    spread = SPREAD_EDGES * np.percentile(edge_lengths(upper_v, upper_f), 90)
    inner = np.maximum(layer_offsets(body_v, normals, upper_v, spread), 0.0)
    index, offset = normal_offsets(npz["p3__coat__v"], body_v, normals)
    assert (offset - inner[index]).min() >= CLEARANCE - tol
    garments = {g["class"]: g for g in stage_run["parameters"]["people"][0]["garments"]}
    assert garments["upper"]["pushed_vertices"] > 0  # the sheet does cross the body
    # the coat started as the very upper sheet: every vertex of it had to move out
    assert garments["coat"]["pushed_vertices"] == garments["coat"]["vertices"]
    assert garments["shoes"]["pushed_vertices"] > 0
    # shoes: the right shoe is the left one mirrored through the body's plane x = transl x
    shoes = npz["p3__shoes__v"] - np.float32([0.1, 0.0, 0.2])
    left, right = np.split(shoes, 2)
    assert (left[:, 0] > 0).mean() > 0.9 and (right[:, 0] < 0).mean() > 0.9
    np.testing.assert_allclose(right * [-1, 1, 1], left, atol=1e-4)


def test_bad_fits_are_refused_with_a_message(stage_run):
    from stages import mesh_layers

    bodies, cfg = stage_run["bodies"], stage_run["cfg"]

    def run_with(garments, fmt="smplicit-garment-fits/1", pid=3):
        fits = {"format": fmt, "people": [{"id": pid, "garments": garments}]}
        return mesh_layers.run({"bodies": bodies, "garment_fits": fits, **blank_pixels()}, cfg)

    with pytest.raises(ValueError, match="expected format"):
        run_with([], fmt="other/1")
    with pytest.raises(ValueError, match=r"people \[9\] are not in bodies"):
        run_with([], pid=9)
    with pytest.raises(ValueError, match="'coat' is fitted with the 'upper' cluster"):
        run_with([fit("coat", "pants", 6, 12)])
    with pytest.raises(ValueError, match=r"z_style: expected 12 finite numbers"):
        run_with([fit("upper", "upper", 6, 11)])
    with pytest.raises(ValueError, match="two garments of class 'upper'"):
        run_with([fit("upper", "upper", 6, 12), fit("upper", "upper", 6, 12)])
    with pytest.raises(ValueError, match="resolution"):
        mesh_layers.run({"bodies": bodies, "garment_fits": {}, **blank_pixels()},
                        mesh_layers.MeshLayersConfig(resolution=100))
    with pytest.raises(ValueError, match="mesh_layers.outline.max_step_px"):
        mesh_layers.run({"bodies": bodies, "garment_fits": {}, **blank_pixels()},
                        mesh_layers.MeshLayersConfig(outline=OutlineConfig(max_step_px=-1.0)))
    with pytest.raises(ValueError, match="frame is 64x64, another aspect ratio"):
        mesh_layers.run({"bodies": bodies, "garment_fits": {"format": "smplicit-garment-fits/1",
                                                            "people": []},
                         **blank_pixels(64, 64)}, cfg)
    half = mesh_layers.run({"bodies": bodies, "garment_fits": {
        "format": "smplicit-garment-fits/1", "people": []}, **blank_pixels(64, 48)}, cfg)
    assert half["outline_steps"].shape == (48, 64, 3)  # masks at half size: a working frame
    only_body = run_with([])  # no garments: the body layer alone
    assert set(only_body["layered_meshes"]) == {"p3__body__v", "p3__body__f"}
    assert only_body["outline_steps"].shape == (96, 128, 3)  # debug picture, image-sized
    assert set(only_body["meshes"]) == {"person3.glb", "person3_body.obj"}


def test_model_is_built_once_per_process_and_again_for_new_weights(stage_run, tmp_path,
                                                                   anny_body):

    cfg = stage_run["cfg"]
    first, hashes = garment_model(cfg.body, cfg.garments)
    second, _ = garment_model(cfg.body, cfg.garments)
    assert first is second and set(hashes) == {"upper", "shoes", "hair", "pants"}
    export_random_cluster(anny_body, "upper", tmp_path, 0.0)
    mine = GarmentModelConfig(weights_dir=str(tmp_path))
    before, before_hashes = garment_model(cfg.body, mine)
    assert garment_model(cfg.body, mine)[0] is before
    export_random_cluster(anny_body, "upper", tmp_path, 0.5)  # replaced in place
    after, after_hashes = garment_model(cfg.body, mine)
    assert after is not before and after_hashes["upper"] != before_hashes["upper"]


def test_tops_lie_over_bottoms(anny_body, tmp_path):
    """An upper sheet and a skirt sheet (random fields through their boxes) overlap over the
    hips in the posed output: over the torso and legs the upper ends up outside the skirt
    (the skirt pulled in, the upper pushed out), and neither goes inside the body."""
    from stages import mesh_layers
    from stages.common import person_bodies
    from stages.mesh_layers import SPREAD_EDGES

    for cluster in ("upper", "skirt"):
        export_random_cluster(anny_body, cluster, tmp_path, 0.0)
    cfg = mesh_layers.MeshLayersConfig(garments=GarmentModelConfig(weights_dir=str(tmp_path)),
                                       resolution=RESOLUTION)
    model, _ = garment_model(cfg.body, cfg.garments)
    _, (person,) = person_bodies(one_person_bodies(anny_body), cfg.body)
    result = mesh_layers.mesh_person(
        model, person, [fit("upper", "upper", 6, 12), fit("skirt", "skirt", 6, 12)], cfg)
    records = {g["class"]: g for g in result.garments}
    assert records["skirt"]["pulled_under_tops"] > 0
    assert records["upper"]["pushed_over_bottoms"] >= 0
    body_v, faces = (a.astype(np.float64) for a in result.layers["body"])
    normals = vertex_normals(body_v, faces.astype(np.int64))
    region = anny_body.region_mask(("torso", "legs")).numpy()
    upper, skirt = (result.layers[la][0].astype(np.float64) for la in ("upper", "skirt"))
    index, offset = normal_offsets(upper, body_v, normals)
    over = region[index]
    assert over.sum() > 100  # the sheets do meet over the hips
    skirt_over = skirt[region[normal_offsets(skirt, body_v, normals)[0]]]
    spread = SPREAD_EDGES * np.percentile(edge_lengths(skirt, result.layers["skirt"][1]), 90)
    below = layer_offsets(body_v[region], normals[region], skirt_over, spread)
    position = np.cumsum(region) - 1  # body vertex -> its index among the region's vertices
    skirt_there = below[position[index[over]]]
    seen = np.isfinite(skirt_there)
    assert seen.sum() > 100
    tol = 1e-4  # float32 vertices
    assert (offset[over][seen] - skirt_there[seen]).min() >= CLEARANCE - tol
    for verts in (upper, skirt):
        assert normal_offsets(verts, body_v, normals)[1].min() >= -tol


def test_a_fitted_offset_moves_the_garment(stage_run, anny_body):
    """A garment fitted with an offset (``FitConfig.offset_max``) is meshed where the fit put
    it: its canonical mesh moved by it before the layers are resolved (zero pose: the same
    move in the world, but for the vertices pushed out of the body), the offset recorded; a
    malformed one is refused."""
    from stages import mesh_layers
    from stages.common import person_bodies

    cfg = stage_run["cfg"]
    model, _ = garment_model(cfg.body, cfg.garments)
    _, (person,) = person_bodies(stage_run["bodies"], cfg.body)
    upper = fit("upper", "upper", 6, 12)
    offset = np.float32([0.02, 0.05, 0.0])
    plain = mesh_layers.mesh_person(model, person, [upper], cfg)
    shifted = mesh_layers.mesh_person(model, person, [{**upper, "offset": offset.tolist()}],
                                      cfg)
    a, b = plain.layers["upper"][0], shifted.layers["upper"][0]
    assert len(a) == len(b)  # the same mesh
    moved = np.abs(b - a - offset).max(1) < 1e-4
    assert moved.mean() > 0.5, moved.mean()  # moved by the offset, where neither was pushed
    assert shifted.garments[0]["offset"] == pytest.approx(offset.tolist())
    assert "offset" not in plain.garments[0]
    with pytest.raises(ValueError, match=r"\(upper\) offset: expected 3 finite numbers"):
        mesh_layers.mesh_person(model, person, [{**upper, "offset": [0.0, 0.1]}], cfg)


def test_step_6_puts_the_body_back_inside_a_garment_an_outline_moved_into_it():

    body = trimesh.creation.icosphere(subdivisions=3, radius=0.2)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.18)  # moved into the body
    layers = {"body": (body.vertices.astype(np.float32), body.faces.astype(np.int32)),
              "upper": ((inner.vertices + [0.03, 0.0, 0.0]).astype(np.float32),
                        inner.faces.astype(np.int32))}
    records = [{"class": "upper", "outline": {"outline_vertices": [5]}}]
    body_inside_again(layers, records, clearance=0.003)
    radius = np.linalg.norm(layers["upper"][0], axis=1)
    assert radius.min() > 0.2  # outside the body sphere (its vertices are at 0.2)
    assert 0 < records[0]["outline"]["pushed_out_of_body"] <= len(inner.vertices)
