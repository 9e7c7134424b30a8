"""Stage ``render_check``: re-render the fitted layers and score them against the input masks.

Every person's layers (``layered_meshes``, world frame) are ray cast with the image's camera
(``bodies["camera"]``): each pixel gets the person and layer of its nearest surface (exact
index pass, open3d). For person P and garment class c:

- *fit mask*: pixels whose nearest surface is P's layer of class c;
- *input mask*: the ``garment_masks`` mask of c restricted to P's pixels. The regions of c
  that mask dropped as too small (``garment_masks.dropped``) are left out of both masks:
  they say neither that c is there nor that it is not. P's pixels are the ones the
  ``person_masks`` stage gave P (``owned``), the pixels P's garments were fitted to: the
  instance matched to P's body, whatever its id, or the derived mask where none matched.
  A person with layers but no ``person_masks`` entry is scored where its re-rendered
  surfaces are nearest. Input pixels of c that nobody owns are counted in
  ``unassigned_input_pixels`` but enter no IoU.

IoU is computed for every (person, class) whose fit mask or input mask is non-empty. A class
in the input but not in the fit (no layer, or a layer hidden by other surfaces), or in the fit
but not in the input, scores 0. Scores under ``iou_threshold`` are flagged, with a reason.

Outputs:
- ``render_check`` (json, format ``smplicit-render-check/1``): per person its layers, per
  garment ``iou``, ``flagged``, ``reason``, pixel counts, the person's ``mean_iou``; the
  image's ``mean_iou`` (over all scored garments), ``num_garments``, ``num_flagged``,
  ``flags``, ``side_view`` and ``front_view`` (``rendered``, ``error``), and ``floor``:
  the shared floor's height along world up and each person's contact with it (their lowest
  body or shoe vertex; ``gap_mm`` > 0 floats above the floor the people share, < 0 sinks
  below it; ``smplicit.body.floor_contact``).
- ``overlay`` (png): the image with the re-rendered layers blended in, one colour per garment
  class (``stages.mesh_export.LAYER_COLORS``; the body in skin colour), and a dark line along
  each person's re-rendered outline.
- ``side_view`` (png): a Mitsuba RGB render of all layers from a camera turned by
  ``side_view_angle_deg`` about the vertical, standing on the shared floor, with a marker at
  each person's contact point (green within ``contact_tolerance_mm`` of the floor, red
  beyond: that person stands at a depth the others' feet contradict). If it raises (no
  usable Mitsuba, fx != fy, ...), the error goes into the json and a placeholder of the
  image's size is written instead; the stage does not fail for it. No people or no layers:
  empty results, the image as overlay, a placeholder side view.
- ``front_view`` (png): the same render through the image's camera, on white: the fit as the
  photo saw it. Both views use the layers' vertex colours where ``layered_meshes`` has them
  (``mesh_layers.color_source``, ``use_colors``), else one flat colour per layer (clay).
- debug, where the input folder holds the synthetic truth (``gt/NAME/index.json``, the
  optional item input ``ground_truth``): ``unseen_view`` (png), the true scene beside the fit
  seen through the image's camera and through it turned ``side_view_angle_deg`` about the
  vertical through the true people (``smplicit.benchmark.pictures``: a colour per layer group,
  a dark line between people), and ``unseen_view_scores`` (json, format
  ``smplicit-unseen-view/1``): those views' IoUs per person and layer group, as the held-out
  benchmark counts them without alignment (``smplicit.benchmark.unseen``; the truth is rebuilt
  with the default body model, the one ``smplicit.synth.scenes`` makes it with).
  What the input camera cannot see (a person's depth, hair behind the head, shoes) shows here.
  A truth that cannot be read gives its error in the json and a placeholder picture.
- ``thumbnail`` (jpeg): the overlay shrunk (area average) so that its longer side is
  ``thumbnail_size`` pixels, never enlarged: what the run report shows per image, so that a
  page of 50 images does not load 50 full-size PNGs.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline import Stage
from smplicit.benchmark.unseen import UNSEEN_VIEW_FORMAT, unseen_view
from smplicit.body import upright
from smplicit.body.floor_contact import FloorContact, floor_contacts
from smplicit.core.clusters import GARMENT_CLASSES
from smplicit.formats.label_maps import GarmentMasks
from smplicit.formats.layered import LayerColors, colors_from_npz
from smplicit.geometry.camera import Camera
from smplicit.render import (
    GroundPlane,
    RenderMesh,
    RenderSettings,
    render_index,
    render_overlay,
    render_rgb,
    render_side_view,
)
from smplicit.render.render import srgb_to_linear
from smplicit.render.shapes import sphere_mesh
from stages.mesh_export import LAYER_CLASS, LAYER_COLORS, LAYERS, Layered, layered_from_npz

__all__ = ["RENDER_CHECK_FORMAT", "STAGE", "FitLabels", "RenderCheckConfig", "check_fit",
           "contact_markers", "floor_report", "label_fit", "overlay_image",
           "placeholder_image", "run", "scene_floor", "scene_meshes", "thumbnail_image"]

log = logging.getLogger("stages.render_check")

RENDER_CHECK_FORMAT = "smplicit-render-check/1"
_PALETTE = np.array([LAYER_COLORS[layer] for layer in LAYERS], np.float64) / 255.0


@dataclass(frozen=True)
class RenderCheckConfig:
    """Configures the ``render_check`` stage."""

    iou_threshold: float = 0.5
    """Garments whose IoU with the input segmentation is under this are flagged."""
    side_view_angle_deg: float = 90.0
    """Side-view camera: the image's camera turned this much about the vertical, degrees."""
    rgb_spp: int = 8
    """Samples per pixel of the Mitsuba side- and front-view renders."""
    overlay_alpha: float = 0.55
    """Weight in [0, 1] of the layer colours blended over the image in the overlay."""
    use_colors: bool = True
    """Render the side and front views in the layers' vertex colours where the meshes have
    them (``mesh_layers.color_source``); False: clay, one flat colour per layer."""
    thumbnail_size: int = 256
    """Longer side of the ``thumbnail``, pixels: a report card shows it at this size, small
    enough that a page of 50 loads fast, large enough to see which garment went wrong."""
    contact_tolerance_mm: float = 30.0
    """A person's contact point further than this from the shared floor is drawn red in the
    side view (a sole's thickness and a bent knee stay within it)."""


