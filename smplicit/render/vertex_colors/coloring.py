"""``sample_vertex_colors``: every layer of every person coloured from the photo (the
package docstring gives the steps)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from smplicit.geometry.camera import Camera
from smplicit.render.vertex_colors.config import (
    BODY_LAYER,
    LayerColorRecord,
    VertexColorConfig,
    VertexColoring,
)
from smplicit.render.vertex_colors.inputs import (
    SceneLayer,
    check_image,
    check_layered,
    check_plane,
    layer_label_ids,
)
from smplicit.render.vertex_colors.sampling import class_median, fill_hidden, sample_image
from smplicit.render.vertex_colors.visibility import (
    PersonPixels,
    layer_visibility,
    restrict_to_labels,
)


def sample_vertex_colors(
    layered: Mapping[int, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    image: np.ndarray,
    camera: Camera,
    cfg: VertexColorConfig | None = None,
    label_map: np.ndarray | None = None,
    layer_labels: Mapping[str, Sequence[int]] | None = None,
    person_regions: Mapping[int, np.ndarray] | None = None,
) -> VertexColoring:
    """Colour every layer of every person from the photo (see the module docstring).

    layered: person id -> layer (``COLOR_LAYERS``) -> (vertices (V, 3) float world metres,
        faces (F, 3) int); all people of the image (each hides the others).
    image: (H, W, 3) uint8 sRGB, the camera's size or a uniform scale of it.
    camera: the camera the layers are posed for.
    label_map: optional (H, W) int parse labels, the camera's or the image's size; a visible
        vertex on a pixel not of its layer's labels counts as hidden.
    layer_labels: layer -> label indices of ``label_map`` (``layer_label_ids(scheme)``;
        default the ``cihp`` scheme's); must cover every layer given.
    person_regions: optional person id -> (H, W) bool pixels of that person (person_masks
        ``owned``), camera or image size: where a layer with nothing visible looks for its
        class's pixels. Default: the pixels where the re-rendered person is nearest.

    Raises ValueError naming the argument for a wrong image or label-map shape, mismatched
    layer arrays, an unknown layer or a layer missing from ``layer_labels``; TypeError for
    a camera that is not a Camera or ``layered`` that is not nested mappings.
    """
    cfg = cfg or VertexColorConfig()
    image, image_scale = check_image(image, camera)
    layers = check_layered(layered)
    labels = _check_labels(label_map, layer_labels, layers, camera, image.shape)
    regions_in = {int(person): check_plane(region, f"person_regions[{person}]", camera,
                                           image.shape, "bool")[0]
                  for person, region in (person_regions or {}).items()}

    # 1. visibility: projection, facing, the depth test against every layer, the labels
    meshes, index = layer_visibility(layers, camera, cfg)
    class_regions = {} if labels is None else restrict_to_labels(layers, *labels, cfg)

    # 2.-3. sampling, then the fill
    colors: dict[int, dict[str, np.ndarray]] = {}
    records: dict[int, dict[str, LayerColorRecord]] = {}
    person_of_mesh = np.array([la.person for la in layers if la.mesh_index >= 0] + [-1])
    person_pixels = PersonPixels(meshes, camera, index, person_of_mesh)
    for layer in layers:
        fill, out = _sampled_colors(layer, image, image_scale, cfg)
        if fill is None:  # too few visible: the class's labelled pixels, else the default
            median = None
            if labels is not None and layer.name != BODY_LAYER:
                region = regions_in.get(layer.person)
                if region is None:
                    region = person_pixels(layer.person)
                median = class_median(image, camera, class_regions[layer.name], region)
            fill, out = _unseen_colors(layer, median, cfg)
        final = np.clip(np.round(out), 0, 255).astype(np.uint8)
        median_color = None
        if fill != "uncoloured":
            colors.setdefault(layer.person, {})[layer.name] = final
            median_color = tuple(int(c) for c in np.median(final, axis=0)) if len(final) else None
        visible = int(layer.visible.sum()) if fill in ("none", "nearest") else 0
        records.setdefault(layer.person, {})[layer.name] = LayerColorRecord(
            len(final), visible, fill, median_color)
    return VertexColoring(colors, records, cfg.visibility)


def _check_labels(label_map: np.ndarray | None, layer_labels: Mapping[str, Sequence[int]] | None,
                  layers: list[SceneLayer], camera: Camera, image_shape: tuple[int, ...]):
    """(label map, its scale from camera pixels, layer -> label indices) checked, or None
    without a label map."""
    if label_map is None:
        return None
    label_map, label_scale = check_plane(label_map, "label_map", camera, image_shape, "int")
    layer_labels = layer_label_ids() if layer_labels is None else layer_labels
    missing = sorted({la.name for la in layers} - set(layer_labels))
    if missing:
        raise ValueError(f"layer_labels: no label indices for layer(s) {missing}; given "
                         f"for {sorted(layer_labels)}")
    return label_map, label_scale, layer_labels


def _sampled_colors(layer: SceneLayer, image: np.ndarray, image_scale: tuple[float, float],
                    cfg: VertexColorConfig) -> tuple[str | None, np.ndarray]:
    """(fill, (V, 3) float64 sRGB) of a layer without faces (the default colour) or with
    enough visible vertices (sampled, the rest filled); (None, zeros) for any other."""
    out = np.zeros((len(layer.vertices), 3), np.float64)
    if layer.mesh_index < 0:
        out[:] = np.asarray(cfg.default_color, np.float64)
        return "empty", out
    visible = layer.visible
    if visible.sum() < max(cfg.min_visible_vertices, 1):
        return None, out
    out[visible] = sample_image(image, layer.uv[visible], image_scale, cfg.footprint_px)
    fill = "none" if visible.all() else "nearest"
    return fill, fill_hidden(layer.vertices.astype(np.float64), layer.faces, out, visible,
                             cfg.smooth_iterations)


def _unseen_colors(layer: SceneLayer, median: np.ndarray | None,
                   cfg: VertexColorConfig) -> tuple[str, np.ndarray]:
    """(fill, (V, 3) float64 sRGB) of a layer with too few visible vertices: its class's
    ``median`` colour where there is one, else nothing for the body, the default colour for
    a garment."""
    out = np.zeros((len(layer.vertices), 3), np.float64)
    if median is not None:
        out[:] = median
        return "class_median", out
    if layer.name == BODY_LAYER:
        return "uncoloured", out
    out[:] = np.asarray(cfg.default_color, np.float64)
    return "default", out
