"""Helpers shared by the stages that need the people's bodies (masking, fitting, meshing)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from smplicit.body import BodyConfig, BodyModel, build_body_model
from smplicit.core.dressing import PersonBody
from smplicit.core.model import GarmentModelConfig, SMPLicit, build_garment_model

_GARMENT_MODELS: dict[tuple[BodyConfig, GarmentModelConfig],
                      tuple[tuple, SMPLicit, dict[str, str]]] = {}


def garment_model(body: BodyConfig, garments: GarmentModelConfig
                  ) -> tuple[SMPLicit, dict[str, str]]:
    """The ``SMPLicit`` model of a body and garment config, built once per process and
    rebuilt when a weights file changes (size or mtime: a long-lived worker must not keep
    weights replaced in place), and the sha256 of each cluster's weight files
    ``{cluster: hex}``."""
    key = (body, garments)
    cached = _GARMENT_MODELS.get(key)
    probe = build_garment_model(build_body_model(body), garments)  # cheap: weights load lazily
    files = probe.weight_files()
    signature = tuple((str(p), p.stat().st_mtime_ns, p.stat().st_size)
                      for paths in files.values() for p in paths if p.is_file())
    if cached is None or cached[0] != signature:
        hashes = {c: _sha256(paths) for c, paths in files.items()
                  if all(p.is_file() for p in paths)}
        _GARMENT_MODELS[key] = cached = (signature, probe, hashes)
    return cached[1], cached[2]


def _sha256(paths: list[Path]) -> str:
    """One digest over the files' bytes, in order."""
    digest = hashlib.sha256()
    for path in paths:
        with open(path, "rb") as f:
            for block in iter(lambda f=f: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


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
