"""Render timings: 512x384 RGB at 16 spp and the index pass, ~4 meshes / ~35k triangles.

    python benchmarks/bench_render.py [--repeats 3] [--scalar]

The first RGB call of a process includes Dr.Jit kernel compilation (cached on disk after
that), so cold and warm times are printed apart. `--scalar` also times the scalar_rgb variant.
"""

from __future__ import annotations

import argparse
import statistics
import time

from smplicit.render.render import render_index, render_rgb
from smplicit.render.scene import GroundPlane, RenderSettings
from smplicit.render.shapes import demo_scene
from smplicit.render.variant import select_variant


def _timed(fn, repeats: int) -> tuple[float, float]:
    """(first call, median of the next `repeats`) seconds."""
    t0 = time.perf_counter()
    fn()
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        warm.append(time.perf_counter() - t0)
    return cold, statistics.median(warm)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--scalar", action="store_true", help="also time scalar_rgb")
    args = parser.parse_args()

    t0 = time.perf_counter()
    variant = select_variant()
    print(f"variant: {variant} (selected in {time.perf_counter() - t0:.2f} s)")
    meshes, camera = demo_scene(512, 384)
    tris = sum(len(m.faces) for m in meshes)
    print(f"scene: {len(meshes)} meshes, {tris} triangles, {camera.width}x{camera.height}")

    variants = [variant] + (["scalar_rgb"] if args.scalar and variant != "scalar_rgb" else [])
    for v in variants:
        cold, warm = _timed(lambda v=v: render_rgb(
            meshes, camera, RenderSettings(spp=args.spp, variant=v), ground=GroundPlane()),
            args.repeats)
        print(f"render_rgb   [{v}] spp {args.spp}: first {cold:.3f} s, then {warm:.3f} s")
    for backend, v in [("open3d", None), ("mitsuba", variant)] + (
            [("mitsuba", "scalar_rgb")] if args.scalar else []):
        cold, warm = _timed(lambda b=backend, v=v: render_index(meshes, camera, b, v),
                            args.repeats)
        name = backend if v is None else f"{backend}:{v}"
        print(f"render_index [{name}]: first {cold:.3f} s, then {warm:.3f} s")


if __name__ == "__main__":
    main()
