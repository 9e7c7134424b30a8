"""Synthetic multi-person scenes with exact ground truth, rendered with Mitsuba.

Per image: a render, a CIHP/LIP 20-label cloth segmentation and a person-instance map (both
from the exact one-ray-per-pixel index pass, so label pixels are exactly where meshes project),
body estimates in the native JSON format (with configurable noise, as an estimator would give
them), and the ground truth (true bodies, posed garment meshes with their parameters, camera).

CLI: python -m smplicit.synth.scenes --out DIR --num 10 --seed 0 [--width 512 --height 384]
Writes DIR/images/NAME.png, DIR/cloth_segmentation/NAME.png, DIR/instance_segmentation/NAME.png,
DIR/body_estimates/NAME.json, DIR/gt/NAME/{index.json, *.obj}.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from smplicit.body import BodyModel, build_body_model, random_shape
from smplicit.formats.body_estimates import BodyEstimates, PersonEstimate
from smplicit.geometry.camera import Camera, project_points
from smplicit.synth.garment_params import params_dict
from smplicit.synth.poses import ACTION_LEG_STYLES, sample_pose

# CIHP/LIP labels written for each garment cluster and body part.
GARMENT_LABEL = {"upper": 5, "coat": 7, "pants": 9, "skirt": 12, "hair": 2}
SHOE_LABELS = (18, 19)  # left, right
BODY_PART_LABEL = {  # body part -> CIHP label of visible skin
    "torso": 10, "head": 13, "left_arm": 14, "left_hand": 14, "right_arm": 15,
    "right_hand": 15, "left_leg": 16, "left_foot": 16, "right_leg": 17, "right_foot": 17,
}  # fmt: skip
GARMENT_COLORS = np.array([
    [0.8, 0.1, 0.1], [0.1, 0.3, 0.8], [0.1, 0.6, 0.2], [0.9, 0.8, 0.2], [0.15, 0.15, 0.15],
    [0.9, 0.9, 0.9], [0.5, 0.2, 0.6], [0.9, 0.5, 0.1], [0.4, 0.25, 0.1], [0.3, 0.6, 0.7],
])  # fmt: skip
SKIN_COLORS = np.array([[0.95, 0.76, 0.62], [0.78, 0.57, 0.42], [0.55, 0.38, 0.26],
                        [0.36, 0.24, 0.16]])
HAIR_COLORS = np.array([[0.08, 0.06, 0.05], [0.35, 0.2, 0.1], [0.75, 0.6, 0.35]])


@dataclass(frozen=True)
class SceneConfig:
    """How synthetic scenes are drawn."""

    width: int = 512
    """Image width, pixels."""
    height: int = 384
    """Image height, pixels."""
    min_people: int = 1
    """Fewest people in an image."""
    max_people: int = 4
    """Most people in an image."""
    min_garments: int = 1
    """Fewest garments per person."""
    max_garments: int = 4
    """Most garments per person (hair and shoes count as garments)."""
    coat_probability: float = 0.25
    """Chance that a person with an upper garment also wears an open jacket over it."""
    pose_noise_deg: float = 3.0
    """Std of the Gaussian noise on every joint angle of the body estimates, degrees."""
    shape_noise: float = 0.03
    """Std of the noise on each shape parameter of the body estimates."""
    transl_noise: float = 0.02
    """Std of the noise on the estimated translation, metres."""
    spp: int = 32
    """Samples per pixel of the RGB render."""
    fov_deg: tuple[float, float] = (38.0, 50.0)
    """Range of the camera's vertical field of view."""
    spectators: int = 0
    """People behind the row that the parse does not label (as in a crowd photo): rendered,
    given body estimates (ids after the labelled people's), never in the label or instance
    maps, and not part of the truth to reconstruct."""
    action_shorts: bool = False
    """The first person of every image wears shorts (pants over 20-45 % of the leg) and runs,
    jumps (feet 5-20 cm off the floor) or kneels, the three in turn by seed
    (``ACTION_LEG_STYLES[seed % 3]``): the as-real set's people in shorts, on the poses where
    a hem is hardest to place."""


@dataclass
class PersonTruth:
    """One person's true body and posed garments."""

    id: int
    shape: torch.Tensor  # (1, S)
    pose: torch.Tensor  # (1, 24, 3)
    transl: torch.Tensor  # (1, 3)
    garments: list = field(default_factory=list)  # [(label_name, Garment, posed vertices)]


