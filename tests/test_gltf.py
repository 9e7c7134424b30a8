"""smplicit.gltf: the GLB writer, its skin (the body's joints, per-vertex weights, one bind
pose per canonical pose), materials and vertex colours.

The skinning test reads the GLB back with pygltflib and applies glTF's own skinning formula
in numpy (nodes' TRS -> global matrices, joint matrix = G_j @ IBM_j, blend by the weights),
then compares it with the project's rule, ``SMPLicit.pose_mesh``, on shipped garments.
"""

from __future__ import annotations

import io

import numpy as np
import pygltflib
import pytest
import torch
import trimesh

from smplicit.body import SMPL_JOINT_NAMES, SMPL_PARENTS
from smplicit.body.lbs import axis_angle_to_matrix
from smplicit.core.model import SMPLicit
from smplicit.editing.outfit import make_pose
from smplicit.gltf import (
    LAYER_COLORS,
    SkinData,
    glb_bytes,
    skin_for_layers,
    srgb_to_linear,
    top_weights,
)
from stages.mesh_export import LAYER_COLORS as STAGE_LAYER_COLORS
from stages.mesh_export import export_bundle, person_glb

pytestmark = pytest.mark.usefixtures("one_thread")

GARMENTS = {"upper": "long-sleeves", "pants": "long-pants"}  # a "t" and an "a" cluster
RESOLUTION = 32
TRANSL = torch.tensor([[0.3, 0.1, -2.0]])


# -- reading a GLB back the way a viewer does -------------------------------------------------
_COMPONENTS = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_accessor(gltf: pygltflib.GLTF2, index: int) -> np.ndarray:
    """An accessor's data, (count, width) (tightly packed views, as glTF allows)."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    dtype = np.dtype(_COMPONENTS[acc.componentType])
    width = _WIDTH[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    data = np.frombuffer(gltf.binary_blob(), dtype, acc.count * width, start)
    return data.reshape(acc.count, width)


def node_globals(gltf: pygltflib.GLTF2) -> list[np.ndarray]:
    """World matrix of every node from its TRS (or matrix) and the scene's hierarchy."""
    def local(node) -> np.ndarray:
        if node.matrix is not None:
            return np.asarray(node.matrix, np.float64).reshape(4, 4).T  # column-major
        m = np.eye(4)
        if node.rotation is not None:
            x, y, z, w = node.rotation
            m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
        if node.scale is not None:
            m[:3, :3] = m[:3, :3] * np.asarray(node.scale)
        if node.translation is not None:
            m[:3, 3] = node.translation
        return m

    out: list[np.ndarray | None] = [None] * len(gltf.nodes)

    def visit(i: int, parent: np.ndarray) -> None:
        out[i] = parent @ local(gltf.nodes[i])
        for c in gltf.nodes[i].children or []:
            visit(c, out[i])

    for i in gltf.scenes[gltf.scene].nodes:
        visit(i, np.eye(4))
    return out


