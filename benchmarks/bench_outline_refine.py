"""Seconds for ``outline_refine.refine_outlines`` on garment-sized meshes at the demo's size.

    python benchmarks/bench_outline_refine.py [--repeats 3] [--vertices 40000] [--garments 3]
        [--scale 1]

The scene: ``--garments`` square grid meshes of ``--vertices`` vertices each (the demo's
posed garments have 25k-75k, its shoes up to 160k), side by side 3 m from a 512 x 384 camera
(the demo's) or one ``--scale`` times as many pixels across with the same view, each 2
pixels off its target pixels, and a backdrop behind them; the default ``OutlineConfig``
(2 rounds). Prints the best of --repeats and the IoU before and after.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from timing import best_time  # benchmarks/timing.py (the script's folder is on sys.path)

from smplicit.fitting.outline_refine import OutlineConfig, OutlineTarget, refine_outlines
from smplicit.geometry.camera import Camera
from smplicit.render import RenderMesh, render_index


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--vertices", type=int, default=40000)
    parser.add_argument("--garments", type=int, default=3)
    parser.add_argument("--scale", type=int, default=1)
    args = parser.parse_args()
    from test_outline_refine import iou, plate

    camera = Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), fov_y_deg=41.0,
                            width=512 * args.scale, height=384 * args.scale)
    n = math.isqrt(args.vertices)
    px = 3.0 / camera.fx
    xs = (np.arange(args.garments) - (args.garments - 1) / 2) * 0.45
    garments = [plate(0.18, n=n, x0=x) for x in xs]
    truths = [render_index([RenderMesh("t", *plate(0.18, n=n, x0=x + 2 * px))],
                           camera).mesh_index == 0 for x in xs]
    others = np.zeros_like(truths[0])
    for t in truths:
        others |= t
    targets = [OutlineTarget(t, ~others) for t in truths] + [None]
    meshes = garments + [plate(1.0, z=-0.5, n=60)]

    def scores(vertices):
        index = render_index([RenderMesh(str(k), v, g[1]) for k, (v, g)
                              in enumerate(zip(vertices, garments))], camera).mesh_index
        return np.mean([iou(index == k, t) for k, t in enumerate(truths)])

    (moved, _), seconds = best_time(lambda: refine_outlines(meshes, targets, camera,
                                                            OutlineConfig()), args.repeats)
    print(f"refine_outlines, {args.garments} garments of {n * n} vertices, "
          f"{camera.width} x {camera.height} pixels, 2 rounds: "
          f"{seconds:.2f} s; IoU {scores([g[0] for g in garments]):.3f} -> "
          f"{scores(moved[:-1]):.3f}")


if __name__ == "__main__":
    main()