@dataclass
class Scene:
    """Everything one synthetic image consists of."""

    name: str
    image: np.ndarray  # (H, W, 3) uint8
    cloth_segmentation: np.ndarray  # (H, W) uint8, CIHP labels
    instance_segmentation: np.ndarray  # (H, W) uint8, person ids
    body_estimates: BodyEstimates
    camera: Camera
    people: list[PersonTruth]
    spectators: list[PersonTruth] = field(default_factory=list)


def sample_outfit(rng: np.random.Generator, cfg: SceneConfig) -> list[str]:
    """Garment slots of one person, e.g. ['upper', 'coat', 'pants', 'shoes']."""
    n = int(rng.integers(cfg.min_garments, cfg.max_garments + 1))
    order = ["upper", "lower", "shoes", "hair"]
    slots = []
    for slot in order:
        if len(slots) >= n:
            break
        if slot != "upper" and rng.random() < 0.3:  # sometimes skip a slot
            continue
        slots.append(slot)
    while len(slots) < n:  # fill from what was skipped
        slots.append(next(s for s in order if s not in slots))
    outfit = []
    for slot in slots:
        if slot == "lower":
            outfit.append("skirt" if rng.random() < 0.35 else "pants")
        else:
            outfit.append(slot)
    if "upper" in outfit and rng.random() < cfg.coat_probability:
        outfit.insert(outfit.index("upper") + 1, "coat")
    return outfit


def _random_shape(body: BodyModel, rng: np.random.Generator) -> torch.Tensor:
    if body.name != "anny":
        return torch.from_numpy(rng.normal(0, 0.8, (1, body.num_shape_params))).float()
    return random_shape(rng)  # the adults the garments learn on


def _garment(body, shape, slot, rng, under=None):
    """One garment for an outfit slot; a coat is an open jacket looser than ``under``."""
    from smplicit.synth.garment_params import UpperParams
    from smplicit.synth.garments import make_garment, sample_garment

    if slot != "coat":
        return sample_garment(body, shape, slot, rng)
    inner = under.params if under is not None else UpperParams()
    coat = UpperParams(
        sleeve_length=float(rng.uniform(max(inner.sleeve_length, 0.6), 1.0)),
        torso_length=float(rng.uniform(max(inner.torso_length, 0.4), 1.0)),
        neckline_depth=float(rng.uniform(0.4, 1.0)),
        looseness=float(min(1.0, inner.looseness + rng.uniform(0.35, 0.6))),
        open_front=True,
        front_gap=float(rng.uniform(0.05, 0.1)),
    )
    return make_garment(body, shape, "upper", coat)


def split_body(body: BodyModel, vertices: np.ndarray):
    """Body mesh split by CIHP skin label: [(label, vertices, faces)]."""
    from smplicit.body.joints import PART_NAMES

    faces = body.faces.numpy()
    face_part = body.part_labels.numpy()[faces].max(1)  # a face takes its highest-index part
    out = []
    for label in sorted(set(BODY_PART_LABEL.values())):
        parts = [i for i, n in enumerate(PART_NAMES) if BODY_PART_LABEL[n] == label]
        sel = np.isin(face_part, parts)
        if sel.any():
            out.append((label, vertices, faces[sel]))
    return out


def _person_transl(body, shape, pose, x, z) -> torch.Tensor:
    """Translation that puts the posed person's lowest point on the floor (y = 0) at (x, z)."""
    with torch.no_grad():
        v = body(shape, pose).vertices[0]
    return torch.tensor([[x, -float(v[:, 1].min()), z]])


def generate_scene(name: str, seed: int, cfg: SceneConfig = SceneConfig(),
                   body: BodyModel | None = None) -> Scene:
    """Draw and render one synthetic image (deterministic by ``seed``, up to render noise)."""
    from smplicit.render import RenderSettings, render_index, render_rgb
    from smplicit.render.scene import GroundPlane, mesh_bounds, random_light_rig

    body = body or build_body_model()
    rng = np.random.default_rng(seed)
    people, xs = _draw_people(body, rng, cfg, seed)
    camera = _frame_row(rng, cfg, xs)
    spectators = _spectators(body, cfg, seed, len(people), camera)
    meshes, labels, owners = _scene_meshes(body, people, spectators, rng)
    index = render_index(meshes, camera)
    hit = index.mesh_index >= 0
    lut_label = np.asarray(labels, dtype=np.uint8)
    lut_owner = np.asarray(owners, dtype=np.uint8)
    cloth = np.where(hit, lut_label[np.clip(index.mesh_index, 0, None)], 0).astype(np.uint8)
    inst = np.where(hit, lut_owner[np.clip(index.mesh_index, 0, None)], 0).astype(np.uint8)
    bounds = mesh_bounds(meshes)
    image = render_rgb(meshes, camera, RenderSettings(spp=cfg.spp, seed=seed),
                       lights=random_light_rig(seed, bounds, camera),
                       ground=GroundPlane(height=0.0))
    estimates = _noisy_estimates(name, people + spectators, camera, inst, cfg, rng, body)
    return Scene(name, image, cloth, inst, estimates, camera, people, spectators)