def gltf_skinned_positions(data: bytes) -> dict[str, np.ndarray]:
    """Mesh name -> its vertices as a skin-aware viewer poses them (glTF 2.0, 3.7.3)."""
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    world = node_globals(gltf)
    out = {}
    for node in gltf.nodes:
        if node.mesh is None:
            continue
        prim = gltf.meshes[node.mesh].primitives[0]
        position = read_accessor(gltf, prim.attributes.POSITION).astype(np.float64)
        if node.skin is None:
            out[node.name] = position
            continue
        skin = gltf.skins[node.skin]
        ibm = read_accessor(gltf, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
        joint_matrix = np.stack([world[j] for j in skin.joints]) @ ibm  # (J, 4, 4)
        blend = np.zeros((len(position), 4, 4))
        for s in range(2):
            joints = getattr(prim.attributes, f"JOINTS_{s}", None)  # custom attrs: absent
            if joints is None:
                continue
            j = read_accessor(gltf, joints).astype(np.int64)
            w = read_accessor(gltf, getattr(prim.attributes, f"WEIGHTS_{s}")).astype(np.float64)
            blend += np.einsum("vk,vkij->vij", w, joint_matrix[j])
        out[node.name] = (blend[:, :3, :3] @ position[..., None])[..., 0] + blend[:, :3, 3]
    return out


# -- fixtures ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def garment_model(anny_body):
    return SMPLicit(anny_body)


@pytest.fixture(scope="module")
def person(garment_model):
    """A walking person in a long-sleeved top and long pants: canonical and posed meshes."""
    model = garment_model
    body = model.body
    shape, pose = body.default_shape(1), make_pose("walk", seed=0)
    canonical, posed = {}, {}
    for layer, name in GARMENTS.items():
        code = model.prototype(name)
        mesh = model.mesh_canonical(code, shape, RESOLUTION)
        assert len(mesh.faces) > 100
        canonical[layer] = (mesh.vertices, mesh.faces, model.spec(code.cluster).canonical_pose)
        posed[layer] = model.pose_mesh(mesh, shape, pose, TRANSL).vertices
    with torch.no_grad():
        posed_body = body(shape, pose, TRANSL)
    layers = {"body": (posed_body.vertices[0].numpy(), body.faces.numpy())}
    layers.update({la: (posed[la], canonical[la][1]) for la in GARMENTS})
    return {"body": body, "shape": shape, "pose": pose, "canonical": canonical,
            "layers": layers, "posed_body": posed_body}


def _skin(person, influences: int) -> SkinData:
    return skin_for_layers(person["body"], person["shape"], person["pose"], TRANSL,
                           {la: (v, kind) for la, (v, _, kind) in person["canonical"].items()},
                           influences=influences)


# -- tests ------------------------------------------------------------------------------------
def test_skinned_glb_loads_in_trimesh_and_pygltflib(person, tmp_path):
    assert [person["canonical"][la][2] for la in GARMENTS] == ["t", "a"]
    skin = _skin(person, 4)
    data = person_glb(person["layers"], skin=skin)
    assert data == person_glb(person["layers"], skin=_skin(person, 4))  # deterministic

    # trimesh ignores skins: one geometry per layer, in its bind (canonical) pose.
    scene = trimesh.load(io.BytesIO(data), file_type="glb", force="scene")
    assert set(scene.geometry) == set(person["layers"])
    for layer, (_, faces) in person["layers"].items():
        geom = scene.geometry[scene.graph[layer][1]]
        assert len(geom.faces) == len(faces)
        np.testing.assert_allclose(scene.graph[layer][0], np.eye(4))
        np.testing.assert_array_equal(np.asarray(geom.vertices, np.float32),
                                      skin.layers[layer].vertices)

    gltf = pygltflib.GLTF2.load_from_bytes(data)
    assert [s.name for s in gltf.skins] == ["bind_t", "bind_a"]
    for s in gltf.skins:
        assert [gltf.nodes[j].name for j in s.joints] == list(SMPL_JOINT_NAMES)
        assert gltf.accessors[s.inverseBindMatrices].count == 24
        assert gltf.nodes[s.skeleton].name == "pelvis" and s.skeleton in gltf.scenes[0].nodes
        for j, parent in enumerate(SMPL_PARENTS[1:], start=1):
            assert s.joints[j] in (gltf.nodes[s.joints[parent]].children or [])
    by_name = {n.name: n for n in gltf.nodes if n.mesh is not None}
    assert set(by_name) == set(person["layers"])
    for layer, node in by_name.items():
        kind = "t" if layer == "body" else person["canonical"][layer][2]
        assert gltf.skins[node.skin].name == f"bind_{kind}"
        prim = gltf.meshes[node.mesh].primitives[0]
        assert prim.attributes.JOINTS_0 is not None
        assert getattr(prim.attributes, "JOINTS_1", None) is None  # 4 influences: one set
        joints = read_accessor(gltf, prim.attributes.JOINTS_0)
        weights = read_accessor(gltf, prim.attributes.WEIGHTS_0)
        assert joints.dtype == np.uint8 and joints.max() < 24 and len(joints) == len(weights)
        np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-6)
        assert weights.min() >= 0 and np.all(joints[weights == 0] == 0)
    # The pipeline's bundle carries the same GLB; pygltflib's file reader agrees.
    path = tmp_path / "person0.glb"
    path.write_bytes(export_bundle({0: person["layers"]}, skins={0: skin})["person0.glb"])
    assert path.read_bytes() == data
    back = pygltflib.GLTF2.load(str(path))
    assert len(back.skins) == 2 and back.accessors[back.skins[1].inverseBindMatrices].count == 24


def test_gltf_skinning_matches_the_projects_skinning(person):
    """glTF's formula on the exported accessors gives pose_mesh's vertices: within 1 mm with
    8 influences (exact up to float32); the 4-influence default truncates Anny's up to 6."""
    worst = {}
    for influences in (8, 4):
        data = person_glb(person["layers"], skin=_skin(person, influences))
        posed = gltf_skinned_positions(data)
        for layer in person["layers"]:
            d = np.linalg.norm(posed[layer] - person["layers"][layer][0], axis=1)
            worst[influences, layer] = float(d.max()) * 1000  # mm
    print({k: round(v, 4) for k, v in worst.items()})
    for layer in person["layers"]:  # the body: Anny has no pose correctives to miss
        assert worst[8, layer] < 1.0, (layer, worst)
        assert worst[4, layer] < 6.0, (layer, worst)  # measured: ~2 garments, ~4.5 body
    assert max(worst[4, la] for la in person["layers"]) > worst[8, "upper"]
    # The joint nodes stand where the posed body's joints are.
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    world = node_globals(gltf)
    joints = np.stack([world[j][:3, 3] for j in gltf.skins[0].joints])
    np.testing.assert_allclose(joints, person["posed_body"].joints[0].numpy(), atol=1e-5)


