"""The scenes of one benchmark condition, written as the pipeline's input.

``DIR/truth/`` is always a native folder with the ground truth (``gt/``); the pipeline reads
``DIR/input/`` (the same folder for native conditions, the original SMPLicit layout for
``frankmocap``). Corrupted conditions write the corrupted parse to ``truth/`` too (the
truth the scores use is the geometry in ``gt/``, never the parse).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

from smplicit.benchmark.suites import ConditionSpec, Suite, seed_block

__all__ = ["ConditionData", "generate_condition"]

log = logging.getLogger(__name__)


@dataclass
class ConditionData:
    """Where a condition's scenes are and which seeds made them."""

    truth: Path
    """Native folder with ``gt/``."""
    input: Path
    """The folder whose ``images/`` the pipeline runs on."""
    seeds: list[int] = field(default_factory=list)
    failed_seeds: list[dict] = field(default_factory=list)
    """{"seed", "error"} of the seeds whose scene could not be generated (skipped)."""
    corruption: dict[str, dict] = field(default_factory=dict)
    """image -> {"changed_fraction", "operations"} for corrupted conditions."""
    instance_maps: dict[str, str] = field(default_factory=dict)
    """image -> what its instance map became (``ConditionSpec.instance_variants``)."""


def generate_condition(suite: Suite, spec: ConditionSpec, root: Path, body,
                       max_images: int | None = None) -> ConditionData:
    """Generate ``spec``'s scenes (the first seeds of its block that generate) under
    ``root``; ``max_images`` caps their number (for timing a piece of a suite)."""
    from smplicit.synth.corrupt import corrupt_labels
    from smplicit.synth.scenes import generate_scene, write_scene

    wanted = spec.images if max_images is None else min(spec.images, max_images)
    truth = root / "truth"
    data = ConditionData(truth, truth if spec.layout == "native" else root / "input")
    for seed in seed_block(suite, spec.name):
        if len(data.seeds) == wanted:
            break
        name = f"{spec.name}_{seed}"
        scene_cfg = spec.scene
        if spec.small_every and len(data.seeds) % spec.small_every == spec.small_every - 1:
            scene_cfg = replace(scene_cfg, width=scene_cfg.width // 3,
                                height=scene_cfg.height // 3)
        try:
            scene = generate_scene(name, seed, scene_cfg, body)
        except Exception as exc:  # noqa: BLE001 -- a seed that cannot be built is listed
            log.warning("%s: seed %d cannot be generated: %s: %s", spec.name, seed,
                        type(exc).__name__, exc)
            data.failed_seeds.append({"seed": seed, "error": f"{type(exc).__name__}: {exc}"})
            continue
        if spec.corrupt:
            result = corrupt_labels(scene.cloth_segmentation, seed, scene.instance_segmentation)
            scene = replace(scene, cloth_segmentation=result.labels)
            data.corruption[name] = {"changed_fraction": result.changed_fraction,
                                     "operations": result.operations}
        write_scene(scene, truth, gt_meshes=False)
        data.seeds.append(seed)
    if len(data.seeds) < wanted:
        raise RuntimeError(f"{spec.name}: only {len(data.seeds)} of {wanted} scenes could be "
                           f"generated from seeds {seed_block(suite, spec.name)}")
    if spec.layout == "frankmocap":
        from smplicit.synth.original_layout import write_original_layout

        write_original_layout(truth, data.input, body, repeats=spec.repeats,
                              jpeg_quality=spec.jpeg_quality)
    elif spec.layout != "native":
        raise ValueError(f"{spec.name}: unknown layout {spec.layout!r} (native, frankmocap)")
    if spec.instance_variants:
        if data.input == data.truth:
            raise ValueError(f"{spec.name}: instance_variants needs a layout with its own input")
        for k, seed in enumerate(data.seeds):
            data.instance_maps[f"{spec.name}_{seed}"] = _instance_variant(
                data.input / "instance_segmentation" / f"{spec.name}_{seed}.png",
                INSTANCE_VARIANTS[k % len(INSTANCE_VARIANTS)])
    (root / "seeds.json").write_text(json.dumps(
        {"seeds": data.seeds, "failed_seeds": data.failed_seeds,
         "instance_maps": data.instance_maps}, indent=1))
    return data


INSTANCE_VARIANTS = ("as drawn", "binary", "merged", "none")
"""What the instance maps of ``ConditionSpec.instance_variants`` become, image by image."""


def _instance_variant(path: Path, variant: str) -> str:
    """Rewrite the instance map at ``path`` as ``variant``; returns what was written."""
    import numpy as np
    from PIL import Image

    from smplicit.formats.fileio import write_artifact

    if variant == "none":
        path.unlink()
        return "none"
    ids = np.asarray(Image.open(path))
    if variant == "binary":
        ids = np.where(ids > 0, 255, 0).astype(np.uint8)
    elif variant == "merged":
        present = sorted(set(np.unique(ids).tolist()) - {0})
        if len(present) < 2:
            return "as drawn (one person: nothing to merge)"
        # The two people whose pixels touch most, as a parser merges neighbours.
        a, b = max(((p, q) for i, p in enumerate(present) for q in present[i + 1:]),
                   key=lambda pq: _contact(ids, *pq))
        ids = np.where(ids == b, a, ids).astype(np.uint8)
        variant = f"merged {b} into {a}"
    write_artifact(path, "png", ids)
    return variant


def _contact(ids, a: int, b: int) -> int:
    """Pixels of ``a`` next to a pixel of ``b`` (4-neighbours)."""
    ma, mb = ids == a, ids == b
    return int((ma[:, 1:] & mb[:, :-1]).sum() + (ma[:, :-1] & mb[:, 1:]).sum()
               + (ma[1:] & mb[:-1]).sum() + (ma[:-1] & mb[1:]).sum())
