"""``python -m smplicit.cli.generate``: dress a body in named prototype garments, as a GLB.

    python -m smplicit.cli.generate --garments t-shirt,long-pants --out outfit.glb \\
        [--shape gender=0.2,height=0.7] [--pose walk|t|a] [--seed S] [--resolution 128]

What the GLB holds is in ``smplicit.editing.outfit``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from smplicit.core.model import SMPLicit
from smplicit.editing.outfit import POSES, generate, make_pose, parse_shape, write_glb


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Dress a body in prototype garments (GLB).")
    ap.add_argument("--garments", required=True, help="comma list, e.g. t-shirt,long-pants")
    ap.add_argument("--out", type=Path, required=True, help="output .glb")
    ap.add_argument("--shape", default=None, help="e.g. gender=0.2,height=0.7 (others 0.5)")
    ap.add_argument("--pose", default="t", choices=POSES)
    ap.add_argument("--seed", type=int, default=0, help="seed of the walk pose")
    ap.add_argument("--resolution", type=int, default=128, help="meshing grid (64, 128, 256)")
    ap.add_argument("--weights-dir", type=Path, default=None, help="default smplicit/weights")
    args = ap.parse_args(argv)
    model = SMPLicit(weights_dir=args.weights_dir)
    names = [n.strip() for n in args.garments.split(",") if n.strip()]
    try:
        shape = parse_shape(args.shape, model.body)
        outfit = generate(model, names, shape, make_pose(args.pose, args.seed), args.resolution)
    except (ValueError, KeyError) as exc:
        ap.error(str(exc).strip("'\""))
    write_glb(outfit, args.out)
    for name, layer in outfit.garment_layer.items():
        v, f = outfit.layers.get(layer, (np.zeros((0, 3)), np.zeros((0, 3))))
        note = "" if len(f) else "  (empty mesh: left out)"
        print(f"  {layer:<6} <- {name}: {len(v)} vertices, {len(f)} faces{note}")
    print(f"wrote {args.out} (nodes: {', '.join(outfit.layers)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
