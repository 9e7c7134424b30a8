"""Points/s of the literal and folded SMPLicit decoder on CPU, at K = 500 and K = 100.

    python benchmarks/bench_udf.py [--threads 2] [--points 524288] [--sweep-chunks]

Random weights, codes and cluster vertices (the builders of tests/test_network.py). Each
figure is the best of --repeats timed passes after one warm-up pass, no autograd.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]  # the tests' builders and their conftest

from test_network import make_case

from smplicit.core.network import DecoderConfig
from smplicit.core.udf_eval import DEFAULT_CHUNK, FoldedDecoder, udf_literal


def points_per_second(fn, n_points: int, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n_points / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--points", type=int, default=1 << 19)
    parser.add_argument("--literal-points", type=int, default=1 << 15)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sweep-chunks", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")

    for preset in ("upper", "shoes"):
        bench_preset(DecoderConfig.preset(preset), args)


def bench_preset(cfg: DecoderConfig, args: argparse.Namespace) -> None:
    case = make_case(cfg, batch=1, n_points=args.points, seed=0)
    codes = (case.cluster_verts, case.z_cut, case.z_style)
    with torch.no_grad():
        folded = FoldedDecoder.from_network(case.net, *codes)
        folded_bf16 = FoldedDecoder.from_network(case.net, *codes, compute_dtype=torch.bfloat16)
        lit_pts = case.points[:, : args.literal_points]
        literal = points_per_second(
            lambda: udf_literal(case.net, lit_pts, *codes), lit_pts.shape[1], args.repeats
        )
    fp32 = points_per_second(lambda: folded.udf(case.points), args.points, args.repeats)
    bf16 = points_per_second(lambda: folded_bf16.udf(case.points), args.points, args.repeats)
    k = cfg.num_clusters
    print(f"K={k:4d} literal          {literal:12,.0f} points/s")
    print(f"K={k:4d} folded float32   {fp32:12,.0f} points/s  (chunk {DEFAULT_CHUNK})")
    print(f"K={k:4d} folded bfloat16  {bf16:12,.0f} points/s  (chunk {DEFAULT_CHUNK})")
    if args.sweep_chunks:
        for chunk in (2048, 4096, 8192, 16384, 32768):
            rate = points_per_second(
                lambda c=chunk: folded.udf(case.points, chunk_size=c), args.points, args.repeats
            )
            print(f"K={k:4d} folded float32 chunk {chunk:6d} {rate:12,.0f} points/s")


if __name__ == "__main__":
    main()
