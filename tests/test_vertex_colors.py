"""Vertex colours from the image: true colours back from a render, occlusion, label-map
restriction, the fill, bad inputs, and the Mitsuba vertex-colour renderer."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from smplicit.geometry.camera import Camera
from smplicit.render.colored import render_colored
from smplicit.render.render import render_index, render_rgb, srgb_to_linear
from smplicit.render.scene import LightRig, RenderMesh, RenderSettings
from smplicit.render.vertex_colors import (
    VertexColorConfig,
    fill_hidden,
    layer_label_ids,
    sample_vertex_colors,
    visible_vertices,
)

W, H = 160, 120
TRUE = {(0, "body"): (220, 170, 140), (0, "upper"): (40, 90, 220), (1, "pants"): (40, 160, 70)}
BACKGROUND = (255, 255, 255)
CIHP_UPPER, CIHP_PANTS, CIHP_TORSO_SKIN = 5, 9, 10


def _sphere(center, radius, subdivisions=3):
    mesh = trimesh.creation.icosphere(subdivisions, radius)
    return (np.asarray(mesh.vertices + np.asarray(center), np.float32),
            np.asarray(mesh.faces, np.int32))


def _scene(upper_radius: float = 0.25) -> dict:
    """Person 0: a body sphere with an 'upper' sphere in front of it; person 1: a 'pants'
    sphere behind person 0, partly hidden by it."""
    return {0: {"body": _sphere((0, 0, 0), 0.5), "upper": _sphere((0.3, 0.1, 0.45),
                                                                  upper_radius)},
            1: {"pants": _sphere((-0.45, 0.0, -0.6), 0.4)}}


def _camera(width: int = W, height: int = H) -> Camera:
    return Camera.look_at((0, 0, 3.0), (0, 0, 0), fov_y_deg=40, width=width, height=height)


def _meshes(layered) -> tuple[list[RenderMesh], list[tuple[int, str]]]:
    owners = [(p, la) for p in sorted(layered) for la in layered[p]]
    meshes = [RenderMesh(f"p{p}/{la}", *layered[p][la]) for p, la in owners]
    return meshes, owners


def _flat_image(layered, camera: Camera, supersample: int = 4) -> np.ndarray:
    """Analytic rasterisation: exact index pass at `supersample` x the resolution, each mesh
    its flat TRUE colour, box-averaged down (anti-aliased edges, as a photo has)."""
    meshes, owners = _meshes(layered)
    big = camera.resized(camera.width * supersample, camera.height * supersample)
    index = render_index(meshes, big).mesh_index
    palette = np.array([TRUE[o] for o in owners] + [BACKGROUND], np.float64)
    picture = palette[index].reshape(camera.height, supersample, camera.width, supersample, 3)
    return np.round(picture.mean((1, 3))).astype(np.uint8)


def _label_map(layered, camera: Camera) -> np.ndarray:
    """CIHP labels of the exact index pass: upper-clothes, pants, torso skin."""
    meshes, owners = _meshes(layered)
    ids = {"upper": CIHP_UPPER, "pants": CIHP_PANTS, "body": CIHP_TORSO_SKIN}
    lut = np.array([ids[la] for _, la in owners] + [0])
    return lut[render_index(meshes, camera).mesh_index]


def _error(colors: np.ndarray, true) -> np.ndarray:
    """(V,) max abs channel difference, sRGB levels."""
    return np.abs(colors.astype(np.float64) - np.asarray(true, np.float64)).max(1)


@pytest.fixture(scope="module")
def scene():
    return _scene()


@pytest.fixture(scope="module")
def flat(scene):
    return _flat_image(scene, _camera())


def test_true_colours_back_from_mitsuba_render(scene):
    """The project's renderer (flat per-mesh colours, as render_check) under a uniform white
    sky: each layer's colours, visible and filled, come back within a few levels."""
    camera = _camera()
    meshes, owners = _meshes(scene)
    meshes = [RenderMesh(m.name, m.vertices, m.faces,
                         tuple(srgb_to_linear(np.asarray(TRUE[o]) / 255.0)))
              for m, o in zip(meshes, owners, strict=True)]
    settings = RenderSettings(spp=16, background=(1.0, 1.0, 1.0), max_depth=2)
    image = render_rgb(meshes, camera, settings, lights=LightRig((1.0, 1.0, 1.0), ()))
    result = sample_vertex_colors(scene, image, camera)
    seen = visible_vertices(scene, camera)
    for (person, layer), true in TRUE.items():
        colors, record = result.colors[person][layer], result.records[person][layer]
        assert record.fill == "nearest" and 0 < record.visible_fraction < 0.6
        hidden = ~seen[person][layer]
        assert hidden.sum() > 0.4 * len(colors)
        # ambient occlusion darkens where the spheres meet: medians, and a p90 bound
        assert _error(np.median(colors, 0, keepdims=True), true)[0] <= 6, (person, layer)
        assert _error(np.median(colors[hidden], 0, keepdims=True), true)[0] <= 6
        assert np.percentile(_error(colors, true), 90) <= 15, (person, layer)
    # the pants are partly behind the body: no pants vertex took the body's colour
    pants = result.colors[1]["pants"].astype(np.float64)
    to_body = np.linalg.norm(pants - TRUE[0, "body"], axis=1)
    to_pants = np.linalg.norm(pants - TRUE[1, "pants"], axis=1)
    assert np.all(to_pants < to_body)


