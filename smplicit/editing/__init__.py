"""Edit a reconstruction without refitting: remove, add or swap garments, move a garment along
a named latent direction, change a person's body shape, re-pose a person.

A reconstruction is what the meshing stage wrote for one image (``mesh_layers/parameters.json``
with every person's body and garment codes, ``mesh_layers/layered_meshes.npz`` with their posed
layers, ``smplicit.formats.layered``). Edits work on an ``EditScene`` loaded from it and change only
what they name:

- ``remove_garment``: the layer goes; every other vertex stays as it was.
- ``put_garment`` (add, or swap for a prototype or another person's garment): the new
  garment is meshed from its code on this person's body (``smplicit.core.dressing``), then
  fitted among the layers already there in the posed frame: pushed out of the body and of its inner
  layers, over the bottoms if it is a top, pulled in under the layers that lie over it. The
  other layers are not touched.
- ``move_garment``: a new code along a named direction (``latent_direction``), then as a swap.
- ``reshape_person``: each garment vertex moves with the body surface under it, then the
  layers are laid inner to outer and out of the new body (shape, vertices and colours
  kept); or, with ``remesh``, the garments are meshed again from their codes on the new body
  (SMPLicit's garments are conditioned on the body shape) and layered as the pipeline does.
- ``repose_person``: no meshing; every layer is skinned from its bind pose as the GLB skins
  it, keeping its shape, vertices and colours, then laid among the others, inner to outer,
  and out of the new body.

Named directions come from the cut encoder (``smplicit.core.cut_encoder``), the paper's map from
the body occlusion image U to z_cut: ``E(U(f = max)) - E(U(f = min))`` for the garment
parameter f a direction names (``NAMED_DIRECTIONS``), on the prototype nearest the code. An
amount of 1 moves z_cut by the code change of f's whole range.
"""

from smplicit.core.dressing import code_record
from smplicit.editing.body import SURFACE_NEIGHBOURS, person_skin, repose_person, reshape_person
from smplicit.editing.garments import (
    NAMED_DIRECTIONS,
    latent_direction,
    move_garment,
    put_garment,
    remove_garment,
)
from smplicit.editing.layering import penetration
from smplicit.editing.reconstruction import (
    NewPerson,
    load_reconstruction,
    new_scene,
    save_reconstruction,
    scene_parameters,
)
from smplicit.editing.scene import (
    PARAMETERS_FORMAT,
    EditPerson,
    EditScene,
    in_layer_order,
    scene_model,
)

# code_record is smplicit.core.dressing's, kept here for the editors that build garment records
__all__ = [
    "NAMED_DIRECTIONS", "PARAMETERS_FORMAT", "SURFACE_NEIGHBOURS", "EditPerson", "EditScene",
    "NewPerson", "code_record", "in_layer_order", "latent_direction", "load_reconstruction",
    "move_garment", "new_scene", "penetration", "person_skin", "put_garment", "remove_garment",
    "repose_person", "reshape_person", "save_reconstruction", "scene_model", "scene_parameters",
]
