"""The project's native body-estimate file: ``body_estimates/NAME.json``.

One file per image, written by the synthetic-scene generator and by converters of other
estimators, read by the body-input stage. Schema (format ``smplicit-body-estimates/1``)::

    {
      "format": "smplicit-body-estimates/1",
      "image": "NAME.png",                  # the image this file describes
      "image_size": [W, H],                 # pixels
      "camera": {fx, fy, cx, cy, width, height, R: 3x3, t: [3]},  # OpenCV, see conventions.md
      "people": [
        {
          "id": 1,                          # the person's id (1..N); instance maps use it
          "body_model": "anny",             # "anny" (shape = 6 phenotypes) or "smpl" (betas)
          "shape": [...],                   # shape parameters of that model
          "pose": [[rx, ry, rz] x 24],      # SMPL layout axis-angle, joint 0 global
          "transl": [x, y, z],              # metres, world frame
          "bbox": [x, y, w, h],             # pixels, of the projected body
          "score": 1.0                      # detection confidence in [0, 1]
        }
      ]
    }

Validation raises :class:`BodyEstimateError` naming the file and the offending field.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from smplicit.geometry.camera import Camera

FORMAT = "smplicit-body-estimates/1"
SHAPE_SIZES = {"anny": 6, "smpl": 10}


class BodyEstimateError(ValueError):
    """A body-estimate file is malformed."""


def _numbers(where: str, value, shape: tuple[int, ...]) -> list:
    """Check that ``value`` is a nested list of finite numbers of the given shape."""

    def check(v, dims, path):
        if not dims:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise BodyEstimateError(f"{where}{path}: expected a finite number, got {v!r}")
            return float(v)
        if not isinstance(v, (list, tuple)) or (dims[0] >= 0 and len(v) != dims[0]):
            n = len(v) if isinstance(v, (list, tuple)) else type(v).__name__
            raise BodyEstimateError(f"{where}{path}: expected a list of {dims[0]}, got {n}")
        return [check(x, dims[1:], f"{path}[{i}]") for i, x in enumerate(v)]

    return check(value, shape, "")


@dataclass(frozen=True)
class PersonEstimate:
    """One detected person's body estimate."""

    id: int
    body_model: str
    shape: list[float]
    pose: list[list[float]]
    transl: list[float]
    bbox: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    score: float = 1.0

    @classmethod
    def from_dict(cls, d: dict, where: str) -> PersonEstimate:
        if not isinstance(d, dict):
            raise BodyEstimateError(f"{where}: expected an object, got {type(d).__name__}")
        missing = [k for k in ("id", "body_model", "shape", "pose", "transl") if k not in d]
        if missing:
            raise BodyEstimateError(f"{where}: missing field(s) {missing}")
        unknown = sorted(set(d) - {f for f in cls.__dataclass_fields__})
        if unknown:
            raise BodyEstimateError(f"{where}: unknown field(s) {unknown}")
        if not isinstance(d["id"], int) or d["id"] < 1:
            raise BodyEstimateError(f"{where}.id: expected an integer >= 1, got {d['id']!r}")
        model = d["body_model"]
        if model not in SHAPE_SIZES:
            raise BodyEstimateError(
                f"{where}.body_model: expected one of {sorted(SHAPE_SIZES)}, got {model!r}"
            )
        score = _numbers(f"{where}.score", d.get("score", 1.0), ())
        if not 0.0 <= score <= 1.0:
            raise BodyEstimateError(f"{where}.score: expected a value in [0, 1], got {score}")
        return cls(
            id=d["id"],
            body_model=model,
            shape=_numbers(f"{where}.shape", d["shape"], (SHAPE_SIZES[model],)),
            pose=_numbers(f"{where}.pose", d["pose"], (24, 3)),
            transl=_numbers(f"{where}.transl", d["transl"], (3,)),
            bbox=_numbers(f"{where}.bbox", d.get("bbox", [0.0] * 4), (4,)),
            score=score,
        )


@dataclass(frozen=True)
class BodyEstimates:
    """All body estimates of one image."""

    image: str
    image_size: tuple[int, int]
    camera: Camera
    people: tuple[PersonEstimate, ...]

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "image": self.image,
            "image_size": list(self.image_size),
            "camera": self.camera.to_dict(),
            "people": [asdict(p) for p in self.people],
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "<body estimates>") -> BodyEstimates:
        if not isinstance(d, dict):
            raise BodyEstimateError(f"{where}: expected a JSON object, got {type(d).__name__}")
        if d.get("format") != FORMAT:
            raise BodyEstimateError(f"{where}: format must be {FORMAT!r}, got {d.get('format')!r}")
        for key in ("image", "image_size", "camera", "people"):
            if key not in d:
                raise BodyEstimateError(f"{where}: missing field {key!r}")
        size = _numbers(f"{where}.image_size", d["image_size"], (2,))
        if min(size) < 1 or any(s != int(s) for s in size):
            raise BodyEstimateError(f"{where}.image_size: expected two positive integers")
        try:
            camera = Camera.from_dict(d["camera"])
        except (ValueError, TypeError, KeyError) as exc:
            raise BodyEstimateError(f"{where}.camera: {exc}") from exc
        if (camera.width, camera.height) != (int(size[0]), int(size[1])):
            raise BodyEstimateError(
                f"{where}.camera: size {camera.width}x{camera.height} differs from "
                f"image_size {int(size[0])}x{int(size[1])}"
            )
        if not isinstance(d["people"], list):
            raise BodyEstimateError(f"{where}.people: expected a list")
        people = tuple(
            PersonEstimate.from_dict(p, f"{where}.people[{i}]") for i, p in enumerate(d["people"])
        )
        ids = [p.id for p in people]
        if len(set(ids)) != len(ids):
            raise BodyEstimateError(f"{where}.people: person ids must be unique, got {ids}")
        return cls(str(d["image"]), (int(size[0]), int(size[1])), camera, people)

    @classmethod
    def load(cls, path: str | Path) -> BodyEstimates:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BodyEstimateError(f"{path}: not valid JSON ({exc})") from exc
        return cls.from_dict(data, str(path))
