"""Seconds to mesh each shipped prototype as the pipeline does (``SMPLicit.mesh_canonical``).

    python benchmarks/bench_mesh_garments.py [--threads 2] [--resolution 128] [--repeats 3]
        [--precision auto|float32|bfloat16] [--compare-projection] [--compare-band N]
        [--compare-shell] [--compare-grid CLUSTER]

bench_meshing.py times the narrow-band marching cubes on an analytic surface; this times the
whole delivered mesh of a learned garment on the average Anny body: the folded decoder,
the narrow band at an effective ``resolution``^3 grid, the projection of the shell onto the
learned surface and the component filters. Rows: every prototype of every cluster with
shipped weights, best of --repeats, then the same without the projection. --precision is the
band's and the projection's (``mesh_layers.band_dtype``, ``projection_grad_dtype``; ``auto``:
this machine's probe, printed first).
--compare-projection adds, per prototype, the projection alone with a float32 and a bfloat16
backward and how far the bfloat16 one moves vertices.
--compare-band N meshes every prototype and N random codes per cluster with the pipeline's
narrow band (``BAND_COARSE``, each cluster's ``ClusterSpec.band_dilate``, the last level
tracked), with the untracked band from 32^3 at dilate=2 on every level, and densely (every
sample of the grid), and counts the faces each band mesh lacks or adds.
--compare-shell: the shell's projection (``project_shell``) against two field steps.
--compare-grid CLUSTER: that cluster's meshes on its own grid and on the common one, each
against twice the common one (shoes: 64^3 and 128^3 against 256^3).
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from timing import best_time  # benchmarks/timing.py (the script's folder is on sys.path)

from smplicit.core.model import BAND_COARSE, CanonicalMeshing, SMPLicit, project_to_surface
from smplicit.core.network import UDF_UNITS_PER_METRE
from smplicit.core.precision import probe_precision, resolve_dtype


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default="auto")
    parser.add_argument("--compare-projection", action="store_true")
    parser.add_argument("--compare-band", type=int, default=None, metavar="N")
    parser.add_argument("--compare-shell", action="store_true")
    parser.add_argument("--compare-grid", default=None, metavar="CLUSTER")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model = SMPLicit()
    shape = model.body.default_shape(1)
    print(f"{probe_precision().describe()}\ntorch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, resolution {args.resolution}, precision "
          f"{args.precision}, clusters {', '.join(model.available())}")
    if args.compare_band is not None:
        compare_band(model, shape, args.resolution, args.compare_band, args.precision)
        return
    if args.compare_shell:
        compare_shell(model, shape, args.resolution)
        return
    if args.compare_grid:
        compare_grid(model, shape, args.resolution, args.compare_grid)
        return
    times = []
    dtypes = {"band_dtype": args.precision, "projection_grad_dtype": args.precision}
    for name in model.prototype_names():
        code = model.prototype(name)
        run = lambda code=code, **kw: model.mesh_canonical(code, shape, args.resolution,
                                                           CanonicalMeshing(**dtypes, **kw))
        run()  # warm-up: body, folding caches
        mesh, dt = best_time(run, args.repeats)
        _, dt_shell = best_time(lambda run=run: run(project=False), args.repeats)
        times.append(dt)
        print(f"{code.cluster:6s} {name:14s} {dt:6.2f} s  ({dt_shell:5.2f} s unprojected)  "
              f"{len(mesh.faces):7,} faces")
        if args.compare_projection:
            compare_projection(model, code, shape, args.resolution, args.repeats)
    print(f"max {max(times):.2f} s, mean {sum(times) / len(times):.2f} s per garment")


def compare_projection(model: SMPLicit, code, shape: torch.Tensor, resolution: int,
                       repeats: int) -> None:
    """The projection of one prototype's shell: float32 vs bfloat16 backward."""
    shell = model.mesh_canonical(code, shape, resolution,
                                 CanonicalMeshing(project=False, drop_sheets=False))
    with torch.no_grad():
        folded = model.folded([code], shape)
    max_step = 2 * model.mesh_iso_mm(code.cluster, shape, resolution) / 1000
    moved, dt = {}, {}
    for dtype in (torch.float32, torch.bfloat16):
        moved[dtype], dt[dtype] = best_time(
            lambda dtype=dtype: project_to_surface(folded, shell.vertices, max_step=max_step,
                                                   grad_dtype=dtype), repeats)
    gap_mm = np.linalg.norm(moved[torch.bfloat16] - moved[torch.float32], axis=1) * 1000
    print(f"       projection of {len(shell.vertices):,} vertices: float32 "
          f"{dt[torch.float32]:.2f} s, bfloat16 {dt[torch.bfloat16]:.2f} s; bfloat16 vertices "
          f"{gap_mm.mean():.4f} mm mean, {gap_mm.max():.3f} mm max from float32")


