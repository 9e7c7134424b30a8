"""Body demo: pose the default body, write it as an OBJ and render it to PNG with Mitsuba.

Usage: python -m smplicit.cli.body_demo --out out/body_demo [--model anny|smpl --smpl-path FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from smplicit.body import BodyConfig, build_body_model
from smplicit.body.joints import JOINT


def demo_pose() -> torch.Tensor:
    """(1, 24, 3): a relaxed walking pose, turned a little towards the camera's left."""
    pose = torch.zeros(1, 24, 3)
    pose[0, 0] = torch.tensor([0.0, 0.35, 0.0])
    pose[0, JOINT["left_shoulder"]] = torch.tensor([0.0, 0.0, -1.1])
    pose[0, JOINT["right_shoulder"]] = torch.tensor([0.0, 0.0, 1.0])
    pose[0, JOINT["left_elbow"]] = torch.tensor([0.0, -0.6, 0.0])
    pose[0, JOINT["left_hip"]] = torch.tensor([-0.35, 0.0, 0.0])
    pose[0, JOINT["right_hip"]] = torch.tensor([0.25, 0.0, 0.0])
    pose[0, JOINT["left_knee"]] = torch.tensor([0.5, 0.0, 0.0])
    return pose


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a triangle mesh as OBJ, atomically."""
    from smplicit.formats.fileio import atomic_write_bytes

    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/body_demo", type=Path)
    ap.add_argument("--model", default="anny", choices=["anny", "smpl"])
    ap.add_argument("--smpl-path", default="")
    ap.add_argument("--width", type=int, default=384)
    ap.add_argument("--height", type=int, default=512)
    args = ap.parse_args(argv)

    from smplicit.formats.fileio import atomic_write_bytes, write_artifact
    from smplicit.geometry.camera import Camera
    from smplicit.render.render import render_rgb
    from smplicit.render.scene import RenderMesh, RenderSettings
    from smplicit.render.variant import select_variant

    body = build_body_model(BodyConfig(model=args.model, smpl_path=args.smpl_path))
    with torch.no_grad():
        out = body(body.default_shape(1), demo_pose(), torch.zeros(1, 3))
    verts = out.vertices[0].numpy()
    faces = out.faces.numpy()
    write_obj(args.out / "body_posed.obj", verts, faces)

    centre = (verts.min(0) + verts.max(0)) / 2
    camera = Camera.look_at(
        eye=centre + np.array([0.0, 0.1, 3.2]), target=centre, fov_y_deg=40.0,
        width=args.width, height=args.height,
    )
    variant = select_variant()
    image = render_rgb([RenderMesh("body", verts, faces, (0.75, 0.6, 0.5))], camera,
                       RenderSettings(spp=16, background=(1.0, 1.0, 1.0), variant=variant))
    png = args.out / "body_render.png"
    write_artifact(png, "png", image)
    info = {"body_model": body.name, "vertices": len(verts), "faces": len(faces),
            "mitsuba_variant": variant, "camera": camera.to_dict()}
    atomic_write_bytes(args.out / "body_demo.json", json.dumps(info, indent=2).encode())
    print(f"wrote {args.out / 'body_posed.obj'} and {png} (Mitsuba variant {variant})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
