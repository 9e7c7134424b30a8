"""Procedural garments: parameters move the geometry as documented; every garment is one open
surface outside the body, deterministic, and works on a non-average shape."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from smplicit.body.joints import PART
from smplicit.core.meshing import vertex_adjacency
from smplicit.synth import (
    CLUSTER_POSE,
    PROTOTYPES,
    HairParams,
    PantsParams,
    ShoeParams,
    SkirtParams,
    UpperParams,
    garment_to_posed,
    make_garment,
    sample_garment,
)
from smplicit.synth.garment_body import body_context
from smplicit.synth.garment_mesh import boundary_edges

TALL_HEAVY = [0.5, 0.5, 0.5, 0.9, 1.0, 0.5]  # gender, age, muscle, weight, height, proportions
SHAPES = {"average": [0.5] * 6, "tall-heavy": TALL_HEAVY}


def shape_tensor(name: str) -> torch.Tensor:
    return torch.tensor([SHAPES[name]], dtype=torch.float32)


@pytest.fixture(scope="module")
def prototypes(anny_body):
    """(shape name, prototype name) -> Garment, built once for the module."""
    return {
        (s, name): make_garment(anny_body, shape_tensor(s), p.cluster, p)
        for s in SHAPES
        for name, p in PROTOTYPES.items()
    }


def build(body, params, shape="average"):
    return make_garment(body, shape_tensor(shape), params.cluster, params)


def num_components(vertices, faces) -> int:
    from scipy.sparse.csgraph import connected_components

    return connected_components(vertex_adjacency(len(vertices), faces), directed=False)[0]


@pytest.mark.parametrize("shape", list(SHAPES))
@pytest.mark.parametrize("name", list(PROTOTYPES))
def test_prototype_is_one_open_surface_outside_the_body(anny_body, prototypes, shape, name):
    g = prototypes[(shape, name)]
    assert g.vertices.dtype == np.float32 and g.faces.dtype == np.int64
    assert g.canonical_pose == CLUSTER_POSE[g.cluster]
    # Open: hems, cuffs, necklines and openings are boundary edges; no edge has > 2 faces.
    assert len(boundary_edges(g.faces)) > 0
    edges = np.sort(np.concatenate([g.faces[:, [0, 1]], g.faces[:, [1, 2]], g.faces[:, [2, 0]]]), 1)
    assert np.unique(edges, axis=0, return_counts=True)[1].max() <= 2
    # One piece (shoes: a left and a right piece, stored as parts).
    if g.cluster == "shoes":
        assert g.parts == ("left", "right")
        left, right = g.part_mesh("left"), g.part_mesh("right")
        assert left[0][:, 0].min() > 0 and right[0][:, 0].max() < 0
        assert num_components(*left) == 1 and num_components(*right) == 1
    else:
        assert num_components(g.vertices, g.faces) == 1
    # Outside the body: vertices at least ~2 mm off the skin, face centres outside too.
    ctx = body_context(anny_body, shape_tensor(shape), g.canonical_pose)
    assert ctx.signed_distance(g.vertices.astype(np.float64)).min() >= 0.002
    centres = g.vertices[g.faces].mean(1).astype(np.float64)
    assert ctx.signed_distance(centres).min() > 0.0
    covered = g.covered_body_vertices
    assert covered.dtype == np.int64 and len(covered) > 0
    assert len(np.unique(covered)) == len(covered) and covered.max() < anny_body.num_vertices


def covered_arm_vertices(body, garment) -> int:
    arm = np.isin(body.part_labels.numpy(), [PART["left_arm"], PART["right_arm"]])
    return int(arm[garment.covered_body_vertices].sum())


def test_longer_sleeves_cover_more_arm(anny_body):
    sweep = [build(anny_body, UpperParams(sleeve_length=s)) for s in (0.0, 0.25, 0.5, 0.75, 1.0)]
    counts = [covered_arm_vertices(anny_body, g) for g in sweep]
    reach = [float(np.abs(g.vertices[:, 0]).max()) for g in sweep]
    assert all(a < b for a, b in itertools.pairwise(counts)), counts
    assert all(a < b for a, b in itertools.pairwise(reach)), reach
    wrist_x = float(body_context(anny_body, shape_tensor("average"), "t").joint("left_wrist")[0])
    assert abs(reach[-1] - wrist_x) < 0.03  # long sleeves end at the wrist


def test_longer_skirts_and_pants_reach_lower(anny_body):
    skirts = [build(anny_body, SkirtParams(length=t)) for t in (0.0, 0.5, 1.0)]
    pants = [build(anny_body, PantsParams(length=t)) for t in (0.2, 0.6, 1.0)]
    for garments in (skirts, pants):
        low = [float(g.vertices[:, 1].min()) for g in garments]
        assert all(a > b + 0.05 for a, b in itertools.pairwise(low)), low


def test_flare_widens_the_skirt_hem(anny_body):
    straight, flared = (build(anny_body, SkirtParams(length=0.7, flare=f)) for f in (0.0, 1.0))

    def hem_width(g):
        return float(np.ptp(g.vertices[g.vertices[:, 1] < g.vertices[:, 1].min() + 0.01, 0]))

    assert hem_width(flared) > hem_width(straight) + 0.1


def test_boot_reaches_higher_than_low_shoe(prototypes):
    shoe, boot = prototypes[("average", "shoe")], prototypes[("average", "boot")]
    assert boot.vertices[:, 1].max() > shoe.vertices[:, 1].max() + 0.05


def test_long_hair_falls_lower_on_the_back(anny_body, prototypes):
    short, long_ = prototypes[("average", "short-hair")], prototypes[("average", "long-hair")]
    ctx = body_context(anny_body, shape_tensor("average"), "t")
    y_neck = float(ctx.joint("neck")[1])
    assert short.vertices[:, 1].min() > y_neck  # a cap on the head
    lowest = long_.vertices[np.argmin(long_.vertices[:, 1])]
    assert lowest[1] < y_neck - 0.2  # falls well below the shoulders...
    assert lowest[2] < ctx.joint("spine3")[2]  # ...behind the back


def test_open_jacket_has_a_front_gap_the_t_shirt_does_not(anny_body, prototypes):
    ctx = body_context(anny_body, shape_tensor("average"), "t")
    y_chest, z_chest = ctx.joint("spine3")[1], ctx.joint("spine3")[2]

    def near_front_midline(g):
        v = g.vertices
        band = (np.abs(v[:, 1] - y_chest) < 0.05) & (v[:, 2] > z_chest)
        return int((band & (np.abs(v[:, 0]) < 0.01)).sum())

    assert near_front_midline(prototypes[("average", "open-jacket")]) == 0
    assert near_front_midline(prototypes[("average", "t-shirt")]) > 0


def test_sampling_is_deterministic_by_seed(anny_body):
    shape = shape_tensor("average")
    for cluster in CLUSTER_POSE:
        a, b = (sample_garment(anny_body, shape, cluster, np.random.default_rng(7)) for _ in "ab")
        assert a.params == b.params
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)
        other = sample_garment(anny_body, shape, cluster, 8)
        assert other.params != a.params


def test_params_are_checked_and_sampled_in_range():
    with pytest.raises(ValueError, match="sleeve_length"):
        UpperParams(sleeve_length=1.5)
    rng = np.random.default_rng(0)
    for cls in (UpperParams, PantsParams, SkirtParams, ShoeParams, HairParams):
        for _ in range(20):
            p = cls.sample(rng)
            for name, (lo, hi) in cls.RANGES.items():
                assert lo <= getattr(p, name) <= hi


def test_make_garment_rejects_mismatched_cluster(anny_body):
    with pytest.raises(TypeError, match="needs PantsParams"):
        make_garment(anny_body, shape_tensor("average"), "pants", SkirtParams())
    with pytest.raises(ValueError, match="cluster must be"):
        make_garment(anny_body, shape_tensor("average"), "dress", SkirtParams())


def test_garment_to_posed_follows_the_body(anny_body, prototypes):
    from smplicit.body import canonical_pose

    shape = shape_tensor("average")
    pants = prototypes[("average", "long-pants")]
    transl = torch.tensor([[0.1, -0.2, 0.3]])
    posed = garment_to_posed(anny_body, pants, shape, canonical_pose("a"), transl)
    np.testing.assert_allclose(posed, pants.vertices + transl.numpy(), atol=1e-5)
    # Raising the left knee moves the left trouser leg forward, not the right one.
    pose = canonical_pose("a")
    pose[0, 1] = torch.tensor([-0.8, 0.0, 0.04])  # left hip flexed
    posed = garment_to_posed(anny_body, pants, shape, pose)
    left_shin = (pants.vertices[:, 0] > 0.05) & (pants.vertices[:, 1] < -0.7)
    right_shin = (pants.vertices[:, 0] < -0.05) & (pants.vertices[:, 1] < -0.7)
    assert (posed[left_shin, 2] - pants.vertices[left_shin, 2]).mean() > 0.2
    assert np.abs(posed[right_shin] - pants.vertices[right_shin]).max() < 1e-4