def test_meshes_moved_after_posing_are_reproduced_exactly(person):
    """The pipeline moves posed garments (tops over bottoms, outlines): given the final posed
    vertices, the bind-pose vertices are pulled back so that the viewer lands on them."""
    rng = np.random.default_rng(1)
    moved = {la: person["layers"][la][0] + rng.normal(0, 0.004, person["layers"][la][0].shape)
             .astype(np.float32) for la in GARMENTS}
    canonical = {la: (v, kind) for la, (v, _, kind) in person["canonical"].items()}
    for influences in (4, 8):
        skin = skin_for_layers(person["body"], person["shape"], person["pose"], TRANSL,
                               canonical, influences=influences, posed=moved)
        layers = {**person["layers"], **{la: (moved[la], person["layers"][la][1])
                                         for la in GARMENTS}}
        shown = gltf_skinned_positions(person_glb(layers, skin=skin))
        for layer in GARMENTS:
            d = np.linalg.norm(shown[layer] - moved[layer], axis=1)
            assert d.max() < 1e-5, (influences, layer, d.max())  # float32 storage only
            # Not moved, not pulled: the bind pose stays the canonical mesh (8 influences).
            if influences == 8:
                pulled = skin_for_layers(person["body"], person["shape"], person["pose"], TRANSL,
                                         canonical, influences=8, posed={
                                             la: person["layers"][la][0] for la in GARMENTS})
                np.testing.assert_allclose(pulled.layers[layer].vertices,
                                           person["canonical"][layer][0], rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="no canonical vertices"):
        skin_for_layers(person["body"], person["shape"], person["pose"], TRANSL, canonical,
                        posed={"coat": moved["upper"]})


def test_colours_and_materials_round_trip():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(30, 3)).astype(np.float32)
    f = rng.integers(0, 30, (20, 3))
    rgb8 = rng.integers(0, 256, (30, 3)).astype(np.uint8)
    rgba_f = rng.random((30, 4)).astype(np.float32)
    layers = {"body": (v, f), "upper": (v + 1, f), "skirt": (v - 1, f), "hair": (v, f[:0])}
    data = glb_bytes(layers, colors={"skirt": (1.0, 0.0, 0.0)},
                     vertex_colors={"upper": rgb8, "skirt": rgba_f})
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    assert [m.name for m in gltf.meshes] == ["body", "upper", "skirt"]  # hair has no face
    assert [m.name for m in gltf.materials] == ["body", "upper", "skirt"]
    base = {m.name: m.pbrMetallicRoughness.baseColorFactor for m in gltf.materials}
    np.testing.assert_allclose(base["body"], [*np.array(LAYER_COLORS["body"]) / 255, 1])
    assert base["upper"] == [1.0, 1.0, 1.0, 1.0]  # vertex colours alone colour it
    assert base["skirt"] == [1.0, 0.0, 0.0, 1.0]  # a given colour still wins
    prims = {m.name: m.primitives[0] for m in gltf.meshes}
    assert prims["body"].attributes.COLOR_0 is None
    upper = gltf.accessors[prims["upper"].attributes.COLOR_0]
    assert upper.normalized and upper.componentType == 5121 and upper.type == "VEC4"
    back = read_accessor(gltf, prims["upper"].attributes.COLOR_0)
    np.testing.assert_array_equal(back[:, :3], rgb8)
    assert np.all(back[:, 3] == 255)
    np.testing.assert_array_equal(read_accessor(gltf, prims["skirt"].attributes.COLOR_0), rgba_f)
    for name in ("upper", "skirt"):
        np.testing.assert_array_equal(read_accessor(gltf, prims[name].attributes.POSITION),
                                      layers[name][0])
        assert gltf.materials[prims[name].material].name == name
    # The bundle writes the same GLB from the same colours.
    bundle = export_bundle({3: {"upper": layers["upper"]}}, vertex_colors={3: {"upper": rgb8}})
    assert bundle["person3.glb"] == person_glb({"upper": layers["upper"]},
                                               vertex_colors={"upper": rgb8})
    # sRGB image colours -> glTF's linear COLOR_0 (IEC 61966-2-1), alpha untouched.
    linear = srgb_to_linear(np.array([[0, 10, 255, 7], [128, 200, 64, 255]], np.uint8))
    np.testing.assert_allclose(linear[:, :3], [[0, 10 / 255 / 12.92, 1],
                                               [0.2158605, 0.5775804, 0.0512695]], atol=1e-6)
    np.testing.assert_allclose(linear[:, 3], [7 / 255, 1.0], atol=1e-7)
    with pytest.raises(ValueError, match=r"\(30, 3\) or \(30, 4\)"):
        glb_bytes(layers, vertex_colors={"body": rgb8[:10]})
    with pytest.raises(ValueError, match=r"floats in \[0, 1\]"):
        glb_bytes(layers, vertex_colors={"body": rgba_f * 3})


