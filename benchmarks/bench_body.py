"""Body-layer timings on this CPU: model build, posing one body, skinning 100k points.

Usage: python benchmarks/bench_body.py [--model anny] [--points 100000] [--repeats 5]
Goal: posing one body and skinning 100k points each <= 0.5 s after warm-up.
"""

from __future__ import annotations

import argparse
import time

import torch

from smplicit.body import BodyConfig, build_body_model


def best_of(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="anny")
    ap.add_argument("--smpl-path", default="")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    t0 = time.perf_counter()
    body = build_body_model(BodyConfig(model=args.model, smpl_path=args.smpl_path))
    print(f"build {args.model}: {time.perf_counter() - t0:.2f} s (torch threads {torch.get_num_threads()})")

    torch.manual_seed(0)
    shape = body.default_shape(1)
    pose = 0.2 * torch.randn(1, 24, 3)
    transl = torch.tensor([[0.0, 0.0, 3.0]])
    with torch.no_grad():
        t_pose = best_of(lambda: body(shape, pose, transl), args.repeats)
        canon = body.canonical(shape, "t")
        posed = body(shape, pose, transl)
        lo, hi = canon.vertices[0].min(0).values, canon.vertices[0].max(0).values
        pts = (lo + (hi - lo) * torch.rand(args.points, 3))[None]
        t_skin = best_of(lambda: body.skin_points(pts, canon, posed), args.repeats)
    shape_g = shape.clone().requires_grad_(True)
    pose_g = pose.clone().requires_grad_(True)

    def pose_backward():
        out = body(shape_g, pose_g, transl)
        out.vertices.sum().backward()

    t_grad = best_of(pose_backward, args.repeats)
    print(f"pose one body ({body.num_vertices} vertices): {t_pose * 1e3:.1f} ms  [bar 500 ms]")
    print(f"pose one body, forward+backward: {t_grad * 1e3:.1f} ms")
    print(f"skin {args.points} points: {t_skin * 1e3:.1f} ms  [bar 500 ms]")


if __name__ == "__main__":
    main()
