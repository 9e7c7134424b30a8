"""``python -m smplicit.cli.fit_scan``: fit a body and its garments to a 3D scan.

    python -m smplicit.cli.fit_scan SCAN [--labels LABELS] [--joints JOINTS] --out DIR
        [--no-surface-step] [--resolution 128] [--joint-iterations N] [--threads N]

SCAN: ``.ply`` / ``.obj`` (a point cloud or a mesh; its vertices are the points) or
``.npz`` with ``points`` (N, 3) metres and optionally ``labels`` (N,) and ``normals``
(N, 3). LABELS: ``.npy`` / ``.txt`` (N,) ints (``synth.scans.SCAN_LABELS``: 0 skin,
1 upper, 2 coat, 3 pants, 4 skirt, 5 hair, 6 shoes, -1 unlabelled); without labels they are
assigned by the fitted body (``scan.assign``). JOINTS: (24, 3) metres, SMPL order.
Points are in the world frame of ``docs/conventions.md`` (Y up).

Writes DIR/scan_fit.glb (body and garment layers), DIR/scan_fit_model.glb (the codes'
meshes before the surface step), DIR/scan_fit.json (body, codes, losses and the
scan-to-garment distances both before and after the surface step) and DIR/labels.npy.
See ``smplicit.scan.fit`` and ``docs/scan_fitting.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Fit body and garments to a 3D scan.")
    ap.add_argument("scan", type=Path, help="scan: .ply, .obj or .npz (points, labels, normals)")
    ap.add_argument("--labels", type=Path, default=None, help="per-point labels .npy or .txt")
    ap.add_argument("--joints", type=Path, default=None, help="3D joints (24, 3) .npy/.txt/.json")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--no-surface-step", action="store_true",
                    help="deliver the codes' meshes (no non-rigid step onto the scan)")
    ap.add_argument("--resolution", type=int, default=None, help="meshing grid (64, 128, 256)")
    ap.add_argument("--joint-iterations", type=int, default=None,
                    help="iterations of the joint body + code stage (default: the config's)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--weights-dir", type=Path, default=None, help="default smplicit/weights")
    args = ap.parse_args(argv)

    import torch

    from smplicit.core.model import SMPLicit
    from smplicit.scan.fit import ScanFitConfig, fit_scan, write_scan_fit
    from smplicit.scan.io import load_joints, load_scan

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        scan = load_scan(args.scan, args.labels)
        joints = load_joints(args.joints) if args.joints else None
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    cfg = ScanFitConfig()
    if args.no_surface_step:
        cfg = dataclasses.replace(cfg, surface=dataclasses.replace(cfg.surface, enabled=False))
    if args.resolution:
        cfg = dataclasses.replace(cfg, mesh_resolution=args.resolution)
    if args.joint_iterations is not None:
        cfg = dataclasses.replace(cfg, joint=dataclasses.replace(cfg.joint,
                                                                 iterations=args.joint_iterations))
    model = SMPLicit(weights_dir=args.weights_dir)
    print(f"{args.scan}: {len(scan.points)} points, labels "
          f"{'given' if scan.labels is not None else 'to assign'}", flush=True)
    result = fit_scan(model, scan, cfg, joints, log=lambda line: print(f"  {line}", flush=True))
    if not result.garments:
        print("warning: no garment had enough labelled points to fit", file=sys.stderr)
    for g in result.garments:
        step = ("" if g.scan_to_surface_step_mm is None
                else f", after the surface step {g.scan_to_surface_step_mm:.2f} mm")
        print(f"  {g.garment_class:<6} scan-to-garment {g.scan_to_model_mm:.2f} mm (model){step}")
    for path in write_scan_fit(result, args.out):
        print(f"wrote {path}")
    print(f"total {result.seconds['total']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