def compare_shell(model: SMPLicit, shape: torch.Tensor, resolution: int) -> None:
    """``project_shell`` (a step along the shell's normals, then one field step) against two
    field steps: the field's mean value at the projected vertices (lower is nearer the
    learned surface), and the seconds each takes."""
    from smplicit.core.model import project_shell

    for name in model.prototype_names():
        code = model.prototype(name)
        shell = model.mesh_canonical(code, shape, resolution, CanonicalMeshing(project=False))
        iso_mm = model.mesh_iso_mm(code.cluster, shape, resolution)
        with torch.no_grad():
            folded = model.folded([code], shape)
        normal, t_normal = best_time(partial(project_shell, folded, shell.vertices,
                                             shell.faces, iso_mm), 1)
        two, t_two = best_time(partial(project_to_surface, folded, shell.vertices,
                                       max_step=2 * iso_mm / 1000), 1)
        field_mm = [float(folded.udf(torch.from_numpy(v)[None]).abs().mean())
                    / UDF_UNITS_PER_METRE * 1000 for v in (normal, two)]
        print(f"{code.cluster:6s} {name:14s} {len(shell.vertices):7,} vertices: field at the "
              f"vertices {field_mm[0]:.3f} mm ({t_normal:.2f} s) normal step + 1 field step, "
              f"{field_mm[1]:.3f} mm ({t_two:.2f} s) 2 field steps")


def compare_grid(model: SMPLicit, shape: torch.Tensor, resolution: int, cluster: str) -> None:
    """The delivered meshes of a cluster's prototypes and 6 random codes on its own grid
    (``grid_resolution``) and on the common one, against twice the common one: Chamfer
    (mm), vertices and seconds."""
    from smplicit.evaluation.metrics import chamfer_mm

    gen = torch.Generator().manual_seed(5)
    codes = [model.prototype(n) for n in model.prototype_names()
             if model.prototype(n).cluster == cluster]
    codes += [model.sample(cluster, gen) for _ in range(6)]
    own = model.grid_resolution(cluster, resolution)
    divisor = resolution // own  # mesh_canonical(code, shape, r) meshes on r // divisor
    for code in codes:
        meshes = {grid: best_time(partial(model.mesh_canonical, code, shape, grid * divisor), 1)
                  for grid in (own, resolution, 2 * resolution)}
        fine = meshes[2 * resolution][0]
        row = f"{cluster:6s} {str(code.name)[:12]:12s}"
        for grid in (own, resolution):
            mesh, dt = meshes[grid]
            row += (f" | {grid}^3: {len(mesh.vertices):7,} vertices, {dt:5.2f} s, Chamfer to "
                    f"{2 * resolution}^3 {chamfer_mm(mesh, fine).bidirectional_mean:.3f} mm")
        print(row, flush=True)


def compare_band(model: SMPLicit, shape: torch.Tensor, resolution: int, n: int,
                 precision: str) -> None:
    """Band meshes vs the dense one, on the shell ``mesh_canonical`` extracts."""
    from smplicit.core.meshing import UDFMeshing, mesh_udf, mesh_udf_dense
    from smplicit.core.network import UDF_CUTOFF, UDF_UNITS_PER_METRE

    gen = torch.Generator().manual_seed(7)
    codes = [model.prototype(name) for name in model.prototype_names()]
    codes += [model.sample(c, gen) for c in model.available() for _ in range(n)]
    options = {"spec": {"dilate": None, "track": True, "coarse": BAND_COARSE},  # the pipeline's
               "untracked": {"dilate": (2,), "track": False, "coarse": 32}}
    differ: dict[str, list[bool]] = {key: [] for key in options}
    for code in codes:
        with torch.no_grad():
            field = model.folded([code], shape,
                                 compute_dtype=resolve_dtype(precision)).udf_fn(0)
            lo, hi = (t.numpy() for t in model.box(code.cluster, shape))
        iso = model.mesh_iso_mm(code.cluster, shape, resolution) / 1000 * UDF_UNITS_PER_METRE
        dense = mesh_udf_dense(field, lo, hi, UDFMeshing(resolution=resolution, iso=iso))
        row = f"{code.cluster:6s} {str(code.name)[:14]:14s} dense {len(dense.faces):7,} faces"
        for key, opts in options.items():
            dilate = opts["dilate"] or model.spec(code.cluster).band_dilate
            band = mesh_udf(field, lo, hi, UDFMeshing(
                resolution=resolution, iso=iso, coarse=opts["coarse"],
                lipschitz=UDF_UNITS_PER_METRE, truncation=0.95 * UDF_CUTOFF, dilate=dilate,
                track=opts["track"]))
            same = (band.faces.shape == dense.faces.shape
                    and np.array_equal(band.faces, dense.faces))
            gap_mm = (float(np.abs(band.vertices - dense.vertices).max()) * 1000 if same
                      else float("inf"))
            same = same and gap_mm < 0.01  # float32 summation order moves a vertex by less
            differ[key].append(not same)
            row += (f" | {key} (dilate {dilate}): {band.num_evaluated:9,} points, faces "
                    f"{len(band.faces) - len(dense.faces):+d}"
                    f"{f', vertices within {gap_mm:.1e} mm' if same else ' DIFFERENT'}")
        print(row, flush=True)
    print(f"{len(codes)} garments; meshes that differ from the dense one: "
          f"{sum(differ['spec'])} with the pipeline's band (specs' band_dilate, last level "
          f"tracked), {sum(differ['untracked'])} untracked with 2 rings at every level")


if __name__ == "__main__":
    main()
