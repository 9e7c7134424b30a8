"""Edit a reconstruction the pipeline (or an earlier edit) wrote, without refitting.

    python -m smplicit.cli.edit RECON_DIR --out DIR EDIT [EDIT ...] [--before] [--spp 8]

RECON_DIR is one image's output folder (``OUT/<image>``, which holds ``mesh_layers/``) or an
earlier edit's ``--out``. Edits are applied in the order given; P is a person id:

    --remove P:LAYER                 take a garment off (upper, coat, pants, skirt, hair, shoes)
    --add P:PROTOTYPE[@LAYER]        a prototype (t-shirt, long-pants, ...) on its layer
    --swap P:LAYER=PROTOTYPE         replace a garment by a prototype
    --swap P:LAYER=Q[:LAYER2]        ... by person Q's garment (on Q's LAYER2, default LAYER)
    --move P:LAYER:DIRECTION=AMOUNT  along a named direction: sleeve-length, length, ...
    --shape P:NAME=VALUE[,...]       body shape (Anny: gender, age, muscle, weight, height,
                                     proportions, in [0, 1]); the garments follow the body's
                                     surface (--remesh: meshed again from their codes)
    --pose P:POSE                    t, a, walk, or a file (.json with "pose", .npy/.npz):
                                     (24, 3) axis-angle; the person keeps their orientation

DIR gets ``mesh_layers/parameters.json`` and ``mesh_layers/layered_meshes.npz`` (so that DIR
can be edited again), ``person{P}.glb`` per person, ``render.png`` (Mitsuba, the image's
camera; ``--before``: ``before.png`` too) and ``edit.json``: each edit, its seconds and the
layers it changed, and for a re-posed or reshaped person how far garment vertices lie inside
the body.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from smplicit import editing
from smplicit.core.model import SMPLicit
from smplicit.editing import EditScene
from smplicit.formats.fileio import atomic_write_bytes, write_artifact
from smplicit.formats.layered import LAYER_COLORS

EDIT_KINDS = ("remove", "add", "swap", "move", "shape", "pose")


class _Append(argparse.Action):
    """Every edit option appends (kind, value) to one list, keeping the command's order."""

    def __call__(self, parser, namespace, values, option_string=None):
        namespace.edits = [*(getattr(namespace, "edits", None) or []), (self.dest, values)]


def _person(text: str, option: str) -> tuple[int, str]:
    pid, sep, rest = text.partition(":")
    if not sep or not pid.strip().isdigit() or not rest:
        raise ValueError(f"--{option} {text!r}: expected P:..., P a person id")
    return int(pid), rest


def load_pose(value: str) -> torch.Tensor:
    """(1, 24, 3) pose from a name (``smplicit.editing.outfit.POSES``) or a file."""
    from smplicit.editing.outfit import POSES, make_pose

    if value in POSES:
        return make_pose(value)
    path = Path(value)
    if not path.is_file():
        raise ValueError(f"--pose {value!r}: not a pose name ({', '.join(POSES)}) nor a file")
    if path.suffix == ".json":
        data = json.loads(path.read_text())
        data = data.get("pose") if isinstance(data, dict) else data
    elif path.suffix in (".npy", ".npz"):
        with np.load(path, allow_pickle=False) as loaded:
            data = loaded["pose"] if path.suffix == ".npz" else np.asarray(loaded)
    else:
        raise ValueError(f"{path}: a pose file is .json, .npy or .npz")
    arr = np.asarray(data, dtype=np.float64)
    if arr.size != 72 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: expected 24 x 3 finite axis-angle values, got shape "
                         f"{arr.shape}")
    return torch.tensor(arr.reshape(1, 24, 3), dtype=torch.float32)


def _shape(model: SMPLicit, person, text: str) -> torch.Tensor:
    from smplicit.editing.outfit import parse_shape

    names = list(getattr(model.body, "phenotype_names", ()))
    shape = person.shape.clone()
    given = parse_shape(text, model.body)  # checked; the average shape with those set
    for item in text.split(","):
        key = item.partition("=")[0].strip()
        if key:
            shape[0, names.index(key)] = given[0, names.index(key)]
    return shape


def apply_edit(model: SMPLicit, scene: EditScene, kind: str, value: str,
               remesh: bool = False) -> dict[str, Any]:
    """Apply one CLI edit; returns its record (what, whom, layers changed). ``remesh``: a
    shape edit meshes the garments again from their codes."""
    pid, rest = _person(value, kind)
    record: dict[str, Any] = {"edit": kind, "value": value, "person": pid}
    if kind == "remove":
        changed = editing.remove_garment(scene, pid, rest)
    elif kind == "add":
        name, _, layer = rest.partition("@")
        code = model.prototype(name)
        layer = layer or code.cluster
        if layer in scene.person(pid).layers:
            raise ValueError(f"--add {value!r}: person {pid} already wears a {layer} (use "
                             f"--swap {pid}:{layer}={name})")
        changed = editing.put_garment(model, scene, pid, layer,
                                      editing.code_record(code, layer))
    elif kind == "swap":
        layer, sep, source = rest.partition("=")
        if not sep or not source:
            raise ValueError(f"--swap {value!r}: expected P:LAYER=PROTOTYPE or P:LAYER=Q[:LAYER]")
        if layer not in scene.person(pid).layers:
            raise ValueError(f"--swap {value!r}: person {pid} has no {layer} (use --add)")
        qid, _, their = source.partition(":")
        if qid.isdigit():
            theirs = scene.person(int(qid)).garments.get(their or layer)
            if theirs is None:
                raise ValueError(f"--swap {value!r}: person {qid} has no {their or layer}")
            garment = {**theirs, "offset": None}
        else:
            garment = editing.code_record(model.prototype(source), layer)
        changed = editing.put_garment(model, scene, pid, layer, garment)
    elif kind == "move":
        layer, _, spec = rest.partition(":")
        name, sep, amount = spec.partition("=")
        try:
            step = float(amount)
        except ValueError:
            step = None
        if not sep or step is None:
            raise ValueError(f"--move {value!r}: expected P:LAYER:DIRECTION=AMOUNT")
        changed = editing.move_garment(model, scene, pid, layer, name, step)
    elif kind == "shape":
        changed = editing.reshape_person(model, scene, pid,
                                         _shape(model, scene.person(pid), rest), remesh)
    elif kind == "pose":
        changed = editing.repose_person(model, scene, pid, load_pose(rest))
    else:
        raise ValueError(f"unknown edit {kind!r}; edits: {EDIT_KINDS}")
    record["changed_layers"] = changed
    if kind in ("shape", "pose"):
        record["inside_body"] = editing.penetration(scene.person(pid))
    return record