@dataclass(frozen=True)
class FitLabels:
    """What the exact index pass says about each pixel (arrays (H, W))."""

    person: np.ndarray
    """int64 id of the person whose surface is nearest, -1 for background."""
    layer: np.ndarray
    """int8 index into ``LAYERS`` of that surface, -1 for background."""
    backend: str
    """The ray caster, or "none" when there was nothing to render."""


def scene_meshes(layered: Layered, colors: LayerColors | None = None
                 ) -> tuple[list[RenderMesh], list[tuple[int, str]]]:
    """One ``RenderMesh`` per non-empty layer (people by id, layers in ``LAYERS`` order),
    coloured by layer (linear RGB) or by its vertex colours where ``colors`` has them (sRGB
    uint8, ``smplicit.formats.layered.colors_from_npz``), and the (person id, layer) each comes
    from."""
    meshes, owners = [], []
    colors = colors or {}
    for person in sorted(layered):
        for layer in LAYERS:
            if layer not in layered[person]:
                continue
            vertices, faces = layered[person][layer]
            if len(vertices) < 3 or len(faces) == 0:
                continue  # nothing to see; reported as an empty layer
            flat = srgb_to_linear(np.asarray(LAYER_COLORS[layer], np.float64) / 255.0)
            given = colors.get(person, {}).get(layer)
            per_vertex = None if given is None else srgb_to_linear(given / 255.0)
            meshes.append(RenderMesh(f"p{person}/{layer}", vertices, faces, tuple(flat),
                                     vertex_colors=per_vertex))
            owners.append((person, layer))
    return meshes, owners


def label_fit(meshes: list[RenderMesh], owners: list[tuple[int, str]],
              camera: Camera) -> FitLabels:
    """Exact per-pixel (person, layer) of ``meshes`` (world frame) seen by ``camera``."""
    shape = (camera.height, camera.width)
    if not meshes:
        return FitLabels(np.full(shape, -1, np.int64), np.full(shape, -1, np.int8), "none")
    index = render_index(meshes, camera)
    person_of = np.array([p for p, _ in owners] + [-1], np.int64)  # index -1 -> background
    layer_of = np.array([LAYERS.index(layer) for _, layer in owners] + [-1], np.int8)
    return FitLabels(person_of[index.mesh_index], layer_of[index.mesh_index], index.backend)