def test_exact_colours_on_flat_image(scene, flat):
    """Analytic image: every vertex of every layer, hidden ones included, gets its layer's
    colour within 2 levels; without the edge erosion, edge pixels bleed in and spread."""
    camera = _camera()
    result = sample_vertex_colors(scene, flat, camera)
    for (person, layer), true in TRUE.items():
        assert _error(result.colors[person][layer], true).max() <= 2, (person, layer)
    bleeding = sample_vertex_colors(scene, flat, camera,
                                    VertexColorConfig(edge_erosion_px=0, footprint_px=0))
    worst = max(_error(bleeding.colors[p][la], t).max() for (p, la), t in TRUE.items())
    assert worst > 50


def test_occluded_layer_takes_no_colour_from_occluder(flat):
    """A layer whose visible part is small (the pants behind the body) still samples only
    its own pixels: the body's skin colour appears on none of its vertices."""
    scene = _scene()
    result = sample_vertex_colors(scene, flat, _camera())
    seen = visible_vertices(scene, _camera())[1]["pants"]
    assert 0 < seen.sum() < 0.2 * len(seen)
    assert _error(result.colors[1]["pants"], TRUE[1, "pants"]).max() <= 2
    assert result.records[1]["pants"].visible == seen.sum()


def test_zbuffer_agrees_with_raycast(scene):
    """The per-vertex ray cast (literal reference) and the index-pass lookup see the same
    vertices once the edge is eroded (the default); without erosion they differ only on
    the rim, where a vertex's own pixel centre may miss its mesh (measured: 1-3%)."""
    camera = _camera(320, 240)
    for erosion, allowed in ((0, 0.05), (2, 0.0)):
        fast = visible_vertices(scene, camera, VertexColorConfig(edge_erosion_px=erosion))
        ref = visible_vertices(scene, camera, VertexColorConfig(visibility="raycast",
                                                                edge_erosion_px=erosion))
        for person, layers in ref.items():
            for layer, mask in layers.items():
                differ = int((mask != fast[person][layer]).sum())
                assert mask.sum() > 40 and differ <= allowed * mask.sum(), (erosion, layer)


def _open_sphere(radius: float = 0.5):
    """An icosphere with its top cap cut off: an open sheet, as garments are."""
    verts, faces = _sphere((0, 0, 0), radius)
    keep = verts[faces].mean(1)[:, 1] < 0.6 * radius
    used, faces = np.unique(faces[keep], return_inverse=True)
    return verts[used], faces.reshape(-1, 3).astype(np.int32)


@pytest.mark.parametrize("visibility", ["zbuffer", "raycast"])
def test_open_sheet_hides_its_own_far_side(visibility):
    """An open sheet has no outside, so the auto rule is two-sided: its far half faces the
    camera as much as its near half, and only the depth test (its own near half in front)
    hides it; with a huge tolerance the far half shows through."""
    camera = _camera()
    layered = {0: {"upper": _open_sphere()}}
    near = layered[0]["upper"][0][:, 2] > 0.05
    far = layered[0]["upper"][0][:, 2] < -0.05
    seen = visible_vertices(layered, camera, VertexColorConfig(visibility=visibility))[0]
    assert seen["upper"][near].mean() > 0.5 and not seen["upper"][far].any()
    blind = visible_vertices(layered, camera, VertexColorConfig(
        visibility=visibility, depth_tolerance_m=5.0))[0]["upper"]
    assert blind[far].sum() > 20