def _draw_people(body: BodyModel, rng: np.random.Generator, cfg: SceneConfig,
                 seed: int) -> tuple[list[PersonTruth], np.ndarray]:
    """The labelled people, dressed and standing in a row: (people, their x positions (P,))."""
    from smplicit.synth.garment_params import PantsParams
    from smplicit.synth.garments import garment_to_posed, make_garment

    n_people = int(rng.integers(cfg.min_people, cfg.max_people + 1))
    # People stand on a floor in a loose row, spaced so that neighbours sometimes overlap
    # in the image (the depth jitter decides who hides whom); the camera frames the row.
    spacing = rng.uniform(0.45, 0.85)
    xs = (np.arange(n_people) - (n_people - 1) / 2) * spacing + rng.normal(0, 0.08, n_people)
    zs = rng.uniform(-0.5, 0.5, n_people)
    people: list[PersonTruth] = []
    for i in range(n_people):
        shape = _random_shape(body, rng)
        action = ACTION_LEG_STYLES[seed % 3] if cfg.action_shorts and i == 0 else None
        pose = sample_pose(rng, leg_style=action)
        transl = _person_transl(body, shape, pose, float(xs[i]), float(zs[i]))
        if action == "jump":
            transl[0, 1] += float(rng.uniform(0.05, 0.2))
        person = PersonTruth(i + 1, shape, pose, transl)
        outfit = sample_outfit(rng, cfg)
        if action:
            outfit = _with_pants(outfit)
        with torch.no_grad():
            for slot in outfit:
                under = next((g for s, g, _ in person.garments if s == "upper"), None)
                if action and slot == "pants":
                    g = make_garment(body, shape, "pants", PantsParams(
                        length=float(rng.uniform(0.2, 0.45)),
                        looseness=float(rng.uniform(0.0, 1.0))))
                else:
                    g = _garment(body, shape, slot, rng, under)
                posed = garment_to_posed(body, g, shape, pose, transl)
                person.garments.append((slot, g, np.asarray(posed, dtype=np.float32)))
        people.append(person)
    return people, xs


def _with_pants(outfit: list[str]) -> list[str]:
    """The outfit with pants as its lower garment (a skirt replaced, or pants added after the
    upper garments)."""
    if "pants" in outfit:
        return outfit
    if "skirt" in outfit:
        return ["pants" if slot == "skirt" else slot for slot in outfit]
    after = max((k + 1 for k, slot in enumerate(outfit) if slot in ("upper", "coat")), default=0)
    return outfit[:after] + ["pants"] + outfit[after:]


def _frame_row(rng: np.random.Generator, cfg: SceneConfig, xs: np.ndarray) -> Camera:
    """A camera that frames the row of people at x positions ``xs`` (P,), metres."""
    # Distance at which the group's width fits the horizontal field of view and 2.1 m of
    # height fits the vertical one, plus the depth spread of the row.
    fov = float(rng.uniform(*cfg.fov_deg))
    tan_v = np.tan(np.radians(fov) / 2)
    tan_h = tan_v * cfg.width / cfg.height
    width = float(xs.max() - xs.min()) + 0.9
    distance = 1.05 * max(width / 2 / tan_h, 2.0 / 2 / tan_v) + 0.5
    eye = np.array([rng.uniform(-0.4, 0.4), rng.uniform(1.0, 1.6), distance])
    return Camera.look_at(eye, (float(xs.mean()), 0.85, 0.0), fov_y_deg=fov,
                          width=cfg.width, height=cfg.height)


