"""Rendering layered meshes with per-vertex colours (``sample_vertex_colors``).

A coloured layer becomes a ``RenderMesh`` with ``vertex_colors`` (linear RGB, interpolated
over each triangle by ``render_rgb``); a layer without colours keeps a flat colour (clay
mode, ``fallback_colors``). Sensor, lights and ground are ``render_rgb``'s, so a coloured
render lines up with the clay one and with the index pass.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from smplicit.geometry.camera import Camera
from smplicit.render.render import render_rgb, srgb_to_linear
from smplicit.render.scene import GroundPlane, LightRig, RenderMesh, RenderSettings

__all__ = ["CLAY_COLOR", "colored_scene_meshes", "render_colored"]

CLAY_COLOR = (178, 178, 178)
"""sRGB of a layer with neither vertex colours nor a fallback colour."""


def _srgb8_to_linear(colors: np.ndarray) -> np.ndarray:
    return srgb_to_linear(np.asarray(colors, np.float64) / 255.0)


def colored_scene_meshes(
    layered: Mapping[int, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    colors: Mapping[int, Mapping[str, np.ndarray]],
    fallback_colors: Mapping[str, tuple[int, int, int]] | None = None,
) -> list[RenderMesh]:
    """One ``RenderMesh`` per non-empty layer, people by id, with its vertex colours.

    colors: person id -> layer -> (V, 3) uint8 sRGB (``VertexColoring.colors``); a layer
    without them is flat, ``fallback_colors[layer]`` (sRGB 0..255) or ``CLAY_COLOR``.
    ValueError names a colour array whose shape is not its layer's (V, 3), or colours of a
    (person, layer) that ``layered`` lacks.
    """
    fallback_colors = fallback_colors or {}
    stray = [(p, la) for p, layers in colors.items() for la in layers
             if la not in layered.get(p, {})]
    if stray:
        raise ValueError(f"colors: given for (person, layer) {stray}, not in layered")
    out = []
    for person in sorted(layered):
        for layer, (vertices, faces) in layered[person].items():
            if len(vertices) < 3 or len(faces) == 0:
                continue
            flat = _srgb8_to_linear(fallback_colors.get(layer, CLAY_COLOR))
            given = colors.get(person, {}).get(layer)
            linear = None
            if given is not None:
                given = np.asarray(given)
                if given.shape != np.shape(vertices) or given.dtype != np.uint8:
                    raise ValueError(f"colors[{person}][{layer!r}]: expected uint8 "
                                     f"{np.shape(vertices)} (one sRGB per vertex), got "
                                     f"{given.dtype} {given.shape}")
                linear = _srgb8_to_linear(given)
            out.append(RenderMesh(f"p{person}/{layer}", vertices, faces, tuple(flat),
                                  vertex_colors=linear))
    return out


def render_colored(
    layered: Mapping[int, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    colors: Mapping[int, Mapping[str, np.ndarray]],
    camera: Camera,
    settings: RenderSettings | None = None,
    lights: LightRig | None = None,
    ground: GroundPlane | None = None,
    fallback_colors: Mapping[str, tuple[int, int, int]] | None = None,
) -> np.ndarray:
    """Path-traced image of the layers (world frame) with their vertex colours -> (H, W, 3)
    uint8 sRGB. ``settings``, ``lights`` and ``ground`` as ``render_rgb`` (lights default
    ``studio_light_rig``; fx == fy); ``colors`` and ``fallback_colors`` as
    ``colored_scene_meshes``."""
    meshes = colored_scene_meshes(layered, colors, fallback_colors)
    if not meshes:
        raise ValueError("render_colored: no layer with vertices and faces to render")
    return render_rgb(meshes, camera, settings, lights, ground)
