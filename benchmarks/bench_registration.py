"""Registration of Anny to FrankMocap-format predictions of known Anny bodies.

Each trial: a random adult Anny body in a random pose seen by a 640x480 camera, written as a
FrankMocap entry (weak perspective, as the issue specifies; FrankMocap's pose = the true pose
plus Gaussian noise on every joint; zero betas), read and lifted by the pipeline's stages and
registered (``stages.body_registration``). Error = mean distance of the registered body's
vertices / 24 joints to the known body's, both through the same projection and lift.

Usage: python benchmarks/bench_registration.py [--trials 5] [--noise-deg 5] [--no-vertices]
Goal: vertices <= 15 mm, joints <= 20 mm.
"""

from __future__ import annotations

import argparse
import pickle
import time

import numpy as np
import torch

from smplicit.body import build_body_model, random_shape
from smplicit.body.joints import JOINT
from smplicit.formats.frankmocap import image_points_to_camera, weak_perspective_to_image
from smplicit.geometry.camera import Camera
from smplicit.synth.original_layout import camera_frame_body, frankmocap_entry
from smplicit.synth.poses import sample_pose
from stages import body_input, body_registration


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--noise-deg", type=float, default=5.0)
    ap.add_argument("--no-vertices", action="store_true", help="joints alone")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    body = build_body_model()
    camera = Camera.look_at(np.array([0.2, 1.2, 3.5]), (0.0, 0.9, 0.0), fov_y_deg=45.0,
                            width=640, height=480)
    rng = np.random.default_rng(args.seed)
    vert_err, joint_err, seconds = [], [], []
    for trial in range(args.trials):
        shape = random_shape(rng)
        pose = sample_pose(rng)
        with torch.no_grad():
            lowest = float(body(shape, pose).vertices[0, :, 1].min())
        transl = torch.tensor([[rng.uniform(-0.3, 0.3), -lowest, rng.uniform(-0.3, 0.3)]])
        verts, joints, pose_cam = camera_frame_body(body, shape[0], pose[0], transl[0], camera)
        noisy = pose_cam + rng.normal(0, np.radians(args.noise_deg), pose_cam.shape)
        entry, box = frankmocap_entry(verts, joints, noisy, camera, projection="weak",
                                      with_vertices=not args.no_vertices)
        data = pickle.dumps({"pred_output_list": [entry], "body_bbox_list": [box]})
        image = np.zeros((camera.height, camera.width, 3), np.uint8)
        t0 = time.perf_counter()
        read = body_input.run({"body_estimates": data, "image": image},
                              body_input.BodyInputConfig())
        bodies = body_registration.run(read, body_registration.BodyRegistrationConfig())[
            "estimated_bodies"]
        seconds.append(time.perf_counter() - t0)
        if not bodies["people"]:
            print(f"trial {trial}: dropped: {bodies['dropped'][0]['reason']}")
            continue
        [person] = bodies["people"]
        lifted_camera = Camera.from_dict(bodies["camera"])
        s, ratio = float(entry["pred_camera"][0]), float(entry["bbox_scale_ratio"])
        pelvis = joints[JOINT["pelvis"]]
        known = [image_points_to_camera(weak_perspective_to_image(
            p - pelvis, entry["pred_camera"], entry["bbox_top_left"], ratio), s, ratio,
            lifted_camera) for p in (verts, joints)]
        with torch.no_grad():
            fitted = body(torch.tensor([person["shape"]]), torch.tensor([person["pose"]]),
                          torch.tensor([person["transl"]]))
        vert_err.append(np.linalg.norm(fitted.vertices[0].numpy() - known[0], axis=1).mean() * 1e3)
        joint_err.append(np.linalg.norm(fitted.joints[0].numpy() - known[1], axis=1).mean() * 1e3)
        print(f"trial {trial}: vertices {vert_err[-1]:.1f} mm, joints {joint_err[-1]:.1f} mm, "
              f"residual {person['registration']['surface_residual_mm']} mm, "
              f"{seconds[-1]:.1f} s")
    print(f"mean over {len(vert_err)} of {args.trials}: vertices {np.mean(vert_err):.1f} mm "
          f"(max {np.max(vert_err):.1f}), joints {np.mean(joint_err):.1f} mm "
          f"(max {np.max(joint_err):.1f}); {np.mean(seconds):.1f} s per person "
          f"(bars: 15 mm, 20 mm)")


if __name__ == "__main__":
    main()
