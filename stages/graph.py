"""The pipeline's stage graph, in order: inputs -> metric bodies -> per-person masks ->
bodies refined on their silhouettes -> fitting -> layered meshes -> re-rendering check. (The report is a run-level step: ``stages.report``.)"""

from __future__ import annotations

from pipeline import Graph
from stages import (
    body_input,
    body_refinement,
    body_registration,
    cloth_segmentation,
    fit_garments,
    mesh_layers,
    person_masks,
    render_check,
)
from stages.discover import ITEM_INPUTS, OPTIONAL_ITEM_INPUTS

STAGE_MODULES = (body_input, body_registration, cloth_segmentation, person_masks,
                 body_refinement, fit_garments, mesh_layers, render_check)


def build_graph() -> Graph:
    """The validated graph of every stage."""
    return Graph([m.STAGE for m in STAGE_MODULES], item_inputs=ITEM_INPUTS,
                 optional_item_inputs=OPTIONAL_ITEM_INPUTS)
