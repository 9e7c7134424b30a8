"""Helpers shared by the stages that need the people's bodies (masking, fitting, meshing)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from smplicit.body import BodyConfig, BodyModel, BodyOutput, build_body_model
from smplicit.camera import Camera


@dataclass
class PersonBody:
    """One person of an image: its parameters and its posed body."""

    id: int
    shape: torch.Tensor  # (1, S)
    pose: torch.Tensor  # (1, 24, 3)
    transl: torch.Tensor  # (1, 3)
    posed: BodyOutput


def image_camera(bodies: dict, frame: tuple[int, int] | None = None) -> Camera:
    """The camera of a ``bodies`` artifact (FrankMocap inputs have none until registered),
    resized to ``frame`` (width, height): the working resolution of the masks
    (``cloth_segmentation.max_side``)."""
    if bodies.get("registration_required") or bodies.get("camera") is None:
        raise ValueError(
            f"{bodies.get('image', '?')}: these body estimates (source "
            f"{bodies.get('source', '?')!r}) have no metric camera; they must be registered "
            "to the body model first"
        )
    camera = Camera.from_dict(bodies["camera"])
    if frame is None or tuple(frame) == (camera.width, camera.height):
        return camera
    try:
        return camera.resized(*frame)
    except ValueError:
        raise ValueError(f"{bodies.get('image', '?')}: the camera of the body estimates is "
                         f"{camera.width}x{camera.height} pixels but the segmentation's working "
                         f"frame is {frame[0]}x{frame[1]}, another aspect ratio") from None


def working_size(width: int, height: int, max_side: int) -> tuple[int, int]:
    """(width, height) of the working frame of a ``width`` x ``height`` image: scaled down so
    that its longer side is at most ``max_side`` (0: never scaled)."""
    scale = 1.0 if max_side <= 0 else min(1.0, max_side / max(width, height))
    return max(1, round(width * scale)), max(1, round(height * scale))


def person_bodies(bodies: dict, body_cfg: BodyConfig) -> tuple[BodyModel, list[PersonBody]]:
    """Build the body model and pose every person of a ``bodies`` artifact."""
    body = build_body_model(body_cfg)
    people = []
    for p in bodies["people"]:
        if p["body_model"] != body.name:
            raise ValueError(
                f"{bodies.get('image', '?')}: person {p['id']} is a {p['body_model']!r} body but "
                f"the pipeline's body model is {body.name!r} (set body.model)"
            )
        shape = torch.tensor([p["shape"]], dtype=torch.float32)
        pose = torch.tensor([p["pose"]], dtype=torch.float32)
        transl = torch.tensor([p["transl"]], dtype=torch.float32)
        with torch.no_grad():
            posed = body(shape, pose, transl)
        people.append(PersonBody(int(p["id"]), shape, pose, transl, posed))
    return body, people