def test_image_at_uniform_scale(scene, flat):
    """An image 2x the camera's size is sampled at the scaled pixel: the same colours."""
    camera = _camera()
    big = _flat_image(scene, camera.resized(2 * W, 2 * H))
    small = sample_vertex_colors(scene, flat, camera)
    large = sample_vertex_colors(scene, big, camera)
    for (person, layer), true in TRUE.items():
        assert _error(large.colors[person][layer], true).max() <= 2
        assert (large.records[person][layer].visible
                == small.records[person][layer].visible)


def test_label_map_removes_bleeding_at_a_boundary():
    """The fitted 'upper' is 20% too large: its rim projects onto the body's skin pixels.
    Without labels the rim (and the hidden side filled from it) turns skin-coloured; with the
    parse labels those vertices count as hidden and every vertex stays blue."""
    camera = _camera()
    truth, fitted = _scene(0.25), _scene(0.30)
    image, labels = _flat_image(truth, camera), _label_map(truth, camera)
    blind = sample_vertex_colors(fitted, image, camera).colors[0]["upper"]
    told = sample_vertex_colors(fitted, image, camera, label_map=labels,
                                layer_labels=layer_label_ids("cihp"))
    upper = told.colors[0]["upper"]
    skin_like = _error(blind, TRUE[0, "upper"]) > _error(blind, TRUE[0, "body"])
    assert skin_like.sum() > 20
    assert _error(upper, TRUE[0, "upper"]).max() <= 2
    assert _error(told.colors[0]["body"], TRUE[0, "body"]).max() <= 2
    assert told.records[0]["upper"].visible < sample_vertex_colors(
        fitted, image, camera).records[0]["upper"].visible