def _scene_meshes(body: BodyModel, people: list[PersonTruth], spectators: list[PersonTruth],
                  rng: np.random.Generator) -> tuple[list, list[int], list[int]]:
    """(meshes, CIHP label of each, person id of each): the people coloured at random, split
    into skin parts and garment labels; spectators whole, with label and owner 0."""
    from smplicit.render.scene import RenderMesh

    meshes, labels, owners = [], [], []
    skin = SKIN_COLORS[rng.integers(len(SKIN_COLORS), size=len(people))]
    with torch.no_grad():
        for person, tone in zip(people, skin):
            verts = body(person.shape, person.pose, person.transl).vertices[0].numpy()
            for label, v, f in split_body(body, verts):
                meshes.append(RenderMesh(f"p{person.id}_skin{label}", v, f, tuple(tone)))
                labels.append(label)
                owners.append(person.id)
            for slot, g, posed in person.garments:
                color = (HAIR_COLORS[rng.integers(len(HAIR_COLORS))] if slot == "hair"
                         else GARMENT_COLORS[rng.integers(len(GARMENT_COLORS))])
                for label, f in _garment_label_faces(slot, g):
                    meshes.append(RenderMesh(f"p{person.id}_{slot}", posed, f, tuple(color)))
                    labels.append(label)
                    owners.append(person.id)

        for person in spectators:  # label 0: the parse leaves them background
            tone = tuple(SKIN_COLORS[person.id % len(SKIN_COLORS)])
            verts = body(person.shape, person.pose, person.transl).vertices[0].numpy()
            meshes.append(RenderMesh(f"s{person.id}", verts, body.faces.numpy(), tone))
            for slot, g, posed in person.garments:
                color = GARMENT_COLORS[(person.id * 7 + len(slot)) % len(GARMENT_COLORS)]
                meshes.append(RenderMesh(f"s{person.id}_{slot}", posed, np.asarray(g.faces),
                                         tuple(color)))
            labels += [0] * (1 + len(person.garments))
            owners += [0] * (1 + len(person.garments))
    return meshes, labels, owners


def _spectators(body: BodyModel, cfg: SceneConfig, seed: int, first_id: int,
                camera: Camera) -> list[PersonTruth]:
    """``cfg.spectators`` people 2-4 m behind the row, within the camera's view (their own
    random stream, so the rest of the scene does not depend on how many there are)."""
    from smplicit.synth.garments import garment_to_posed

    rng = np.random.default_rng([seed, 7919])
    out = []
    for i in range(cfg.spectators):
        z = float(rng.uniform(-4.0, -2.0))
        eye = camera.center
        half = 0.8 * (float(eye[2]) - z) * camera.width / 2 / camera.fx  # of the view there
        shape = _random_shape(body, rng)
        pose = sample_pose(rng)
        transl = _person_transl(body, shape, pose, float(eye[0] + rng.uniform(-half, half)), z)
        person = PersonTruth(first_id + 1 + i, shape, pose, transl)
        with torch.no_grad():
            for slot in ("upper", "pants"):
                g = _garment(body, shape, slot, rng)
                posed = garment_to_posed(body, g, shape, pose, transl)
                person.garments.append((slot, g, np.asarray(posed, dtype=np.float32)))
        out.append(person)
    return out


def _garment_label_faces(slot: str, garment):
    """[(CIHP label, faces)] of a garment; shoes are split into the left and right shoe."""
    faces = np.asarray(garment.faces)
    if slot == "upper" and getattr(garment.params, "open_front", False):
        return [(GARMENT_LABEL["coat"], faces)]  # an open jacket worn alone is a coat in CIHP
    if slot != "shoes":
        return [(GARMENT_LABEL[slot], faces)]
    face_part = np.asarray(garment.vertex_part)[faces[:, 0]]
    return [(label, faces[face_part == garment.parts.index(side)])
            for label, side in zip(SHOE_LABELS, ("left", "right")) if side in garment.parts]


def _noisy_estimates(name, people, camera, inst, cfg, rng, body) -> BodyEstimates:
    out = []
    for person in people:
        pose = person.pose + torch.from_numpy(
            rng.normal(0, np.radians(cfg.pose_noise_deg), person.pose.shape)).float()
        shape = person.shape + torch.from_numpy(
            rng.normal(0, cfg.shape_noise, person.shape.shape)).float()
        if body.name == "anny":
            shape = shape.clamp(0.0, 1.0)
        transl = person.transl + torch.from_numpy(rng.normal(0, cfg.transl_noise, 3)).float()
        ys, xs = np.nonzero(inst == person.id)
        if len(xs):
            bbox = [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1),
                    float(ys.max() - ys.min() + 1)]
        else:  # fully occluded: the projected body's box
            with torch.no_grad():
                uv, _ = project_points(body(person.shape, person.pose, person.transl).vertices,
                                       camera)
            lo, hi = uv[0].min(0).values.tolist(), uv[0].max(0).values.tolist()
            bbox = [lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]]
        out.append(PersonEstimate(
            id=person.id, body_model=body.name, shape=shape[0].tolist(),
            pose=pose[0].tolist(), transl=transl[0].tolist(), bbox=bbox, score=1.0,
        ))
    return BodyEstimates(f"{name}.png", (camera.width, camera.height), camera, tuple(out))


