"""Time synthetic scene generation: N images of 512x384 (goal: 10 images <= 5 min).

Usage: python benchmarks/bench_scenes.py [--num 10] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from smplicit.body import build_body_model
from smplicit.synth.scenes import SceneConfig, generate_scene, write_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num", type=int, default=10)
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "bench_scenes")
    args = ap.parse_args()
    body = build_body_model()
    cfg = SceneConfig()
    t0 = time.perf_counter()
    people = 0
    for i in range(args.num):
        scene = generate_scene(f"bench_{i:04d}", 1000 + i, cfg, body)
        write_scene(scene, args.out)
        people += len(scene.people)
    dt = time.perf_counter() - t0
    print(f"{args.num} images ({cfg.width}x{cfg.height}, {people} people, spp {cfg.spp}): "
          f"{dt:.1f} s, {dt / args.num:.1f} s/image  [bar: 10 images <= 300 s]")


if __name__ == "__main__":
    main()