def test_layer_with_nothing_visible():
    """Hidden garment: its class's labelled pixels of its person, else the default grey.
    Hidden body: left uncoloured."""
    camera = _camera()
    layered = {0: {"body": _sphere((0, 0, 0), 0.2), "upper": _sphere((0, 0, 0), 0.5),
                   "pants": _sphere((0, 0, -0.1), 0.3)}}  # body and pants inside the upper
    image = np.zeros((H, W, 3), np.uint8)
    image[:, : W // 2] = (200, 30, 30)
    image[:, W // 2:] = (30, 30, 200)
    labels = np.zeros((H, W), np.int64)
    labels[:, : W // 2 - 10] = CIHP_PANTS  # the parse sees pants on the left half only
    labels[:, W // 2 - 10:] = CIHP_UPPER
    result = sample_vertex_colors(layered, image, camera, label_map=labels)
    records = result.records[0]
    assert records["pants"].fill == "class_median" and records["pants"].visible == 0
    assert np.all(result.colors[0]["pants"] == (200, 30, 30))
    assert records["body"].fill == "uncoloured" and "body" not in result.colors[0]
    assert records["upper"].fill == "nearest"
    plain = sample_vertex_colors(layered, image, camera)
    assert plain.records[0]["pants"].fill == "default"
    assert np.all(plain.colors[0]["pants"] == VertexColorConfig().default_color)
    json = plain.records_json()["0"]["pants"]
    assert json["fill"] == "default" and json["visible_fraction"] == 0.0


def test_empty_layer_and_nothing_in_view(flat):
    """A layer without faces gets the default colour ("empty"); layers outside the view (or
    behind the camera) are coloured as if hidden, without error."""
    camera = _camera()
    layered = {0: {"upper": _sphere((0, 0, 0), 0.3),
                   "hair": (np.zeros((4, 3), np.float32), np.zeros((0, 3), np.int32))}}
    result = sample_vertex_colors(layered, flat, camera)
    assert result.records[0]["hair"].fill == "empty"
    assert np.all(result.colors[0]["hair"] == VertexColorConfig().default_color)
    away = {0: {"upper": _sphere((0, 0, 6.0), 0.3), "body": _sphere((30, 0, 0), 0.3)}}
    result = sample_vertex_colors(away, flat, camera)
    assert result.records[0]["upper"].fill == "default"
    assert result.records[0]["body"].fill == "uncoloured" and "body" not in result.colors[0]


def test_person_regions_choose_the_pixels_of_the_fallback():
    camera = _camera()
    layered = {0: {"upper": _sphere((0, 0, 0), 0.5), "pants": _sphere((0, 0, -0.1), 0.3)}}
    image = np.zeros((H, W, 3), np.uint8)
    image[: H // 2] = (10, 200, 10)
    labels = np.full((H, W), CIHP_PANTS, np.int64)
    region = np.zeros((H, W), bool)
    region[: H // 2] = True  # person 0 owns the top half only
    result = sample_vertex_colors(layered, image, camera, label_map=labels,
                                  person_regions={0: region})
    assert np.all(result.colors[0]["pants"] == (10, 200, 10))


def test_fill_hidden_nearest_then_smooth():
    """A strip of vertices 0..9 (two triangles per cell): known ends red and blue; the
    hidden middle takes the nearest end's colour, smoothing blends towards the ends, and a
    separate component takes the median of the known colours."""
    top = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], 1)
    verts = np.concatenate([top, top + (0, 1, 0), [[50, 0, 0], [51, 0, 0], [50, 1, 0]]])
    faces = [[i, i + 1, i + 10] for i in range(9)] + [[i + 1, i + 11, i + 10]
                                                      for i in range(9)] + [[20, 21, 22]]
    faces = np.asarray(faces)
    colors = np.zeros((23, 3))
    known = np.zeros(23, bool)
    known[[0, 10]], colors[[0, 10]] = True, (255, 0, 0)
    known[[9, 19]], colors[[9, 19]] = True, (0, 0, 255)
    nearest = fill_hidden(verts, faces, colors, known, 0)
    assert np.all(nearest[[1, 2, 11]] == (255, 0, 0)) and np.all(nearest[[8, 18]] == (0, 0, 255))
    assert np.all(nearest[20:] == np.median(colors[known], 0))
    smooth = fill_hidden(verts, faces, colors, known, 50)
    assert np.all(smooth[known] == colors[known])
    red = smooth[:10, 0]
    assert np.all(np.diff(red) <= 1e-9) and 0 < red[5] < 255


def test_deterministic(scene, flat):
    a = sample_vertex_colors(scene, flat, _camera())
    b = sample_vertex_colors(scene, flat, _camera())
    for person, layers in a.colors.items():
        for layer, colors in layers.items():
            assert np.array_equal(colors, b.colors[person][layer])


def test_layer_label_ids_cihp():
    ids = layer_label_ids("cihp")
    assert set(ids["upper"]) == {5, 6} and set(ids["skirt"]) == {6, 12}
    assert set(ids["body"]) == {10, 13, 14, 15, 16, 17}


@pytest.mark.parametrize("change, match", [
    ({"image": np.zeros((H, W), np.uint8)}, "image: expected .H, W, 3. uint8"),
    ({"image": np.zeros((H, W, 3), np.float32)}, "image: expected .H, W, 3. uint8"),
    ({"image": np.zeros((H, W + 40, 3), np.uint8)}, "image is 200x120 pixels"),
    ({"label_map": np.zeros((H + 1, W), np.int64)}, "label_map: expected"),
    ({"label_map": np.zeros((H, W), np.float32)}, "label_map: expected"),
    ({"layer_labels": {"body": (10,)}}, r"layer_labels: no label indices for layer\(s\)"),
    ({"person_regions": {0: np.zeros((H, W), np.int64)}}, r"person_regions\[0\]"),
])
def test_bad_arguments(scene, flat, change, match):
    args = {"layered": scene, "image": flat, "camera": _camera()}
    if "layer_labels" in change:
        args["label_map"] = np.zeros((H, W), np.int64)
    args.update(change)
    with pytest.raises(ValueError, match=match):
        sample_vertex_colors(**args)


@pytest.mark.parametrize("layer, match", [
    ((np.zeros((5, 2), np.float32), np.zeros((1, 3), np.int32)), r"vertices must be float \(V, 3\)"),
    ((np.zeros((5, 3), np.float32), np.array([[0, 1, 5]])), r"face indices must lie in \[0, 5\)"),
    ((np.zeros((5, 3), np.float32), np.zeros((2, 4), np.int32)), r"faces must be integer \(F, 3\)"),
    ((np.full((5, 3), np.nan, np.float32), np.zeros((1, 3), np.int32)), "vertices contain non-finite"),
    ((np.zeros((5, 3), np.float32),), r"expected \(vertices \(V, 3\), faces \(F, 3\)\)"),
])
def test_bad_layer_arrays(flat, layer, match):
    with pytest.raises(ValueError, match=r"layered\[0\]\['upper'\]: " + match):
        sample_vertex_colors({0: {"upper": layer}}, flat, _camera())


def test_wrong_types(scene, flat):
    with pytest.raises(TypeError, match="camera: expected a smplicit.geometry.camera.Camera"):
        sample_vertex_colors(scene, flat, "camera")
    with pytest.raises(TypeError, match=r"layered\[0\]: expected \{layer: \(vertices, faces\)\}"):
        sample_vertex_colors({0: [1, 2]}, flat, _camera())
    with pytest.raises(ValueError, match="person ids must be integers"):
        sample_vertex_colors({"a": {}}, flat, _camera())


def test_unknown_layer_and_bad_config(flat):
    with pytest.raises(ValueError, match=r"unknown layer\(s\) \['shirt'\]"):
        sample_vertex_colors({0: {"shirt": _sphere((0, 0, 0), 0.3)}}, flat, _camera())
    with pytest.raises(ValueError, match="VertexColorConfig.visibility"):
        VertexColorConfig(visibility="magic")
    with pytest.raises(ValueError, match="VertexColorConfig.edge_erosion_px"):
        VertexColorConfig(edge_erosion_px=-1)


@pytest.fixture(scope="module", params=["selected", "scalar_rgb"])
def rgb_variant(request) -> str | None:
    """The variant this machine renders with (None: ``select_variant()``), and scalar_rgb."""
    return None if request.param == "selected" else "scalar_rgb"


def test_render_colored_shows_vertex_colours(rgb_variant):
    """Mitsuba with a vertex_color attribute: a sphere red on its +x half, blue on the other,
    under a uniform white sky; a layer without colours renders in its fallback colour, the
    same as render_rgb's flat colour."""
    camera = _camera()
    sphere = _sphere((0, 0, 0), 0.5)
    colors = np.where(sphere[0][:, :1] > 0, [[220, 30, 30]], [[30, 30, 220]]).astype(np.uint8)
    sky = LightRig((1.0, 1.0, 1.0), ())
    settings = RenderSettings(spp=16, background=(1.0, 1.0, 1.0), variant=rgb_variant,
                              max_depth=2)
    picture = render_colored({0: {"upper": sphere}}, {0: {"upper": colors}}, camera, settings,
                             lights=sky)
    assert picture.shape == (H, W, 3) and picture.dtype == np.uint8
    row = H // 2
    right = picture[row - 4: row + 4, W // 2 + 12: W // 2 + 20].reshape(-1, 3)
    left = picture[row - 4: row + 4, W // 2 - 20: W // 2 - 12].reshape(-1, 3)
    assert _error(right.mean(0, keepdims=True), (220, 30, 30))[0] <= 6  # MC noise: means
    assert _error(left.mean(0, keepdims=True), (30, 30, 220))[0] <= 6
    assert np.all(picture[2, 2] == 255)
    clay = render_colored({0: {"upper": sphere}}, {}, camera, settings, lights=sky,
                          fallback_colors={"upper": (40, 160, 70)})
    flat = render_rgb([RenderMesh("s", *sphere, tuple(srgb_to_linear(
        np.array([40, 160, 70]) / 255.0)))], camera, settings, lights=sky)
    assert np.abs(clay.astype(int) - flat.astype(int)).mean() < 1.0
    with pytest.raises(ValueError, match=r"colors\[0\]\['upper'\]: expected uint8"):
        render_colored({0: {"upper": sphere}}, {0: {"upper": colors[:10]}}, camera)
    with pytest.raises(ValueError, match=r"colors: given for \(person, layer\) \[\(1, 'upper'\)\]"):
        render_colored({0: {"upper": sphere}}, {1: {"upper": colors}}, camera)


def _synthetic_people(body, seed: int, shift_px: float):
    """A synthetic scene's true layers (body + posed garments per person), moved sideways by
    ``shift_px`` pixels (a fit that is off), an analytic image with a distinct flat colour
    per (person, layer), and the scene's CIHP parse of the true layers."""
    import torch

    from smplicit.synth.scenes import SceneConfig, generate_scene

    scene = generate_scene(f"s{seed}", seed, SceneConfig(spp=1, max_people=2), body)
    camera, rng = scene.camera, np.random.default_rng(seed)
    layered, truth = {}, {}
    with torch.no_grad():
        for person in scene.people:
            verts = body(person.shape, person.pose, person.transl).vertices[0].numpy()
            layers = {"body": (verts.astype(np.float32), body.faces.numpy().astype(np.int32))}
            for slot, garment, posed in person.garments:
                layers[slot] = (posed.astype(np.float32), np.asarray(garment.faces, np.int32))
            layered[person.id] = layers
    owners = [(p, la) for p in sorted(layered) for la in layered[p]]
    truth = {o: tuple(int(c) for c in rng.integers(20, 236, 3)) for o in owners}
    meshes = [RenderMesh(f"p{p}/{la}", *layered[p][la]) for p, la in owners]
    big = camera.resized(4 * camera.width, 4 * camera.height)
    palette = np.array([truth[o] for o in owners] + [BACKGROUND], np.float64)
    picture = palette[render_index(meshes, big).mesh_index]
    image = np.round(picture.reshape(camera.height, 4, camera.width, 4, 3).mean((1, 3)))
    depth = np.median([camera.R_array[2] @ v.mean(0) + camera.t[2]
                       for layers in layered.values() for v, _ in layers.values()])
    shift = camera.R_array[0] * shift_px * depth / camera.fx
    moved = {p: {la: ((v + shift).astype(np.float32), f) for la, (v, f) in layers.items()}
             for p, layers in layered.items()}
    return moved, image.astype(np.uint8), scene.cloth_segmentation, camera, truth


@pytest.mark.slow
def test_synthetic_people_with_labels(anny_body):
    """Real bodies and procedural garments (open sheets, several people): with the fit
    3 px off, the parse labels keep nearly every vertex at its layer's true colour."""
    layered, image, labels, camera, truth = _synthetic_people(anny_body, 1, 3.0)
    told = sample_vertex_colors(layered, image, camera, label_map=labels)
    blind = sample_vertex_colors(layered, image, camera)
    for owner, true in truth.items():
        person, layer = owner
        within = (_error(told.colors[person][layer], true) <= 20).mean()
        assert within > 0.9, (owner, within, told.records[person][layer])
    blind_within = np.mean([(_error(blind.colors[p][la], t) <= 20).mean()
                            for (p, la), t in truth.items()])
    assert blind_within < 0.9


def _benchmark() -> None:
    """Visibility step alone, zbuffer vs raycast, ~250k vertices, three image sizes."""
    import statistics
    import time

    from smplicit.render.vertex_colors import visibility as vc

    layered = {p: {la: _sphere((0.5 * (p - 1) + 0.2 * k - 0.4, 0.15 * k - 0.3,
                                -0.3 * p + 0.1 * k), 0.35, 6)
                   for k, la in enumerate(("body", "upper", "pants")[:3 - p])}
               for p in range(2)}
    print("vertices", sum(len(v) for L in layered.values() for v, _ in L.values()),
          "faces", sum(len(f) for L in layered.values() for _, f in L.values()))
    for width, height in ((512, 384), (1024, 768), (2048, 1536)):
        camera = Camera.look_at((0, 0, 3.2), (0, 0, 0), fov_y_deg=40, width=width,
                                height=height)
        for visibility, erosion in (("zbuffer", 2), ("raycast", 0), ("raycast", 2)):
            cfg = VertexColorConfig(visibility=visibility, edge_erosion_px=erosion)
            layers = vc.check_layered(layered)
            vc.layer_visibility(layers, camera, cfg)  # warm: open3d import, caches
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                vc.layer_visibility(layers, camera, cfg)
                times.append(time.perf_counter() - t0)
            print(f"{width}x{height} {visibility:8s} erosion={erosion}: median "
                  f"{statistics.median(times):.3f} s, min {min(times):.3f} s, visible "
                  f"{sum(int(la.visible.sum()) for la in layers)}")


if __name__ == "__main__":  # python tests/test_vertex_colors.py: the visibility timings
    _benchmark()
