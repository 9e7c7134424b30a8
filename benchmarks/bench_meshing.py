"""Seconds to mesh one garment at an effective 128^3 grid on CPU.

    python benchmarks/bench_meshing.py [--threads 2] [--resolution 128] [--coarse 32]

The surface is a T-shirt-sized analytic open surface (about 0.9 m^2) in the official
upper-body box, the builder of tests/test_meshing.py (a random-weight decoder has no
garment-like surface), in decoder units (10 per metre), meshed at an 8 mm shell. Two
versions of its field:

* exact UDF, meshed with the exact Lipschitz band (the default of ``mesh_udf``);
* clamped at UDF_CUTOFF (10 mm), like the decoder's training targets, meshed with
  ``truncation=UDF_CUTOFF, dilate=2`` (the heuristic for truncated fields).

"decoder" rows make every evaluation also run the folded K = 500 decoder on the same
points and add 0 times its output: the surface and the evaluated points are the analytic
field's, the cost is the decoder's. Each row's mesh is compared with dense marching cubes
of the same field. Times are the best of --repeats.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]  # the tests' builders and their conftest

from test_meshing import UPPER_BOX, CountingField, chamfer, tshirt_udf
from test_network import make_case
from timing import best_time  # benchmarks/timing.py: the script's own folder is on sys.path

from smplicit.core.meshing import UDFMeshing, mesh_udf, mesh_udf_dense
from smplicit.core.network import UDF_CUTOFF, UDF_UNITS_PER_METRE, DecoderConfig
from smplicit.core.udf_eval import FoldedDecoder

ISO = 0.008 * UDF_UNITS_PER_METRE  # an 8 mm shell: above half the grid spacing on every axis


def exact_field(p):
    return UDF_UNITS_PER_METRE * tshirt_udf(p)


def clamped_field(p):
    return torch.clamp(UDF_UNITS_PER_METRE * tshirt_udf(p), max=UDF_CUTOFF)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--coarse", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    res = args.resolution
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, resolution {res}, "
        f"coarse {args.coarse}, grid {(res + 1) ** 3:,} samples"
    )

    case = make_case(DecoderConfig.preset("upper"), batch=1, n_points=1, seed=0)
    with torch.no_grad():
        decoders = {
            name: FoldedDecoder.from_network(
                case.net, case.cluster_verts, case.z_cut, case.z_style, compute_dtype=dtype
            ).udf_fn()
            for name, dtype in (("float32", torch.float32), ("bfloat16", torch.bfloat16))
        }

    modes = {  # field name: (field, mesh_udf options)
        "exact UDF": (exact_field, {}),
        "clamped 10 mm": (clamped_field, {"truncation": UDF_CUTOFF, "dilate": 2}),
    }
    for field_name, (field, options) in modes.items():
        dense = mesh_udf_dense(field, *UPPER_BOX, UDFMeshing(resolution=res, iso=ISO))
        for cost in ("analytic only", "decoder float32", "decoder bfloat16"):
            if cost == "analytic only":
                fn = field
            else:
                decoder = decoders[cost.split()[1]]
                fn = lambda p, f=field, d=decoder: f(p) + 0.0 * d(p)
            counting = CountingField(fn)
            mesh, seconds = best_time(
                lambda f=counting, o=options: mesh_udf(
                    f,
                    *UPPER_BOX,
                    UDFMeshing(
                        resolution=res,
                        iso=ISO,
                        coarse=args.coarse,
                        lipschitz=UDF_UNITS_PER_METRE,
                        **o,
                    ),
                ),
                args.repeats,
            )
            same = len(mesh.vertices) == len(dense.vertices) and (
                chamfer(mesh.vertices, dense.vertices) < 1e-6
            )
            print(
                f"{field_name:14s} {cost:17s} {seconds:6.3f} s  {mesh.num_evaluated:9,d} points "
                f"({100 * mesh.num_evaluated / dense.num_evaluated:4.1f}% of grid)  "
                f"{len(mesh.faces):,} faces  same as dense: {same}"
            )


if __name__ == "__main__":
    main()
