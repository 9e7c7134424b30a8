"""Seconds for ``train.fit_codes`` to fit z of one held-out garment (default 300 steps).

    python benchmarks/bench_fit_codes.py [--cluster upper] [--weights smplicit/weights/upper.pt]
        [--steps 300] [--garments 1] [--threads 2] [--repeats 1]

The garment is the evaluation's first held-out garment (``evaluation.held_out_garments``, seed
1000, 16384 UDF samples; each step uses 2048 of them, forward + backward through the
folded decoder). With no weights file the decoder is randomly initialised: the cost is the
same, only the fit is meaningless. Figures are the best of --repeats.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from smplicit.body import build_body_model
from smplicit.core.clusters import get_spec
from smplicit.core.model import WEIGHTS_DIR, ClusterWeights
from smplicit.evaluation.held_out import cluster_model, held_out_garments
from smplicit.training.cluster import ClusterModel, CodeFitConfig, CodeStart, fit_codes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cluster", default="upper")
    parser.add_argument("--weights", type=Path, default=None)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--garments", type=int, default=1, help="garments fitted in one batch")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    weights_path = args.weights or WEIGHTS_DIR / f"{args.cluster}.pt"
    if weights_path.exists():
        model, source = cluster_model(ClusterWeights(weights_path)), str(weights_path)
    else:
        model, source = ClusterModel(args.cluster).eval(), "random init (no weights file)"
    spec = get_spec(args.cluster)
    garments = held_out_garments(build_body_model(), spec, args.garments, seed=1000)
    stack = lambda name: torch.from_numpy(np.stack([getattr(g, name) for g in garments]))
    occlusion = stack("occlusion") if model.cut_encoder is not None else None
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; {args.cluster}: "
          f"{source}; {args.garments} garment(s) x {garments[0].points.shape[0]} samples, "
          f"{min(2048, garments[0].points.shape[0])} per step")
    best = float("inf")
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        fit_codes(model, stack("cluster_verts"), stack("points"), stack("udf"),
                  start=CodeStart(occlusion=occlusion), cfg=CodeFitConfig(steps=args.steps))
        best = min(best, time.perf_counter() - t0)
    print(f"fit_codes {args.steps} steps: {best:.2f} s ({best / args.garments:.2f} s per garment, "
          f"{1000 * best / args.steps:.1f} ms per step)")


if __name__ == "__main__":
    main()
