"""Anny body backend (Apache-2.0, MakeHuman CC0 assets inside the ``anny`` wheel).

Shape: Anny's six phenotype parameters in [0, 1] (gender, age, muscle, weight, height,
proportions; 0.5 is average). Pose: the 24-joint SMPL layout, mapped onto groups of Anny's
104 bones (``joints.ANNY_BONE_GROUPS``): each group moves rigidly with its SMPL joint, and the
skinning weights of a group's bones are summed into that joint's weight.

Anny's own rest pose has the arms down at about 45 degrees. SMPL's zero pose is a T-pose, so
for every shape we first rotate shoulders, elbows and wrists until the arm bones are
horizontal; that T-posed mesh is this backend's rest mesh, and pose parameters are applied on
top of it exactly as in SMPL.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import sys
import time
import types
from pathlib import Path

import torch

from smplicit.body.base import BodyModel, RestBody
from smplicit.body.joints import ANNY_BONE_GROUPS, JOINT, NUM_JOINTS, SMPL_JOINT_NAMES
from smplicit.body.lbs import linear_blend_skinning, rotation_between

log = logging.getLogger(__name__)

PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")
PELVIS_CANONICAL = (0.0, -0.22, 0.0)
# Anny is Z-up facing -Y; the canonical frame is Y-up facing +Z: (x, y, z) -> (x, z, -y).
_ANNY_TO_CANONICAL = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_ANNY_CACHE: dict[str, object] = {}


def load_anny(**kwargs):
    """Build (or reuse, within this process) the Anny model; the first build ever takes ~60 s
    while Anny writes its ~0.8 GB cache, later builds ~1 s.

    Anny writes its cache files in place, so a second process reading one mid-write would
    load a truncated file: builds take an exclusive lock in the cache folder (``flock``), and
    the workers of a run wait for the first one's cache instead of each writing their own.
    """
    key = repr(sorted(kwargs.items()))
    if key not in _ANNY_CACHE:
        with _without_dynamo_import():
            import anny
        from anny.paths import get_anny_cache_path

        log.info("building the Anny model (the first build on a machine takes about a minute)")
        t0 = time.perf_counter()
        with _cache_lock(Path(get_anny_cache_path())):
            # Anny's own skinning is never called (poses go through lbs.py); "lbs" keeps it
            # from importing warp (0.5 s and a CUDA notice on stderr).
            model = anny.Anny(**{"skinning_method": "lbs", **kwargs})
            _ANNY_CACHE[key] = model.to(dtype=torch.float32).eval()
        log.info("Anny model built in %.1f s", time.perf_counter() - t0)
    return _ANNY_CACHE[key]


@contextlib.contextmanager
def _without_dynamo_import():
    """Import Anny without importing TorchDynamo (about 1.7 s on 2 cores).

    Anny's rotation library, roma, wraps two functions in ``torch._dynamo.disable`` when it is
    imported; those wrappers only matter under ``torch.compile``, which nothing here uses. For
    the import, a stand-in ``torch._dynamo`` whose ``disable`` returns the function unchanged
    is installed, then removed, so a later real use of Dynamo imports the real one. A process
    that has already imported Dynamo, or roma, imports as usual.
    """
    if "torch._dynamo" in sys.modules or "roma" in sys.modules:
        yield
        return
    shim = types.ModuleType("torch._dynamo")
    shim.disable = lambda fn=None, recursive=True, **_: fn if fn is not None else (lambda f: f)
    sys.modules["torch._dynamo"] = shim
    torch._dynamo = shim
    try:
        yield
    finally:
        sys.modules.pop("torch._dynamo", None)
        if getattr(torch, "_dynamo", None) is shim:
            del torch._dynamo


@contextlib.contextmanager
def _cache_lock(folder: Path):
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock, as before
        yield
        return
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "smplicit-build.lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class AnnyBody(BodyModel):
    """Anny behind the :class:`BodyModel` interface. Shape: (B, 6) phenotypes in [0, 1]."""

    name = "anny"
    num_shape_params = len(PHENOTYPES)
    phenotype_names = PHENOTYPES

    def __init__(self):
        super().__init__()
        model = load_anny()
        if list(model.phenotype_labels) != list(PHENOTYPES):
            raise RuntimeError(f"unexpected Anny phenotypes {model.phenotype_labels}")
        self._anny = [model]  # a list keeps it out of this module's parameters and state_dict
        labels = list(model.bone_labels)
        group = torch.zeros(len(labels), NUM_JOINTS)  # (104, 24) bone -> joint
        head_bone = []
        for j, joint_name in enumerate(SMPL_JOINT_NAMES):
            bones, head = ANNY_BONE_GROUPS[joint_name]
            for bone in bones:
                group[labels.index(bone), j] = 1.0
            head_bone.append(labels.index(head))
        if not torch.all(group.sum(1) == 1):
            missing = [b for b, s in zip(labels, group.sum(1)) if s != 1]
            raise RuntimeError(f"Anny bones not mapped to exactly one joint: {missing}")
        dense = torch.zeros(model.template_vertices.shape[0], len(labels))
        dense.scatter_add_(1, model.vertex_bone_indices.long(), model.vertex_bone_weights.float())
        self.register_buffer("weights", dense @ group, persistent=False)  # (V, 24)
        self.register_buffer("faces", model.get_triangular_faces().long(), persistent=False)
        self.register_buffer("_head_bone", torch.tensor(head_bone), persistent=False)
        self.register_buffer("_to_canonical", _ANNY_TO_CANONICAL.clone(), persistent=False)

    def default_shape(self, batch_size: int = 1) -> torch.Tensor:
        return torch.full((batch_size, self.num_shape_params), 0.5)

    def _anny_rest(self, shape: torch.Tensor,
                   vertex_index: torch.Tensor | None = None) -> RestBody:
        """Anny's own rest pose (arms down), in the canonical frame, pelvis at PELVIS_CANONICAL;
        of the vertices ``vertex_index`` (K,) only, if given."""
        from anny.skinning import skinning as anny_skinning

        model = self._anny[0]
        B = shape.shape[0]
        empty = shape.new_zeros(B, 0)
        coeffs = model._get_phenotype_blendshape_coefficients(shape, empty, empty)
        if vertex_index is None:
            verts = model.get_rest_vertices(coeffs)  # (B, V, 3) Anny frame
        else:
            verts = anny_skinning.apply_linear_blendshape(
                *self._subset_blendshapes(vertex_index), coeffs)  # (B, K, 3)
        heads = anny_skinning.apply_linear_blendshape(
            model.template_bone_heads, model.bone_heads_blendshapes, coeffs
        )  # (B, 104, 3)
        verts = verts @ self._to_canonical.T
        joints = heads[:, self._head_bone] @ self._to_canonical.T  # (B, 24, 3)
        offset = joints.new_tensor(PELVIS_CANONICAL) - joints[:, :1]
        return RestBody(verts + offset, joints + offset)

    def _subset_blendshapes(self, vertex_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Anny's template (K, 3) and blendshapes (C, K, 3) of the vertices ``vertex_index``,
        gathered once per index set (an optimisation asks for the same subset every step)."""
        key = vertex_index.cpu().numpy().tobytes()
        cached = self.__dict__.get("_subset_cache")
        if cached is None or cached[0] != key:
            model = self._anny[0]
            cached = (key, model.template_vertices[vertex_index],
                      model.blendshapes[:, vertex_index].contiguous())
            self.__dict__["_subset_cache"] = cached
        return cached[1], cached[2]

    def t_pose_rotations(self, rest: RestBody) -> torch.Tensor:
        """Local rotations (B, 24, 3, 3) that bring Anny's arms-down rest pose to a T-pose."""
        B = rest.joints.shape[0]
        J = rest.joints
        rot = torch.eye(3, dtype=J.dtype, device=J.device).repeat(B, NUM_JOINTS, 1, 1)
        for side, sign in (("left", 1.0), ("right", -1.0)):
            target = J.new_tensor([sign, 0.0, 0.0]).expand(B, 3)
            chain = [f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist", f"{side}_hand"]
            world = torch.eye(3, dtype=J.dtype, device=J.device).expand(B, 3, 3)
            for joint, child in itertools.pairwise(chain):
                bone = J[:, JOINT[child]] - J[:, JOINT[joint]]
                posed_bone = (world @ bone[..., None])[..., 0]
                new_world = rotation_between(posed_bone, target) @ world
                rot[:, JOINT[joint]] = world.transpose(1, 2) @ new_world  # local = parent^T world
                world = new_world
        return rot

    def rest(self, shape: torch.Tensor) -> RestBody:
        return self._t_pose(shape, None)

    def rest_subset(self, shape: torch.Tensor, vertex_index: torch.Tensor) -> RestBody:
        return self._t_pose(shape, vertex_index)

    def _t_pose(self, shape: torch.Tensor, vertex_index: torch.Tensor | None) -> RestBody:
        shape = self.check_shape(shape).to(self.weights.dtype)
        anny_rest = self._anny_rest(shape, vertex_index)
        weights = self.weights if vertex_index is None else self.weights[vertex_index]
        verts, joints, _ = linear_blend_skinning(
            anny_rest.vertices,
            anny_rest.joints,
            weights,
            self.t_pose_rotations(anny_rest),
            list(self.parents),
        )
        return RestBody(verts, joints)
