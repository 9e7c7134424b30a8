"""The prototype picture: every prototype of every available cluster on the average body."""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from smplicit.core.model import SMPLicit

__all__ = ["GARMENT_COLOURS", "SKIN", "render_prototypes"]

SKIN = (0.62, 0.42, 0.32)
GARMENT_COLOURS = {"upper": (0.05, 0.12, 0.7), "pants": (0.05, 0.35, 0.08),
                   "skirt": (0.75, 0.06, 0.06), "hair": (0.18, 0.07, 0.02),
                   "shoes": (0.9, 0.6, 0.02)}
"""Linear-RGB diffuse colours of the prototype picture."""


def render_prototypes(model: SMPLicit, path: Path, tile: int = 256, resolution: int = 128,
                      spp: int = 16, columns: int = 4, log=print) -> list[str]:
    """Render every prototype of every available cluster on the average T-posed body into
    one labelled grid PNG; returns the tile labels."""
    from PIL import Image, ImageDraw

    from smplicit.geometry.camera import Camera
    from smplicit.render import RenderMesh, RenderSettings, render_rgb

    shape = model.body.default_shape(1)
    tiles = []
    for cluster in model.available():
        for name in model.cluster(cluster).prototypes:
            t0 = time.perf_counter()
            rec = model.reconstruct([model.prototype(name)], shape, resolution=resolution)
            body = RenderMesh("body", rec.body.vertices[0].numpy(), rec.body.faces.numpy(),
                              SKIN)
            meshes = [RenderMesh(g.name, g.vertices, g.faces, GARMENT_COLOURS[cluster])
                      for g in rec.garments if len(g.faces)]
            focus = np.concatenate([m.vertices for m in meshes]) if meshes else body.vertices
            lo, hi = focus.min(0), focus.max(0)
            centre = 0.5 * (lo + hi)
            radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.25)
            fov = 30.0
            dist = 1.15 * radius / math.tan(math.radians(fov / 2))
            view = np.array([math.sin(math.radians(25)), 0.15, math.cos(math.radians(25))])
            cam = Camera.look_at(centre + dist * view / np.linalg.norm(view), centre,
                                 fov_y_deg=fov, width=tile, height=tile)
            image = render_rgb([body, *meshes], cam,
                               RenderSettings(spp=spp, background=(1.0, 1.0, 1.0)))
            label = f"{cluster}: {name}" + ("" if meshes else " (empty mesh)")
            tiles.append((label, image))
            log(f"  {label} ({time.perf_counter() - t0:.0f} s)")
    if not tiles:
        raise FileNotFoundError(f"no garment weights in {model.weights_dir}")
    bar = 22
    rows = math.ceil(len(tiles) / columns)
    cols = min(columns, len(tiles))
    grid = Image.new("RGB", (cols * tile, rows * (tile + bar)), (255, 255, 255))
    draw = ImageDraw.Draw(grid)
    for k, (label, image) in enumerate(tiles):
        x, y = (k % columns) * tile, (k // columns) * (tile + bar)
        grid.paste(Image.fromarray(image), (x, y + bar))
        draw.text((x + 6, y + 5), label, fill=(0, 0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".tmp-", suffix=".png", dir=path.parent)
    os.close(fd)
    grid.save(tmp, format="PNG")
    os.replace(tmp, path)
    return [label for label, _ in tiles]
