"""Seconds to mesh each shipped prototype as the pipeline does (``SMPLicit.mesh_canonical``).

    python benchmarks/bench_mesh_garments.py [--threads 2] [--resolution 128] [--repeats 3]

bench_meshing.py times the narrow-band marching cubes on an analytic surface; this times the
whole delivered mesh of a learned garment on the average Anny body: the folded decoder,
the narrow band at an effective ``resolution``^3 grid, the projection of the shell onto the
learned surface and the component filters. Rows: every prototype of every cluster with
shipped weights, best of --repeats, then the same without the projection.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from timing import best_time  # benchmarks/timing.py (the script's folder is on sys.path)

from smplicit.model import SMPLicit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model = SMPLicit()
    shape = model.body.default_shape(1)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"resolution {args.resolution}, clusters {', '.join(model.available())}")
    times = []
    for name in model.prototype_names():
        code = model.prototype(name)
        model.mesh_canonical(code, shape, args.resolution)  # warm-up: body, folding caches
        mesh, dt = best_time(lambda code=code: model.mesh_canonical(code, shape, args.resolution),
                             args.repeats)
        _, dt_shell = best_time(
            lambda code=code: model.mesh_canonical(code, shape, args.resolution, project=False),
            args.repeats)
        times.append(dt)
        print(f"{code.cluster:6s} {name:14s} {dt:6.2f} s  ({dt_shell:5.2f} s unprojected)  "
              f"{len(mesh.faces):7,} faces")
    print(f"max {max(times):.2f} s, mean {sum(times) / len(times):.2f} s per garment")


if __name__ == "__main__":
    main()