def _garment_entry(fit: np.ndarray, given: np.ndarray, in_fit: bool,
                   threshold: float) -> dict[str, Any]:
    inter, union = int((fit & given).sum()), int((fit | given).sum())
    iou = inter / union if union else 0.0
    reason = None
    if not given.any():
        reason = "not in input"
    elif not fit.any():
        reason = "not visible in fit" if in_fit else "missing in fit"
    elif iou < threshold:
        reason = "iou below threshold"
    return {"iou": round(iou, 6), "flagged": iou < threshold, "reason": reason,
            "fit_pixels": int(fit.sum()), "input_pixels": int(given.sum()),
            "intersection": inter, "union": union, "in_fit": in_fit}


def _mean(values: list[float]) -> float | None:
    return round(float(np.mean(values)), 6) if values else None


def check_fit(labels: FitLabels, masks: GarmentMasks, regions: dict[int, np.ndarray],
              people: list[int], layered: Layered, iou_threshold: float,
              matched: dict[int, int] | None = None,
              instance_ids: list[int] | None = None) -> dict[str, Any]:
    """Per (person, garment class) IoU of the re-rendered fit against the input masks (see
    the module docstring); the ``render_check`` json without ``side_view``.

    labels: the index pass of the fit. masks: the input's garment masks, same (H, W).
    regions: person id -> (H, W) bool, the pixels that person's input masks are read in
    (``person_masks`` ``owned``); a person without one is read where ``labels`` puts it.
    people: the ids to score. matched: person id -> the instance id its region is (0:
    derived). instance_ids: the ids of the instance map, if there is one.
    """
    shape = labels.person.shape
    if masks.masks.shape[1:] != shape:
        raise ValueError(f"garment_masks are {masks.masks.shape[2]}x{masks.masks.shape[1]} "
                         f"pixels but the camera renders {shape[1]}x{shape[0]}")
    matched = matched or {}
    results, flags, all_ious = [], [], []
    scored = np.zeros(shape, bool)
    for person in people:
        region = regions.get(person)
        source = "person_masks" if region is not None else "rendered_fit"
        if region is None:
            region = labels.person == person
        elif region.shape != shape:
            raise ValueError(f"person_masks of person {person} are {region.shape[1]}x"
                             f"{region.shape[0]} pixels but the camera renders "
                             f"{shape[1]}x{shape[0]}")
        scored |= region
        layers = layered.get(person, {})
        mine = labels.person == person
        garments: dict[str, Any] = {}
        hidden = []
        for garment in GARMENT_CLASSES:
            layer_ids = [LAYERS.index(la) for la, c in LAYER_CLASS.items() if c == garment]
            ignored = masks.dropped[masks.classes.index(garment)]
            fit = mine & np.isin(labels.layer, layer_ids) & ~ignored
            given = masks.mask(garment) & region
            in_fit = any(LAYER_CLASS[la] == garment and len(f) for la, (_, f) in layers.items())
            if not (fit.any() or given.any()):
                if in_fit:
                    hidden.append(garment)
                continue
            entry = _garment_entry(fit, given, in_fit, iou_threshold)
            garments[garment] = entry
            all_ious.append(entry["iou"])
            if entry["flagged"]:
                flags.append({"person": person, "garment": garment, "iou": entry["iou"],
                              "reason": entry["reason"]})
        results.append({
            "id": person, "layers": [la for la in LAYERS if la in layers],
            "empty_layers": [la for la in LAYERS if la in layers and not len(layers[la][1])],
            "hidden_layers": hidden, "fit_pixels": int(mine.sum()),
            "region_pixels": int(region.sum()), "region_source": source,
            "matched_instance": matched.get(person), "garments": garments,
            "mean_iou": _mean([g["iou"] for g in garments.values()])})
    unassigned = {g: int((masks.mask(g) & ~scored).sum()) for g in GARMENT_CLASSES}
    taken = {matched.get(p) for p in people}
    return {
        "format": RENDER_CHECK_FORMAT, "image_size": [shape[1], shape[0]],
        "iou_threshold": iou_threshold, "index_backend": labels.backend,
        "person_source": "person_masks",
        "people": results, "mean_iou": _mean(all_ious), "num_garments": len(all_ious),
        "num_flagged": len(flags), "flags": flags,
        "unassigned_input_pixels": {g: n for g, n in unassigned.items() if n},
        "unmatched_instance_ids": [i for i in instance_ids or [] if i not in taken],
    }