# -- outputs -------------------------------------------------------------------------------------
def render_scene(scene: EditScene, spp: int = 8, clay: bool = False) -> np.ndarray:
    """(H, W, 3) uint8: every person's layers through the image's camera, on white, in their
    vertex colours where they have them (``clay``: never), else one flat colour per layer
    (``LAYER_COLORS``)."""
    from smplicit.render import RenderSettings, render_rgb
    from smplicit.render.colored import colored_scene_meshes

    layered = {pid: person.layers for pid, person in scene.people.items()}
    colors = {} if clay else {pid: person.colors for pid, person in scene.people.items()}
    meshes = colored_scene_meshes(layered, colors, LAYER_COLORS)
    return render_rgb(meshes, scene.camera, RenderSettings(spp=spp, background=(1.0, 1.0, 1.0)))


def _unedited_glb(recon: Path, pid: int) -> bytes | None:
    """The GLB the reconstruction already has for a person no edit touched."""
    for path in (recon / "mesh_layers" / "meshes.bundle" / f"person{pid}.glb",
                 recon / "meshes.bundle" / f"person{pid}.glb", recon / f"person{pid}.glb"):
        if path.is_file():
            return path.read_bytes()
    return None


def write_outputs(model: SMPLicit, scene: EditScene, out: Path, spp: int, clay: bool,
                  before: np.ndarray | None, recon: Path, touched: set[int]) -> dict[str, float]:
    """Everything the module doc lists (a person no edit touched keeps the reconstruction's
    own GLB); returns the seconds each part took."""
    from smplicit.gltf import glb_bytes, srgb_to_linear

    seconds = {}
    t0 = time.perf_counter()
    editing.save_reconstruction(scene, out)
    for pid, person in sorted(scene.people.items()):
        kept = None if pid in touched else _unedited_glb(recon, pid)
        if kept is not None:
            atomic_write_bytes(out / f"person{pid}.glb", kept)
            continue
        colors = {la: srgb_to_linear(c) for la, c in person.colors.items()}
        atomic_write_bytes(out / f"person{pid}.glb",
                           glb_bytes(person.layers, vertex_colors=colors or None,
                                     skin=editing.person_skin(model, person)))
    seconds["write"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    write_artifact(out / "render.png", "png", render_scene(scene, spp, clay))
    if before is not None:
        write_artifact(out / "before.png", "png", before)
    seconds["render"] = time.perf_counter() - t0
    return seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description="Edit a reconstruction (no refitting).", epilog=__doc__.split("\n\n")[1],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recon", type=Path, help="an image's output folder, or an edit's --out")
    ap.add_argument("--out", type=Path, required=True, help="folder for the edited result")
    for kind in EDIT_KINDS:
        ap.add_argument(f"--{kind}", dest=kind, action=_Append, metavar="SPEC", default=None)
    ap.add_argument("--before", action="store_true", help="also render the unedited scene")
    ap.add_argument("--remesh", action="store_true",
                    help="--shape meshes the garments again from their codes on the new body "
                         "(default: they follow the body's surface, keeping their fitted shape)")
    ap.add_argument("--spp", type=int, default=8, help="samples per pixel of the renders")
    ap.add_argument("--clay", action="store_true",
                    help="render one flat colour per layer, not the vertex colours")
    args = ap.parse_args(argv)
    edits = getattr(args, "edits", None) or []
    t_start = time.perf_counter()
    try:
        scene = editing.load_reconstruction(args.recon)
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    model = editing.scene_model(scene)
    before = render_scene(scene, args.spp, args.clay) if args.before else None
    records = []
    for kind, value in edits:
        t0 = time.perf_counter()
        try:
            record = apply_edit(model, scene, kind, value, args.remesh)
        except (ValueError, KeyError) as exc:
            message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            print(f"error: --{kind} {value}: {message}", file=sys.stderr)
            return 2
        record["seconds"] = round(time.perf_counter() - t0, 3)
        records.append(record)
        scene.history.append({k: v for k, v in record.items() if k != "inside_body"})
        print(f"  --{kind} {value}: changed {', '.join(record['changed_layers'])} "
              f"({record['seconds']:.2f} s)")
    seconds = write_outputs(model, scene, args.out, args.spp, args.clay, before, args.recon,
                            {r["person"] for r in records})
    report = {"format": "smplicit-edit/1", "source": str(args.recon), "edits": records,
              "seconds": {**{k: round(v, 3) for k, v in seconds.items()},
                          "total": round(time.perf_counter() - t_start, 3)}}
    write_artifact(args.out / "edit.json", "json", report)
    print(f"wrote {args.out} ({report['seconds']['total']:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
