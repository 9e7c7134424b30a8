"""Shared fixtures: the Anny body is built once per test session (its first build is slow)."""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from smplicit.body.joints import SMPL_PARENTS


def assert_close(actual, expected, atol: float, rtol: float = 0.0, msg: str = ""):
    """torch.testing.assert_close with explicit tolerances (no silent defaults)."""
    torch.testing.assert_close(
        torch.as_tensor(actual), torch.as_tensor(expected), atol=atol, rtol=rtol, msg=msg or None
    )


# Pipeline overrides for tests: few rays and iterations, no start search or regressor (tested
# on their own in test_fitting.py and test_start_regressor.py), coarse meshes, cheap side views.
FAST = [
    "fit_garments.fit.iterations=6", "fit_garments.fit.positive_rays=60",
    "fit_garments.fit.negative_rays=40", "fit_garments.fit.samples_per_ray=6",
    "fit_garments.fit.init_from_prototypes=false", "fit_garments.fit.start=search",
    "fit_garments.fit.search_codes=0",
    "fit_garments.fit.race_starts=1", "mesh_layers.resolution=64",
    "fit_garments.fit.mesh_resolution=64", "render_check.rgb_spp=1",
]  # fmt: skip


@pytest.fixture(scope="module")
def one_thread():
    """Tiny tensors: one thread is as fast, and much faster when other jobs share the CPU
    (two-thread OpenMP on two busy cores was measured 30x slower per training step)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def anny_body():
    from smplicit.body import BodyConfig, build_body_model

    return build_body_model(BodyConfig(model="anny"))


def make_synthetic_smpl(path: Path, num_verts: int = 6890, seed: int = 0) -> Path:
    """Write a small SMPL-format model: random template, blend shapes and regressor on the
    real 24-joint tree, in the official pickle layout (kintree_table, J_regressor, ...)."""
    rng = np.random.default_rng(seed)
    # Joints at plausible places of a 1.7 m person, vertices scattered around them.
    joints = np.zeros((24, 3))
    joints[0] = (0, -0.22, 0)
    offsets = {1: (0.07, -0.09, 0), 2: (-0.07, -0.09, 0), 3: (0, 0.1, 0), 4: (0.03, -0.38, 0),
               5: (-0.03, -0.38, 0), 6: (0, 0.14, 0), 7: (0, -0.4, -0.04), 8: (0, -0.4, -0.04),
               9: (0, 0.05, 0.02), 10: (0, -0.05, 0.12), 11: (0, -0.05, 0.12), 12: (0, 0.22, 0),
               13: (0.08, 0.12, 0), 14: (-0.08, 0.12, 0), 15: (0, 0.09, 0.05), 16: (0.1, 0.03, 0),
               17: (-0.1, 0.03, 0), 18: (0.26, 0, 0), 19: (-0.26, 0, 0), 20: (0.25, 0, 0),
               21: (-0.25, 0, 0), 22: (0.08, 0, 0), 23: (-0.08, 0, 0)}  # fmt: skip
    for j in range(1, 24):
        joints[j] = joints[SMPL_PARENTS[j]] + np.asarray(offsets[j])
    owner = rng.integers(0, 24, num_verts)
    v_template = joints[owner] + rng.normal(0, 0.04, (num_verts, 3))
    weights = np.full((num_verts, 24), 0.0)
    weights[np.arange(num_verts), owner] = 0.8
    weights[np.arange(num_verts), [max(SMPL_PARENTS[o], 0) for o in owner]] += 0.2
    regressor = np.zeros((24, num_verts))
    for j in range(24):
        idx = np.flatnonzero(owner == j)
        regressor[j, idx] = 1.0 / len(idx)
    kintree = np.stack([np.asarray(SMPL_PARENTS, dtype=np.int64), np.arange(24)])
    kintree[0, 0] = 4294967295  # the official files store the root's parent as uint32 -1
    import scipy.sparse

    data = {
        "v_template": v_template,
        "shapedirs": rng.normal(0, 0.01, (num_verts, 3, 10)),
        "posedirs": rng.normal(0, 0.001, (num_verts, 3, 207)),
        "J_regressor": scipy.sparse.csc_matrix(regressor),
        "weights": weights,
        "kintree_table": kintree,
        "f": rng.integers(0, num_verts, (13776, 3)).astype(np.uint32),
    }
    with open(path, "wb") as f:
        pickle.dump(data, f, protocol=2)
    return path


@pytest.fixture(scope="session")
def synthetic_smpl_path(tmp_path_factory) -> Path:
    return make_synthetic_smpl(tmp_path_factory.mktemp("smpl") / "SMPL_NEUTRAL.pkl")