def write_scene(scene: Scene, root: Path, gt_meshes: bool = True) -> None:
    """Write one scene in the native layout (every file written atomically).

    gt_meshes: also write the posed garment meshes as OBJ; without them the ground truth is
    the JSON index alone, from which :func:`rebuild_gt_meshes` remakes them exactly.
    """
    from smplicit.formats.fileio import atomic_write_bytes, write_artifact

    n = scene.name
    write_artifact(root / "images" / f"{n}.png", "png", scene.image)
    write_artifact(root / "cloth_segmentation" / f"{n}.png", "png", scene.cloth_segmentation)
    write_artifact(root / "instance_segmentation" / f"{n}.png", "png",
                   scene.instance_segmentation)
    atomic_write_bytes(root / "body_estimates" / f"{n}.json",
                       json.dumps(scene.body_estimates.to_dict(), indent=1).encode())
    gt = root / "gt" / n
    index = {"image": f"{n}.png", "camera": scene.camera.to_dict(), "people": []}
    for person in scene.people:
        entry = {"id": person.id, "shape": person.shape[0].tolist(),
                 "pose": person.pose[0].tolist(), "transl": person.transl[0].tolist(),
                 "garments": []}
        for slot, g, posed in person.garments:
            fname = f"person{person.id}_{slot}.obj"
            if gt_meshes:
                atomic_write_bytes(gt / fname, _obj_bytes(posed, np.asarray(g.faces)))
            entry["garments"].append({
                "slot": slot, "cluster": g.cluster, "kind": g.kind,
                "canonical_pose": g.canonical_pose, "params": params_dict(g.params),
                "mesh": fname,
            })
        index["people"].append(entry)
    if scene.spectators:  # estimated but unlabelled: nothing of theirs is to be reconstructed
        index["spectators"] = [person.id for person in scene.spectators]
    atomic_write_bytes(gt / "index.json", json.dumps(index, indent=1).encode())


def rebuild_gt_meshes(index: dict, body: BodyModel | None = None):
    """Posed ground-truth garments of a scene from its ``gt/NAME/index.json``.

    Returns {person id: [(slot, cluster, vertices (V, 3) world, faces (F, 3))]}; garments are
    deterministic given their parameters and body, so these equal the meshes once rendered.
    """
    from smplicit.synth.garment_params import PARAMS_OF_CLUSTER
    from smplicit.synth.garments import garment_to_posed, make_garment

    body = body or build_body_model()
    out = {}
    for person in index["people"]:
        shape = torch.tensor([person["shape"]], dtype=torch.float32)
        pose = torch.tensor([person["pose"]], dtype=torch.float32)
        transl = torch.tensor([person["transl"]], dtype=torch.float32)
        meshes = []
        for g in person["garments"]:
            params = PARAMS_OF_CLUSTER[g["cluster"]](**g["params"])
            garment = make_garment(body, shape, g["cluster"], params)
            posed = garment_to_posed(body, garment, shape, pose, transl)
            meshes.append((g["slot"], g["cluster"], posed, np.asarray(garment.faces)))
        out[person["id"]] = meshes
    return out


def _obj_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    lines = [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return ("\n".join(lines) + "\n").encode()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Generate synthetic multi-person scenes.")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--num", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--prefix", default="scene")
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=384)
    ap.add_argument("--max-people", type=int, default=4)
    ap.add_argument("--pose-noise-deg", type=float, default=3.0)
    ap.add_argument("--shape-noise", type=float, default=0.03)
    ap.add_argument("--transl-noise", type=float, default=0.02, help="metres")
    ap.add_argument("--spectators", type=int, default=0,
                    help="unlabelled people behind the row, with body estimates")
    ap.add_argument("--no-gt-meshes", action="store_true",
                    help="write the ground truth as JSON only (meshes rebuilt on demand)")
    args = ap.parse_args(argv)
    cfg = SceneConfig(width=args.width, height=args.height, max_people=args.max_people,
                      pose_noise_deg=args.pose_noise_deg, shape_noise=args.shape_noise,
                      transl_noise=args.transl_noise, spectators=args.spectators)
    body = build_body_model()
    t0 = time.perf_counter()
    for i in range(args.num):
        name = f"{args.prefix}_{args.seed + i:04d}"
        write_scene(generate_scene(name, args.seed + i, cfg, body), args.out,
                    gt_meshes=not args.no_gt_meshes)
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    print(f"generated {args.num} scenes in {time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