def overlay_image(image: np.ndarray, labels: FitLabels, alpha: float) -> np.ndarray:
    """(H, W, 3) uint8: ``image`` with each layer's pixels blended towards its colour, and
    each re-rendered person's outline drawn dark."""
    out = render_overlay(image, labels.layer.astype(np.int64), _PALETTE, alpha)
    person = labels.person
    edge = np.zeros(person.shape, bool)
    for axis in (0, 1):  # a pixel whose right / lower neighbour belongs to someone else
        differs = np.diff(person, axis=axis) != 0
        lead = [slice(None)] * 2
        lead[axis] = slice(0, -1)
        edge[tuple(lead)] |= differs
        lead[axis] = slice(1, None)
        edge[tuple(lead)] |= differs
    edge &= person >= 0  # draw on the person's side of its outline
    width = max(1, round(min(person.shape) / 256))
    if width > 1:
        from scipy.ndimage import binary_dilation

        edge = binary_dilation(edge, iterations=width - 1) & (person >= 0)
    out[edge] = (20, 20, 20)
    return out


def placeholder_image(height: int, width: int, message: str) -> np.ndarray:
    """(H, W, 3) uint8 grey picture with a cross and ``message``: stands in for a render."""
    from PIL import Image, ImageDraw

    picture = Image.new("RGB", (width, height), (200, 200, 200))
    draw = ImageDraw.Draw(picture)
    draw.line([(0, 0), (width - 1, height - 1)], fill=(150, 150, 150))
    draw.line([(0, height - 1), (width - 1, 0)], fill=(150, 150, 150))
    draw.text((4, 4), message[: max(8, width // 6)], fill=(120, 0, 0))
    return np.array(picture)


def thumbnail_image(image: np.ndarray, size: int) -> np.ndarray:
    """(h, w, 3) uint8: ``image`` (H, W, 3) uint8 area-averaged down so that max(h, w) is
    ``size``; an image already that small is returned as it is."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"thumbnail_image expects a uint8 (H, W, 3) image, got {image.dtype} "
                         f"{tuple(image.shape)}")
    height, width = image.shape[:2]
    if max(height, width) <= size:
        return image
    from PIL import Image

    scale = size / max(height, width)
    frame = (max(1, round(width * scale)), max(1, round(height * scale)))
    return np.asarray(Image.fromarray(image).resize(frame, Image.Resampling.BOX))


def scene_up(bodies: dict[str, Any]) -> np.ndarray:
    """(3,) world up of a ``bodies`` artifact (``smplicit.body.upright.scene_up`` of its
    people's root orientations)."""
    return upright.scene_up([p["pose"][0] for p in bodies.get("people", []) if p.get("pose")])


def _picture(meshes: list[RenderMesh], camera: Camera, what: str, info: dict[str, Any],
             render) -> tuple[np.ndarray, dict[str, Any]]:
    """``render()`` of the layers, or a placeholder of the image's size (no layers, or the
    render raised: its error goes into ``info``, the check does not fail for it)."""
    if not meshes:
        info.update(rendered=False, error=None)
        return placeholder_image(camera.height, camera.width, "no layers"), info
    try:
        picture = render()
    except Exception as exc:  # noqa: BLE001 -- a failed picture must not fail the check
        log.warning("%s render failed: %s: %s", what, type(exc).__name__, exc)
        info.update(rendered=False, error=f"{type(exc).__name__}: {exc}")
        return placeholder_image(camera.height, camera.width, f"{what} failed"), info
    info.update(rendered=True, error=None)
    return picture, info


def scene_floor(layered: Layered, up: np.ndarray) -> tuple[float | None, list[FloorContact]]:
    """The shared floor along ``up`` and each person's contact with it: their lowest body or
    shoe vertex (``smplicit.body.floor_contact``)."""
    standing = {pid: np.concatenate([layers[k][0] for k in ("body", "shoes") if k in layers]
                                    or [np.zeros((0, 3))])
                for pid, layers in layered.items()}
    return floor_contacts(standing, up)


def floor_report(height: float | None, contacts: list[FloorContact], up: np.ndarray
                 ) -> dict[str, Any]:
    """The json ``floor`` entry: height (metres along ``up``), up, contacts per person."""
    return {"height_m": height, "up": [float(x) for x in up],
            "contacts": [{"person": c.person, "point": list(c.point),
                          "gap_mm": round(c.gap_mm, 1)} for c in contacts]}


def contact_markers(contacts: list[FloorContact], tolerance_mm: float,
                    radius: float = 0.025) -> list[RenderMesh]:
    """A small sphere at each contact point: green within ``tolerance_mm`` of the floor,
    red beyond (linear RGB)."""
    return [sphere_mesh(f"p{c.person}/contact", c.point, radius,
                        (0.05, 0.6, 0.1) if abs(c.gap_mm) <= tolerance_mm else (0.8, 0.02, 0.02),
                        rings=8, segments=16)
            for c in contacts]


def _side_view(meshes: list[RenderMesh], camera: Camera, cfg: RenderCheckConfig,
               up: np.ndarray, floor: float | None, contacts: list[FloorContact],
               ) -> tuple[np.ndarray, dict[str, Any]]:
    """Mitsuba RGB render of all layers from the side camera, on the shared floor, with
    each person's contact marker."""
    markers = contact_markers(contacts, cfg.contact_tolerance_mm)
    return _picture(meshes, camera, "side view",
                    {"angle_deg": cfg.side_view_angle_deg, "spp": cfg.rgb_spp},
                    lambda: render_side_view(meshes + markers, camera, cfg.side_view_angle_deg,
                                             RenderSettings(spp=cfg.rgb_spp,
                                                            background=(1.0, 1.0, 1.0)),
                                             ground=GroundPlane(height=floor, up=tuple(up))))


def render_front_view(meshes: list[RenderMesh], camera: Camera,
                      cfg: RenderCheckConfig) -> tuple[np.ndarray, dict[str, Any]]:
    """Mitsuba RGB render of all layers through the image's camera, on white."""
    return _picture(meshes, camera, "front view", {"spp": cfg.rgb_spp},
                    lambda: render_rgb(meshes, camera, RenderSettings(
                        spp=cfg.rgb_spp, background=(1.0, 1.0, 1.0))))


def _check_config(cfg: RenderCheckConfig) -> None:
    if not 0.0 <= cfg.iou_threshold <= 1.0:
        raise ValueError(f"render_check.iou_threshold: expected [0, 1], got {cfg.iou_threshold}")
    if not 0.0 <= cfg.overlay_alpha <= 1.0:
        raise ValueError(f"render_check.overlay_alpha: expected [0, 1], got {cfg.overlay_alpha}")
    if int(cfg.rgb_spp) < 1:
        raise ValueError(f"render_check.rgb_spp: expected >= 1, got {cfg.rgb_spp}")
    if not cfg.contact_tolerance_mm >= 0.0:
        raise ValueError(f"render_check.contact_tolerance_mm: expected >= 0, got "
                         f"{cfg.contact_tolerance_mm}")
    if int(cfg.thumbnail_size) < 1:
        raise ValueError(f"render_check.thumbnail_size: expected >= 1 pixel, got "
                         f"{cfg.thumbnail_size}")


def _camera(bodies: dict[str, Any], image: np.ndarray, frame: tuple[int, int]) -> Camera:
    """The camera the fit was posed in, in the masks' working ``frame`` (W, H)."""
    if bodies.get("camera") is None or bodies.get("registration_required"):
        raise ValueError("bodies has no camera (FrankMocap estimates need registration to the "
                         "image first); render_check needs the camera the fit was posed in")
    camera = Camera.from_dict(bodies["camera"])
    if (camera.height, camera.width) != image.shape[:2]:
        raise ValueError(f"the camera of bodies is {camera.width}x{camera.height} pixels but "
                         f"the image is {image.shape[1]}x{image.shape[0]}")
    return camera if frame == (camera.width, camera.height) else camera.resized(*frame)


def _to_frame(image: np.ndarray, frame: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 image resampled (area average) to ``frame`` (W, H)."""
    if image.shape[1::-1] == tuple(frame):
        return image
    from PIL import Image

    return np.asarray(Image.fromarray(image).resize(frame, Image.Resampling.BOX))


def _unseen_outputs(index: dict | None, layered: Layered, bodies: dict[str, Any],
                    angle_deg: float, size: tuple[int, int]) -> dict[str, Any]:
    """The debug outputs, made only with ``--debug`` (callables) and only where there is a
    truth; a truth that fails gives its error and a placeholder."""
    if index is None:
        return {}

    @functools.cache
    def made() -> tuple[np.ndarray, dict[str, Any]]:
        try:
            return unseen_view(index, layered, bodies, angle_deg)
        except Exception as exc:  # noqa: BLE001 -- a debug view never fails the stage
            log.warning("unseen view: %s: %s", type(exc).__name__, exc)
            return (placeholder_image(*size, "no unseen view (see unseen_view_scores)"),
                    {"format": UNSEEN_VIEW_FORMAT, "error": f"{type(exc).__name__}: {exc}"})

    return {"unseen_view": lambda: made()[0], "unseen_view_scores": lambda: made()[1]}


def run(inputs: dict[str, Any], cfg: RenderCheckConfig) -> dict[str, Any]:
    """inputs: ``image`` (H, W, 3) uint8, ``bodies`` (json), ``garment_masks`` and
    ``instances`` (npz of ``cloth_segmentation``), ``person_masks`` (npz of
    ``stages.person_masks``), ``layered_meshes`` (npz, see ``stages.mesh_export``),
    ``ground_truth`` (json, optional: a synthetic scene's truth, for the debug outputs)."""
    _check_config(cfg)
    masks = GarmentMasks.from_npz(inputs["garment_masks"])
    image = np.asarray(inputs["image"])
    camera = _camera(inputs["bodies"], image, masks.frame)
    image = _to_frame(image, masks.frame)  # the working frame (cloth_segmentation.max_side)
    instances = inputs["instances"]
    instance_ids = ([int(i) for i in np.asarray(instances["ids"]) if i > 0]
                    if bool(instances["present"]) else [])
    pm = inputs["person_masks"]
    ids = [int(i) for i in np.asarray(pm["ids"])]
    regions = {pid: np.asarray(pm["owned"][k], bool) for k, pid in enumerate(ids)}
    matched = {pid: int(pm["matched_instance"][k]) for k, pid in enumerate(ids)}
    layered = layered_from_npz(inputs["layered_meshes"])
    colors = colors_from_npz(inputs["layered_meshes"]) if cfg.use_colors else None
    people = sorted({int(p["id"]) for p in inputs["bodies"].get("people", [])} | set(layered))
    meshes, owners = scene_meshes(layered, colors)
    labels = label_fit(meshes, owners, camera)
    report = check_fit(labels, masks, regions, people, layered, cfg.iou_threshold, matched,
                       instance_ids)
    up = scene_up(inputs["bodies"])
    floor, contacts = scene_floor(layered, up)
    report["floor"] = floor_report(floor, contacts, up)
    side, report["side_view"] = _side_view(meshes, camera, cfg, up, floor, contacts)
    front, report["front_view"] = render_front_view(meshes, camera, cfg)
    report["front_view"]["vertex_colors"] = bool(colors)
    overlay = overlay_image(image, labels, cfg.overlay_alpha)
    unseen = _unseen_outputs(inputs.get("ground_truth"), layered, inputs["bodies"],
                             cfg.side_view_angle_deg, image.shape[:2])
    return {"render_check": report, "overlay": overlay, "side_view": side, "front_view": front,
            "thumbnail": thumbnail_image(overlay, int(cfg.thumbnail_size)), **unseen}


STAGE = Stage(
    # 2: small dropped regions left out of the IoU; 3: people's pixels from person_masks;
    # 4: thumbnail; 5: vertex colours, front view; 6: floor contacts; 7: the synthetic truth
    name="render_check", version="7",
    inputs=("image", "bodies", "garment_masks", "instances", "person_masks", "layered_meshes",
            "ground_truth"),
    outputs={"render_check": "json", "overlay": "png", "side_view": "png",
             "front_view": "png", "thumbnail": "jpeg"},
    debug_outputs={"unseen_view": "png", "unseen_view_scores": "json"},
    config_cls=RenderCheckConfig, run=run,
    description="re-render the fitted layers; IoU per person and garment vs the input masks",
)
