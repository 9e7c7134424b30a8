"""The pipeline's stage graph, in order: inputs -> metric bodies -> per-person masks ->
bodies refined on their silhouettes -> fitting -> layered meshes -> re-rendering check. (The report is a run-level step: ``stages.report``.)"""

from __future__ import annotations

import dataclasses
from typing import Any

from pipeline import ConfigError, Graph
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


def check_configs(configs: dict[str, Any]) -> None:
    """Rules that span stages, checked before a run.

    Raises:
        ConfigError: ``fit_garments.fit.mesh_resolution`` differs from
            ``mesh_layers.resolution``: fitting sets the level its objective hinges at from
            the grid the meshes will be made on, so the two must name the same grid. Or
            ``body_registration.ownership`` differs from ``person_masks.ownership``: the
            registration leaves out first whom the masks would leave out, by the same rules.
    """
    screen, masks = configs.get("body_registration"), configs.get("person_masks")
    if screen is not None and masks is not None and screen.ownership != masks.ownership:
        differ = [f.name for f in dataclasses.fields(masks.ownership)
                  if getattr(masks.ownership, f.name) != getattr(screen.ownership, f.name)]
        raise ConfigError(
            f"body_registration.ownership and person_masks.ownership differ in {differ}: set "
            f"both alike, e.g. ownership.{differ[0]}=VALUE on the command line")
    fit, mesh = configs.get("fit_garments"), configs.get("mesh_layers")
    if fit is not None and mesh is not None and fit.fit.mesh_resolution != mesh.resolution:
        raise ConfigError(
            f"fit_garments.fit.mesh_resolution ({fit.fit.mesh_resolution}) must equal "
            f"mesh_layers.resolution ({mesh.resolution}): set both, e.g. "
            f"fit_garments.fit.mesh_resolution={mesh.resolution}")
