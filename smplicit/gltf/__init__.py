"""Binary glTF (GLB) of a layered person: one mesh per layer, optionally skinned and coloured.

The one GLB writer of the project (``stages.mesh_export.person_glb``, ``smplicit.editing.outfit``
and the editors call it). ``glb_bytes`` is a pure function: the same arguments give the same
bytes.

Without a skin a layer's node holds its posed (world-frame) vertices, as the pipeline always
wrote them. With a ``SkinData`` every layer is skinned to the body's 24 joints so that the
outfit poses in Blender or three.js, with the project's own skinning rule carried exactly:

* the joint nodes (``SMPL_JOINT_NAMES``, parented by ``SMPL_PARENTS``) carry the global
  transforms G_j of the fitted (target) pose, as translation + rotation per node;
* a layer's POSITION is its canonical-pose (bind) vertices: a garment's in its cluster's
  canonical pose (``"t"`` upper, coat, hair, shoes; ``"a"`` pants, skirt), the body's in the
  zero pose ``"t"``;
* there is one glTF skin per canonical pose c, its inverse bind matrices inv(G_j^c), so a
  viewer's joint matrix G_j inv(G_j^c) is exactly the project's dst_j inv(src_j)
  (``smplicit.body.skinning.relative_transforms``): joint global = T-pose-to-pose transform
  ``BodyOutput.transforms`` times the rest joint's translation, which cancels;
* JOINTS_0 / WEIGHTS_0 hold each vertex's top 4 weights, renormalised (a garment vertex takes
  its closest canonical-body vertex's weights, ``point_weights``). Anny vertices have up to 6
  joints: in a walking pose the 4 largest put garments up to ~2 mm and the body up to ~4.5 mm
  off the project's meshes. ``influences=8`` adds JOINTS_1 / WEIGHTS_1, exact (float32)
  where a viewer reads the second set; three.js reads only the first and renormalises it,
  which is the 4-joint result again.

A skin-aware viewer shows the fitted pose (three.js agrees with glTF's formula to 1e-4 mm).
A reader that ignores skins (trimesh, for one) shows the bind pose: each layer in its
canonical pose at the origin (body and tops in the T-pose, pants and skirt in the A-pose), no
translation. The posed meshes stay in the ``layered_meshes`` npz and the OBJ files. Meshes
moved after posing are carried exactly too (``skin_for_layers(posed=...)``).
"""

from smplicit.formats.layered import LAYER_COLORS
from smplicit.gltf.materials import DEFAULT_COLOR, rgba, srgb_to_linear
from smplicit.gltf.skin import (
    SkinData,
    SkinnedLayer,
    joint_globals,
    skin_for_layers,
    skinned_vertices,
    top_weights,
)
from smplicit.gltf.writer import glb_bytes

__all__ = [
    "DEFAULT_COLOR",
    "LAYER_COLORS",
    "SkinData",
    "SkinnedLayer",
    "glb_bytes",
    "joint_globals",
    "rgba",
    "skin_for_layers",
    "skinned_vertices",
    "srgb_to_linear",
    "top_weights",
]

