"""Body layer: shapes, gradients, canonical poses, point skinning, clusters, SMPL loading."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_close

from smplicit.body import BodyConfig, build_body_model, canonical_pose
from smplicit.body.joints import JOINT, PART_NAMES
from smplicit.body.lbs import axis_angle_to_matrix, rotation_between
from smplicit.formats.safe_pickle import UnsafePickleError, load_pickle


def realistic_pose(batch: int = 1) -> torch.Tensor:
    """Arms lowered and bent, one leg forward, knee bent, body turned: no self-contact."""
    pose = torch.zeros(batch, 24, 3)
    pose[:, JOINT["left_shoulder"]] = torch.tensor([0.0, 0.0, -0.6])
    pose[:, JOINT["right_shoulder"]] = torch.tensor([0.0, 0.0, 0.6])
    pose[:, JOINT["left_elbow"]] = torch.tensor([0.0, -0.5, 0.0])
    pose[:, JOINT["right_elbow"]] = torch.tensor([0.0, 0.5, 0.0])
    pose[:, JOINT["left_hip"]] = torch.tensor([-0.4, 0.0, 0.0])
    pose[:, JOINT["right_hip"]] = torch.tensor([0.3, 0.0, 0.0])
    pose[:, JOINT["left_knee"]] = torch.tensor([0.6, 0.0, 0.0])
    pose[:, 0] = torch.tensor([0.0, 0.5, 0.0])
    return pose


def surface_samples(body, out, n: int, seed: int = 0) -> torch.Tensor:
    """(1, n, 3) random points on the faces of a body output."""
    g = torch.Generator().manual_seed(seed)
    faces = body.faces[torch.randint(len(body.faces), (n,), generator=g)]
    w = torch.rand(n, 3, generator=g)
    w = w / w.sum(1, keepdim=True)
    return (out.vertices[0][faces] * w[..., None]).sum(1)[None]


def test_rodrigues_and_rotation_between():
    rv = torch.tensor([[0.0, 0.0, torch.pi / 2]])
    assert_close(axis_angle_to_matrix(rv)[0] @ torch.tensor([1.0, 0, 0]), [0.0, 1, 0], atol=1e-6)
    assert_close(axis_angle_to_matrix(torch.zeros(1, 3))[0], torch.eye(3), atol=1e-7)
    a, b = torch.tensor([[1.0, 2.0, 3.0]]), torch.tensor([[-2.0, 0.5, 1.0]])
    R = rotation_between(a, b)
    assert_close(R[0] @ (a[0] / a.norm()), b[0] / b.norm(), atol=1e-6)


def test_anny_shapes_and_dtypes(anny_body):
    B = 2
    out = anny_body(anny_body.default_shape(B), realistic_pose(B), torch.zeros(B, 3))
    V = anny_body.num_vertices
    assert out.vertices.shape == (B, V, 3) and out.vertices.dtype == torch.float32
    assert out.joints.shape == (B, 24, 3)
    assert out.transforms.shape == (B, 24, 4, 4)
    assert out.faces.shape[1] == 3 and out.faces.dtype == torch.int64
    assert int(out.faces.max()) < V
    assert_close(anny_body.weights.sum(1), torch.ones(V), atol=1e-5)
    with pytest.raises(ValueError, match=r"\(B, 6\)"):
        anny_body(torch.zeros(1, 3))
    with pytest.raises(ValueError, match="pose must be"):
        anny_body(anny_body.default_shape(1), torch.zeros(1, 23, 3))


def test_anny_canonical_frame_and_t_pose(anny_body):
    c = anny_body.canonical(anny_body.default_shape(1), "t")
    J = c.joints[0]
    assert_close(J[JOINT["pelvis"]], [0.0, -0.22, 0.0], atol=1e-5)
    # Y up: head above pelvis above ankles; +X is the body's left.
    assert J[JOINT["head"], 1] > J[JOINT["pelvis"], 1] > J[JOINT["left_ankle"], 1]
    assert J[JOINT["left_shoulder"], 0] > 0 > J[JOINT["right_shoulder"], 0]
    # T-pose: the whole arm chain is horizontal.
    for side in ("left", "right"):
        chain = J[[JOINT[f"{side}_{n}"] for n in ("shoulder", "elbow", "wrist", "hand")]]
        assert_close(chain[:, 1], chain[:1, 1].expand(4), atol=1e-4)
    # The body faces +Z: the nose (frontmost head vertex) is in front of the head joint.
    head = c.vertices[0][anny_body.region_mask("head")]
    assert head[:, 2].max() > J[JOINT["head"], 2] + 0.05
    # A-pose opens the legs: the ankles move apart, the upper body does not move.
    a = anny_body.canonical(anny_body.default_shape(1), "a")
    width_t = c.joints[0, JOINT["left_ankle"], 0] - c.joints[0, JOINT["right_ankle"], 0]
    width_a = a.joints[0, JOINT["left_ankle"], 0] - a.joints[0, JOINT["right_ankle"], 0]
    assert width_a > width_t + 0.03
    assert_close(a.joints[0, JOINT["head"]], J[JOINT["head"]], atol=1e-6)
    with pytest.raises(ValueError, match="canonical pose"):
        canonical_pose("x")


def test_anny_phenotypes_change_the_body(anny_body):
    shape = anny_body.default_shape(2)
    shape[1, 4] = 1.0  # height
    v = anny_body.canonical(shape).vertices
    height = v[:, :, 1].max(1).values - v[:, :, 1].min(1).values
    assert height[1] > height[0] + 0.05


def test_gradients_flow_to_shape_and_pose(anny_body):
    shape = anny_body.default_shape(1).requires_grad_(True)
    pose = (0.1 * torch.randn(1, 24, 3)).requires_grad_(True)
    out = anny_body(shape, pose, torch.zeros(1, 3))
    (out.vertices[..., 1].mean() + out.vertices[..., 0].pow(2).mean()).backward()
    assert shape.grad is not None and shape.grad.abs().sum() > 0
    assert pose.grad is not None and pose.grad.abs().sum() > 0


def test_canonical_surface_points_land_on_posed_surface(anny_body):
    shape = anny_body.default_shape(1)
    canon = anny_body.canonical(shape, "t")
    posed = anny_body(shape, realistic_pose(), torch.tensor([[0.3, 0.1, 2.5]]))
    # A body vertex skinned as a free point must land exactly on its posed vertex.
    idx = torch.arange(0, anny_body.num_vertices, 5)
    moved = anny_body.skin_points(canon.vertices[:, idx], canon, posed)
    err = (moved - posed.vertices[:, idx]).norm(dim=-1)
    assert err.max() < 1e-3, f"max {err.max():.2e} m"


def test_unskin_inverts_skin(anny_body):
    shape = anny_body.default_shape(1)
    canon = anny_body.canonical(shape, "t")
    posed = anny_body(shape, realistic_pose(), torch.tensor([[0.3, 0.1, 2.5]]))
    p = surface_samples(anny_body, canon, 3000)
    q = anny_body.skin_points(p, canon, posed)
    back = anny_body.unskin_points(q, canon, posed)
    # Exact in the direction that is well defined: what unskin returns skins back onto q.
    assert (anny_body.skin_points(back, canon, posed) - q).norm(dim=-1).max() < 1e-4
    # unskin(skin(p)) = p except where skinning folds space (a posed point with two
    # preimages near a bent joint); those are few.
    err = (back - p).norm(dim=-1)[0]
    assert (err < 1e-4).float().mean() > 0.98, f"{(err >= 1e-4).float().mean():.3f} differ"
    assert err.median() < 1e-5


def test_skin_points_to_a_pose_and_blending(anny_body):
    shape = anny_body.default_shape(1)
    t, a = anny_body.canonical(shape, "t"), anny_body.canonical(shape, "a")
    moved = anny_body.skin_points(t.vertices, t, a)
    assert (moved - a.vertices).norm(dim=-1).max() < 1e-4
    p = surface_samples(anny_body, t, 500)
    blended = anny_body.skin_points(p, t, a, k=4)
    assert blended.shape == p.shape and torch.isfinite(blended).all()


def test_part_labels_and_clusters(anny_body):
    labels = anny_body.part_labels
    assert labels.shape == (anny_body.num_vertices,)
    counts = torch.bincount(labels, minlength=len(PART_NAMES))
    assert (counts > 100).all(), dict(zip(PART_NAMES, counts.tolist()))
    c = anny_body.canonical(anny_body.default_shape(1)).vertices[0]
    # Left arm vertices are on the body's left (+X), feet are at the bottom.
    assert c[anny_body.region_mask("left_arm"), 0].min() > 0.1
    assert c[anny_body.region_mask("feet"), 1].max() < c[anny_body.region_mask("legs"), 1].max()
    k1 = anny_body.vertex_clusters(("torso", "arms"), 500)
    k2 = anny_body.vertex_clusters(["torso", "arms"], 500)
    assert torch.equal(k1, k2) and len(set(k1.tolist())) == 500
    assert anny_body.region_mask(("torso", "arms"))[k1].all()
    # Spread: farthest-point samples are far apart compared with random picks.
    pts = c[k1]
    nn = torch.cdist(pts, pts).fill_diagonal_(1e9).min(1).values
    assert nn.min() > 0.01
    with pytest.raises(ValueError, match="unknown body part"):
        anny_body.region_mask("tail")


@pytest.mark.parametrize("model", ["anny", "smpl"])
def test_posing_a_vertex_subset_gives_those_vertices_of_the_whole_body(
        model, anny_body, synthetic_smpl_path):
    """``vertex_index`` poses only some vertices (registration compares 2000): the same
    vertices, joints and transforms as the whole body, and gradients to shape and pose."""
    body = anny_body if model == "anny" else build_body_model(
        BodyConfig(model="smpl", smpl_path=str(synthetic_smpl_path)))
    shape = (torch.rand(2, body.num_shape_params) if model == "anny"
             else 0.5 * torch.randn(2, body.num_shape_params)).requires_grad_(True)
    pose, transl = realistic_pose(2), torch.randn(2, 3)
    index = torch.randperm(body.num_vertices, generator=torch.Generator().manual_seed(0))[:500]
    whole = body(shape, pose, transl)
    part = body(shape, pose, transl, vertex_index=index)
    assert part.vertices.shape == (2, 500, 3)
    assert_close(part.vertices, whole.vertices[:, index], atol=1e-5)
    assert_close(part.joints, whole.joints, atol=1e-6)
    assert_close(part.transforms, whole.transforms, atol=1e-6)
    part.vertices.sum().backward()
    assert shape.grad is not None and shape.grad.abs().sum() > 0


def test_synthetic_smpl_file_loads_and_poses(synthetic_smpl_path):
    body = build_body_model(BodyConfig(model="smpl", smpl_path=str(synthetic_smpl_path)))
    assert body.num_vertices == 6890 and body.num_shape_params == 10
    betas = 0.5 * torch.randn(2, 10)
    pose = 0.3 * torch.randn(2, 24, 3)
    transl = torch.randn(2, 3)
    out = body(betas, pose, transl)
    assert out.vertices.shape == (2, 6890, 3)
    # Same result as smplx's own SMPL layer.
    ref = body._reference[0](
        betas=betas, global_orient=pose[:, 0], body_pose=pose[:, 1:].reshape(2, 69), transl=transl
    )
    assert_close(out.vertices, ref.vertices, atol=1e-5)
    assert_close(out.joints, ref.joints[:, :24], atol=1e-5)
    canon = body.canonical(betas[:1])
    moved = body.skin_points(canon.vertices[:, :100], canon, body(betas[:1], pose[:1]))
    assert moved.shape == (1, 100, 3)


def test_smpl_file_errors(tmp_path, synthetic_smpl_path):
    with pytest.raises(ValueError, match="smpl_path"):
        build_body_model(BodyConfig(model="smpl"))
    with pytest.raises(FileNotFoundError, match="not found"):
        build_body_model(BodyConfig(model="smpl", smpl_path=str(tmp_path / "nope.pkl")))
    data = load_pickle(synthetic_smpl_path)
    data["weights"] = data["weights"][:, :10]
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(pickle.dumps(data))
    with pytest.raises(ValueError, match=r"weights must have shape \(6890, 24\)"):
        build_body_model(BodyConfig(model="smpl", smpl_path=str(bad)))


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("echo pwned",))


def test_restricted_unpickler(tmp_path):
    good = tmp_path / "good.pkl"
    good.write_bytes(pickle.dumps({"a": np.arange(3), "b": [1, None, "x"]}))
    assert load_pickle(good)["a"].tolist() == [0, 1, 2]
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps(_Evil()))
    with pytest.raises(UnsafePickleError, match=r"evil\.pkl.*posix\.system|evil\.pkl.*system"):
        load_pickle(evil)
    junk = tmp_path / "junk.pkl"
    junk.write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match="junk.pkl"):
        load_pickle(junk)


def test_building_anny_imports_neither_warp_nor_dynamo_and_dynamo_still_works():
    """Anny imports roma, which imports TorchDynamo to wrap two functions (1.7 s), and its
    default skinning imports warp (0.5 s, and a CUDA notice on stderr). A fresh process that
    builds and poses the body loads neither, prints nothing of theirs, and can still import
    the real Dynamo afterwards."""
    import subprocess
    import sys

    code = ("import sys, torch; from smplicit.body import build_body_model; "
            "body = build_body_model(); "
            "out = body(torch.full((1, 6), 0.5), torch.zeros(1, 24, 3)); "
            "print('posed', out.vertices.shape[1], file=sys.stderr); "
            "print('loaded', 'torch._dynamo' in sys.modules, 'warp' in sys.modules); "
            "import torch._dynamo; print('dynamo', callable(torch._dynamo.optimize))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, cwd=Path(__file__).resolve().parents[1])
    assert "posed" in done.stderr
    assert "Warp" not in done.stderr and "Warp" not in done.stdout, done.stderr
    assert "loaded False False" in done.stdout, done.stdout
    assert "dynamo True" in done.stdout, done.stdout