def test_static_glb_keeps_the_posed_vertices_and_the_layer_table_is_shared():
    assert STAGE_LAYER_COLORS is LAYER_COLORS
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32) + 0.25
    f = np.array([[0, 1, 2], [0, 2, 3]])
    data = person_glb({"pants": (v, f), "body": (v * 2, f)})
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    assert gltf.skins == [] and [n.name for n in gltf.nodes] == ["body", "pants"]  # LAYERS order
    scene = trimesh.load(io.BytesIO(data), file_type="glb", force="scene")
    np.testing.assert_array_equal(scene.geometry["pants"].vertices, v)
    np.testing.assert_array_equal(scene.geometry["pants"].faces, f)
    with pytest.raises(ValueError, match="needs a mesh"):
        glb_bytes({"body": (v, f[:0])})


def test_pose_correctives_of_an_smpl_body_are_baked_in_when_asked(synthetic_smpl_path):
    """glTF skinning has no pose blend shapes: an SMPL body differs from the project's posed
    body by its correctives, unless its posed vertices are given (then it is exact)."""
    from smplicit.body import BodyConfig, build_body_model

    body = build_body_model(BodyConfig(model="smpl", smpl_path=str(synthetic_smpl_path)))
    shape, pose = torch.zeros(1, body.num_shape_params), make_pose("walk", seed=2)
    with torch.no_grad():
        posed = body(shape, pose, TRANSL)
        rest = body.rest(shape)
        correctives = body.pose_correctives(rest, axis_angle_to_matrix(pose))
    expected = posed.vertices[0].numpy()
    layers = {"body": (expected, body.faces.numpy())}
    diff = {}
    for baked in (False, True):
        skin = skin_for_layers(body, shape, pose, TRANSL, influences=8,
                               posed={"body": expected} if baked else None)
        shown = gltf_skinned_positions(person_glb(layers, skin=skin))["body"]
        diff[baked] = float(np.linalg.norm(shown - expected, axis=1).max())
    assert diff[True] < 1e-5
    # Without: off by the correctives, skinned (rigid blends keep their length roughly).
    size = float(np.linalg.norm(correctives[0].numpy(), axis=1).max())
    assert 0.3 * size < diff[False] < 3 * size, (diff, size)


def test_skin_errors_name_what_is_missing(person):
    skin = _skin(person, 4)
    layers = dict(person["layers"])
    layers["hair"] = layers["upper"]
    with pytest.raises(ValueError, match=r"no data for layers \['hair'\]"):
        glb_bytes(layers, skin=skin)
    v, f = person["layers"]["upper"]
    with pytest.raises(ValueError, match="bind-pose vertices"):
        glb_bytes({"upper": (v[:-1], f[f.max(1) < len(v) - 1])}, skin=skin)
    with pytest.raises(ValueError, match="body's own layer"):
        skin_for_layers(person["body"], person["shape"], None, None, {"body": (v, "t")})


def test_top_weights_keeps_the_largest_and_renormalises():
    w = np.zeros((3, 24))
    w[0, [3, 5, 7, 9, 11]] = [0.4, 0.3, 0.15, 0.1, 0.05]  # 5 joints: the smallest goes
    w[1, 2] = 1.0  # 1 joint: three unused slots
    w[2, [0, 1, 2, 3]] = 0.25  # a tie: deterministic, lower index first
    joints, weights = top_weights(w)
    assert joints.tolist() == [[3, 5, 7, 9], [2, 0, 0, 0], [0, 1, 2, 3]]
    np.testing.assert_allclose(weights[0], np.array([0.4, 0.3, 0.15, 0.1]) / 0.95, rtol=1e-6)
    assert weights[1].tolist() == [1.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(weights.astype(np.float64).sum(1), 1.0, rtol=0, atol=1e-7)
    j8, w8 = top_weights(w, 8)
    assert j8.shape == (3, 8) and w8[0, 4] == np.float32(0.05)
