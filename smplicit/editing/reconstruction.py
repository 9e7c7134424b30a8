"""Reconstructions on disk and from codes: loading the meshing stage's (or an edit's) output,
a new scene dressed from garment codes, and saving an edited scene so it loads again."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from smplicit.body import BodyConfig
from smplicit.core.dressing import DressConfig, code_record
from smplicit.core.model import GarmentCode, GarmentModelConfig, SMPLicit
from smplicit.editing.layering import redress
from smplicit.editing.scene import PARAMETERS_FORMAT, EditPerson, EditScene, in_layer_order
from smplicit.formats.fileio import write_artifact
from smplicit.formats.layered import colors_from_npz, layered_from_npz, layered_to_npz
from smplicit.geometry.camera import Camera


def _meshing_folder(folder: Path) -> Path:
    for candidate in (folder / "mesh_layers", folder):
        if (candidate / "parameters.json").is_file():
            return candidate
    raise FileNotFoundError(f"{folder}: not a reconstruction (no mesh_layers/parameters.json; "
                            "give an image's output folder of the pipeline or of "
                            "smplicit.cli.edit)")


def _tensor(value: Any, shape: tuple[int, ...], where: str) -> torch.Tensor:
    arr = np.asarray(value, dtype=np.float64)
    if arr.size != int(np.prod(shape)) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: expected {int(np.prod(shape))} finite numbers, got shape "
                         f"{arr.shape}")
    return torch.tensor(arr.reshape(shape), dtype=torch.float32)


def load_reconstruction(folder: str | Path) -> EditScene:
    """The reconstruction in ``folder`` (an image's output folder, or its ``mesh_layers``)."""
    where = _meshing_folder(Path(folder))
    path = where / "parameters.json"
    params = json.loads(path.read_text())
    if params.get("format") != PARAMETERS_FORMAT:
        raise ValueError(f"{path}: expected format {PARAMETERS_FORMAT!r}, got "
                         f"{params.get('format')!r}")
    with np.load(where / "layered_meshes.npz") as data:
        arrays = {k: data[k] for k in data.files}
    layered, colors = layered_from_npz(arrays), colors_from_npz(arrays)
    meshing = params.get("meshing", {})
    # Files without "precision_resolved" recorded the resolved names under "precision": a
    # bfloat16 there was usually the fitting CPU's auto pick, which another CPU may emulate
    # 50x slower, so their edits mesh in this machine's auto.
    precision = meshing.get("precision", {}) if "precision_resolved" in meshing else {}
    dress = DressConfig(int(meshing.get("resolution", 128)),
                        float(meshing.get("clearance_mm", 3.0)),
                        int(meshing.get("smooth_iterations", 0)),
                        precision.get("band_dtype", "auto"),
                        precision.get("projection_grad_dtype", "auto"))
    people = {}
    for entry in params.get("people", []):
        pid = int(entry["id"])
        at = f"{path} person {pid}"
        shape = _tensor(entry["shape"], (1, len(entry["shape"])), f"{at} shape")
        garments = {g["class"]: {k: g.get(k) for k in ("class", "cluster", "z_cut", "z_style",
                                                       "offset")}
                    for g in entry.get("garments", []) if not g.get("empty")}
        layers = layered.get(pid, {})
        if "body" not in layers:
            raise ValueError(f"{where / 'layered_meshes.npz'}: no body layer for person {pid}")
        people[pid] = EditPerson(pid, shape, _tensor(entry["pose"], (1, 24, 3), f"{at} pose"),
                                 _tensor(entry["transl"], (1, 3), f"{at} transl"),
                                 {la: g for la, g in garments.items() if la in layers},
                                 in_layer_order(layers), dict(colors.get(pid, {})))
    return EditScene(params, people, dress, BodyConfig(**params.get("body", {})),
                     GarmentModelConfig(**meshing.get("garments", {})),
                     list(params.get("edits", [])))



NewPerson = tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, GarmentCode]]
"""shape (1, S), pose (1, 24, 3), transl (1, 3), layer -> code."""



def new_scene(model: SMPLicit, camera: Camera, people: list[NewPerson],
              dress: DressConfig | None = None,
              garment_config: GarmentModelConfig | None = None) -> EditScene:
    """A reconstruction made from codes rather than a fit: people ``(shape (1, S), pose
    (1, 24, 3), transl (1, 3), {layer: code})``, ids from 1, dressed as the pipeline does
    (without its outline step), seen through ``camera``."""
    dress = dress or DressConfig()
    garment_config = garment_config or GarmentModelConfig()
    if model.body.name == "smpl":
        raise ValueError("new_scene: SMPL scenes come from the pipeline (their body config "
                         "names the user's model file)")
    body_config = BodyConfig(model=model.body.name)
    params = {"format": PARAMETERS_FORMAT, "image": None, "camera": camera.to_dict(),
              "working_camera": camera.to_dict(), "body_model": model.body.name,
              "body": asdict(body_config),
              "meshing": {"resolution": dress.resolution, "clearance_mm": dress.clearance_mm,
                          "smooth_iterations": dress.smooth_iterations,
                          **dress.precision_record(),
                          "garments": asdict(garment_config)},
              "people": [], "empty_layers": []}
    scene = EditScene(params, {}, dress, body_config, garment_config)
    for pid, (shape, pose, transl, codes) in enumerate(people, start=1):
        person = EditPerson(pid, shape, pose, transl,
                            {la: code_record(code, la) for la, code in codes.items()}, {})
        redress(model, scene, person)
        scene.people[pid] = person
    return scene


def scene_parameters(scene: EditScene) -> dict[str, Any]:
    """The ``parameters`` json of the edited scene (the loaded one with the people replaced
    and the edits listed), so that the result can be edited again."""
    params = json.loads(json.dumps(scene.parameters))
    entries = {int(p["id"]): p for p in params.get("people", [])}
    people = []
    for pid, person in sorted(scene.people.items()):
        entry = entries.get(pid, {"id": pid})
        old = {g["class"]: g for g in entry.get("garments", [])}
        garments = []
        for layer, record in person.garments.items():
            verts, faces = person.layers[layer]
            kept = old.get(layer, {}) if record == {k: old.get(layer, {}).get(k)
                                                    for k in record} else {}
            garments.append({**kept, **record, "empty": False, "vertices": len(verts),
                             "faces": len(faces)})
        entry.update(shape=person.shape[0].tolist(), pose=person.pose[0].tolist(),
                     transl=person.transl[0].tolist(), garments=garments,
                     layers=list(person.layers), empty_layers=[])
        people.append(entry)
    params["people"] = people
    params["empty_layers"] = []
    params["edits"] = scene.history
    return params


def save_reconstruction(scene: EditScene, folder: str | Path) -> list[Path]:
    """Write ``folder/mesh_layers/{parameters.json, layered_meshes.npz}``: what
    ``load_reconstruction`` reads. Returns the paths written."""
    where = Path(folder) / "mesh_layers"
    paths = [where / "layered_meshes.npz", where / "parameters.json"]
    write_artifact(paths[0], "npz",
                   layered_to_npz({pid: p.layers for pid, p in scene.people.items()},
                                  {pid: p.colors for pid, p in scene.people.items()}))
    write_artifact(paths[1], "json", scene_parameters(scene))
    return paths

