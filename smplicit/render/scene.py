"""Scene description (meshes, lights, ground) and its translation into a Mitsuba scene.

Everything here is plain data until `build_mitsuba_scene`, which needs the mitsuba module
from `smplicit.render.variant.get_mitsuba` (never `import mitsuba` directly: see variant.py).
Meshes are built from numpy buffers with `mi.Mesh`; nothing is written to disk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from smplicit.geometry.camera import Camera


def _vec3(name: str, value: Any, lo: float | None = None, hi: float | None = None) -> tuple:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    if (lo is not None and arr.min() < lo) or (hi is not None and arr.max() > hi):
        raise ValueError(f"{name}: expected values in [{lo}, {hi}], got {arr.tolist()}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True, eq=False)
class RenderMesh:
    """One triangle mesh to render; its position in a mesh list is its index-pass label."""

    name: str
    """Label for debugging (need not be unique)."""
    vertices: np.ndarray
    """(V, 3) float32, world frame, metres."""
    faces: np.ndarray
    """(F, 3) int, vertex indices in [0, V); winding does not matter (two-sided shading)."""
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    """(3,) diffuse reflectance, linear RGB in [0, 1]."""
    smooth: bool = True
    """Shade with interpolated vertex normals (curved surfaces: garments, bodies); False for
    faceted solids such as boxes, where averaged corner normals would shade wrongly."""
    vertex_colors: np.ndarray | None = None
    """(V, 3) float32 diffuse reflectance per vertex, linear RGB in [0, 1], interpolated over
    each triangle (then ``color`` is unused); None: the flat ``color``."""

    def __post_init__(self) -> None:
        verts = np.ascontiguousarray(self.vertices, dtype=np.float32)
        if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) < 3:
            raise ValueError(f"RenderMesh '{self.name}': vertices must be (V>=3, 3), "
                             f"got {np.shape(self.vertices)}")
        if not np.all(np.isfinite(verts)):
            raise ValueError(f"RenderMesh '{self.name}': vertices contain non-finite values")
        faces = np.asarray(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ValueError(f"RenderMesh '{self.name}': faces must be (F>=1, 3), "
                             f"got {faces.shape}")
        if not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"RenderMesh '{self.name}': faces must be integers, "
                             f"got {faces.dtype}")
        if faces.min() < 0 or faces.max() >= len(verts):
            raise ValueError(f"RenderMesh '{self.name}': face indices must be in [0, "
                             f"{len(verts)}), got [{faces.min()}, {faces.max()}]")
        object.__setattr__(self, "vertices", verts)
        object.__setattr__(self, "faces", np.ascontiguousarray(faces, dtype=np.uint32))
        object.__setattr__(self, "color", _vec3(f"RenderMesh '{self.name}' color",
                                                self.color, 0.0, 1.0))
        if self.vertex_colors is not None:
            colors = np.ascontiguousarray(self.vertex_colors, dtype=np.float32)
            if colors.shape != verts.shape or not np.all(np.isfinite(colors)) or (
                    colors.size and (colors.min() < 0 or colors.max() > 1)):
                raise ValueError(f"RenderMesh '{self.name}': vertex_colors must be {verts.shape}"
                                 f" linear RGB in [0, 1], got {colors.shape}")
            object.__setattr__(self, "vertex_colors", colors)


@dataclass(frozen=True)
class PointLight:
    """Isotropic point light."""

    position: tuple[float, float, float]
    """(3,) world frame, metres."""
    intensity: tuple[float, float, float]
    """(3,) linear RGB radiant intensity, W/sr (irradiance at distance d is I / d^2)."""


@dataclass(frozen=True)
class DirectionalLight:
    """Light from infinitely far away (a sun)."""

    direction: tuple[float, float, float]
    """(3,) world frame, the direction the light travels (towards the scene)."""
    irradiance: tuple[float, float, float]
    """(3,) linear RGB irradiance on a surface facing the light, W/m^2."""


@dataclass(frozen=True)
class LightRig:
    """A constant environment plus a few point/directional lights."""

    env_radiance: tuple[float, float, float] = (0.3, 0.3, 0.3)
    """(3,) linear RGB radiance of the constant environment (sky) light."""
    lights: tuple[PointLight | DirectionalLight, ...] = ()
    """Extra lights."""


@dataclass(frozen=True)
class GroundPlane:
    """Square floor under the meshes, normal to ``up``; shaded but never labelled."""

    height: float | None = None
    """Height of the floor along ``up``, metres; None: the lowest mesh vertex."""
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """(3,) world direction of up (the floor's normal): world Y for native scenes; FrankMocap
    bodies live in a camera frame, whose y points down."""
    size: float = 20.0
    """Side length, metres, centred under the meshes."""
    color: tuple[float, float, float] = (0.55, 0.55, 0.55)
    """(3,) diffuse reflectance, linear RGB in [0, 1]."""


@dataclass(frozen=True)
class RenderSettings:
    """How ``render_rgb`` path-traces a scene: samples, seed, background, variant, bounces."""

    spp: int = 16
    """Samples per pixel (box filter: each pixel averages its own footprint)."""
    seed: int = 0
    """The sampler's seed."""
    background: tuple[float, float, float] | None = None
    """sRGB in [0, 1] shown where no surface (mesh or ground) is hit; None shows the
    environment light."""
    variant: str | None = None
    """Mitsuba variant; None: ``select_variant()``."""
    max_depth: int = 3
    """Longest light path of the ``path`` integrator: 3 is direct light plus one bounce."""

    def __post_init__(self) -> None:
        if int(self.spp) < 1:
            raise ValueError(f"spp: expected >= 1, got {self.spp}")
        object.__setattr__(self, "spp", int(self.spp))
        object.__setattr__(self, "seed", int(self.seed))
        if self.background is not None:
            bg = np.asarray(self.background, np.float64)
            if bg.shape != (3,) or bg.min() < 0 or bg.max() > 1:
                raise ValueError(f"background: expected 3 floats in [0, 1], got "
                                 f"{self.background!r}")


@dataclass(frozen=True)
class MeshBounds:
    """Axis-aligned bounds of a mesh list, world frame, metres."""

    lo: np.ndarray = field(repr=False)
    hi: np.ndarray = field(repr=False)

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def radius(self) -> float:
        return float(0.5 * np.linalg.norm(self.hi - self.lo)) or 1.0


def check_meshes(meshes: Any) -> list[RenderMesh]:
    meshes = list(meshes)
    bad = [i for i, m in enumerate(meshes) if not isinstance(m, RenderMesh)]
    if not meshes or bad:
        raise ValueError(f"expected a non-empty list of RenderMesh, got {len(meshes)} items "
                         f"(not RenderMesh at {bad})")
    return meshes


def merge_for_shading(meshes: list[RenderMesh]) -> list[RenderMesh]:
    """The same surfaces as at most two meshes (smooth, faceted), each colour carried per
    vertex: one Mitsuba mesh and one BSDF instead of one per layer, so that the scene is
    built and its kernel traced once (a demo image of 10 meshes in a fresh process: 1.6 ->
    1.25 s). Shading is unchanged (vertices are not shared between the meshes); labels are
    not kept, so index passes use the meshes as given."""
    out = []
    for smooth in (True, False):
        group = [m for m in meshes if m.smooth == smooth]
        if len(group) < 2:
            out.extend(group)
            continue
        starts = np.cumsum([0] + [len(m.vertices) for m in group[:-1]])
        colors = [m.vertex_colors if m.vertex_colors is not None
                  else np.broadcast_to(np.asarray(m.color, np.float32), m.vertices.shape)
                  for m in group]
        out.append(RenderMesh(
            "+".join(m.name for m in group), np.concatenate([m.vertices for m in group]),
            np.concatenate([m.faces.astype(np.int64) + s for m, s in zip(group, starts)]),
            smooth=smooth, vertex_colors=np.concatenate(colors)))
    return out


def mesh_bounds(meshes: list[RenderMesh]) -> MeshBounds:
    lo = np.min([m.vertices.min(0) for m in meshes], axis=0).astype(np.float64)
    hi = np.max([m.vertices.max(0) for m in meshes], axis=0).astype(np.float64)
    return MeshBounds(lo, hi)


# -- light setups -----------------------------------------------------------------------------
def _towards(camera: Camera | None, center: np.ndarray) -> np.ndarray:
    """Unit horizontal vector from `center` towards the camera ((0, 0, 1) without one)."""
    if camera is None:
        return np.array([0.0, 0.0, 1.0])
    d = camera.center - center
    d[1] = 0.0
    n = np.linalg.norm(d)
    return d / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])


def _dir(front: np.ndarray, azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector at `azimuth` (about world Y, from `front`) and `elevation` above it."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    side = np.cross(np.array([0.0, 1.0, 0.0]), front)
    horiz = math.cos(a) * front + math.sin(a) * side
    return math.cos(e) * horiz + math.sin(e) * np.array([0.0, 1.0, 0.0])


def studio_light_rig(bounds: MeshBounds, camera: Camera | None = None) -> LightRig:
    """Fixed light setup: soft sky, a sun from above the camera's left, a fill point light."""
    front = _towards(camera, bounds.center)
    sun = -_dir(front, -35.0, 50.0)
    fill_pos = bounds.center + 3.0 * bounds.radius * _dir(front, 60.0, 20.0)
    fill = 0.8 * (3.0 * bounds.radius) ** 2
    return LightRig((0.35, 0.35, 0.38), (
        DirectionalLight(tuple(sun), (2.2, 2.1, 2.0)),
        PointLight(tuple(fill_pos), (fill, fill, fill)),
    ))


def random_light_rig(seed: int, bounds: MeshBounds, camera: Camera | None = None) -> LightRig:
    """Random but reproducible setup for synthetic data: a sky of random tint and strength,
    one sun from the camera's half-space, and with probability 1/2 a point light."""
    rng = np.random.default_rng(seed)
    front = _towards(camera, bounds.center)
    tint = rng.uniform(0.85, 1.0, 3)
    lights: list[PointLight | DirectionalLight] = [DirectionalLight(
        tuple(-_dir(front, rng.uniform(-80, 80), rng.uniform(20, 75))),
        tuple(rng.uniform(1.2, 3.0) * tint))]
    if rng.random() < 0.5:
        dist = rng.uniform(2.0, 4.0) * bounds.radius
        pos = bounds.center + dist * _dir(front, rng.uniform(-120, 120), rng.uniform(0, 60))
        lights.append(PointLight(tuple(pos), tuple(rng.uniform(0.3, 1.2) * dist**2 * tint)))
    return LightRig(tuple(rng.uniform(0.15, 0.5) * tint[::-1]), tuple(lights))


# -- camera -> Mitsuba sensor -----------------------------------------------------------------
# Mitsuba's camera frame is x left, y up, z forward; OpenCV's is x right, y down, z forward.
_CV_TO_MI = np.diag([-1.0, -1.0, 1.0])


def sensor_dict(camera: Camera, spp: int, seed: int = 0, near_clip: float = 1e-3) -> dict:
    """Mitsuba `perspective` sensor equivalent to `camera` (a plain dict for mi.load_dict).

    to_world = [R^T diag(-1, -1, 1) | C] with C = -R^T t. Principal point: Mitsuba shifts
    the film sample by `principal_point_offset` in film fractions, so a pixel at u sees what a
    centred camera sees at u - (cx - W/2): offset_x = (W/2 - cx) / W (likewise y). Mitsuba
    has one field of view, so pixels must be square: fx == fy (relative 1e-4), else
    ValueError. A box reconstruction filter keeps each pixel's samples inside its footprint,
    so silhouettes agree with the exact index pass.
    """
    if abs(camera.fx - camera.fy) > 1e-4 * camera.fx:
        raise ValueError(f"Mitsuba rendering needs square pixels (fx == fy), got fx="
                         f"{camera.fx}, fy={camera.fy}; the index pass supports any fx, fy")
    to_world = np.eye(4)
    to_world[:3, :3] = camera.R_array.T @ _CV_TO_MI
    to_world[:3, 3] = camera.center
    return {
        "type": "perspective",
        "fov_axis": "x",
        "fov": math.degrees(2.0 * math.atan(0.5 * camera.width / camera.fx)),
        "principal_point_offset_x": (0.5 * camera.width - camera.cx) / camera.width,
        "principal_point_offset_y": (0.5 * camera.height - camera.cy) / camera.height,
        "near_clip": near_clip,
        "far_clip": 1e4,
        "to_world": to_world,
        "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
        "film": {"type": "hdrfilm", "width": camera.width, "height": camera.height,
                 "pixel_format": "rgba", "rfilter": {"type": "box"}},
    }


# -- Mitsuba objects --------------------------------------------------------------------------
_COLOR_ATTRIBUTE = "vertex_color"  # Mitsuba mesh attributes must be named vertex_* or face_*


def _rgb(value: tuple) -> dict:
    return {"type": "rgb", "value": list(value)}


def mitsuba_mesh(mi: ModuleType, mesh: RenderMesh, key: str, shade: bool = True) -> Any:
    """`mi.Mesh` from numpy buffers; with `shade`, a two-sided diffuse BSDF of the mesh's
    colour or its interpolated vertex colours (and vertex normals if `mesh.smooth`), else
    bare geometry for ray casting."""
    props = mi.Properties()
    colored = shade and mesh.vertex_colors is not None
    if shade:
        reflectance = ({"type": "mesh_attribute", "name": _COLOR_ATTRIBUTE} if colored
                       else _rgb(mesh.color))
        props["bsdf"] = mi.load_dict({"type": "twosided", "material": {
            "type": "diffuse", "reflectance": reflectance}})
    out = mi.Mesh(key, len(mesh.vertices), len(mesh.faces), props=props,
                  has_vertex_normals=shade and mesh.smooth)
    params = mi.traverse(out)
    if colored:  # attributes are added before the geometry is set, then traversed again
        out.add_attribute(_COLOR_ATTRIBUTE, 3,
                          type(params["vertex_positions"])(mesh.vertex_colors.ravel()))
        params = mi.traverse(out)
    params["vertex_positions"] = type(params["vertex_positions"])(mesh.vertices.ravel())
    params["faces"] = type(params["faces"])(mesh.faces.ravel())
    params.update()  # recomputes the bounding box and vertex normals
    return out


def _light_dict(light: PointLight | DirectionalLight) -> dict:
    if isinstance(light, PointLight):
        return {"type": "point", "position": list(light.position),
                "intensity": _rgb(light.intensity)}
    return {"type": "directional", "direction": list(light.direction),
            "irradiance": _rgb(light.irradiance)}


def ground_dict(ground: GroundPlane, meshes: list[RenderMesh]) -> dict:
    up = np.asarray(_vec3("ground up", ground.up))
    if np.linalg.norm(up) < 1e-9:
        raise ValueError("GroundPlane.up: a zero vector")
    up = up / np.linalg.norm(up)
    along = np.concatenate([np.asarray(m.vertices, np.float64) for m in meshes]) @ up
    height = float(along.min()) if ground.height is None else float(ground.height)
    center = mesh_bounds(meshes).center
    # rectangle: [-1, 1]^2 in local xy, normal +z; local z onto up, centred under the meshes
    x = np.cross(up, [0.0, 0.0, 1.0] if abs(up[2]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(up, x)
    to_world = np.eye(4)
    to_world[:3, :3] = 0.5 * ground.size * np.stack([x, y, up], axis=1)
    to_world[:3, 3] = center - (center @ up - height) * up
    return {"type": "rectangle", "to_world": to_world,
            "bsdf": {"type": "diffuse", "reflectance": _rgb(_vec3("ground color",
                                                                   ground.color, 0, 1))}}


def build_mitsuba_scene(
    mi: ModuleType,
    meshes: list[RenderMesh],
    camera: Camera | None = None,
    lights: LightRig | None = None,
    ground: GroundPlane | None = None,
    settings: RenderSettings | None = None,
) -> tuple[Any, list[Any]]:
    """Mitsuba scene of `meshes` (+ sensor, lights, ground where given); returns
    (scene, mesh shapes in the order of `meshes`). Without a camera or lights the scene is
    geometry only (for ray casting). `settings` gives the sensor's spp and seed and the
    integrator's max_depth; a background hides the emitters (render_rgb composites it)."""
    meshes = check_meshes(meshes)
    settings = settings or RenderSettings()
    shade = lights is not None
    shapes = [mitsuba_mesh(mi, m, f"mesh_{i:04d}", shade) for i, m in enumerate(meshes)]
    scene: dict[str, Any] = {"type": "scene"}
    scene.update({f"mesh_{i:04d}": s for i, s in enumerate(shapes)})
    to_transform = mi.ScalarTransform4f
    if camera is not None:
        sensor = sensor_dict(camera, settings.spp, settings.seed)
        sensor["to_world"] = to_transform(sensor["to_world"].tolist())
        scene["sensor"] = sensor
        scene["integrator"] = {"type": "path", "max_depth": settings.max_depth,
                               "hide_emitters": settings.background is not None}
    if lights is not None:
        scene["sky"] = {"type": "constant", "radiance": _rgb(lights.env_radiance)}
        scene.update({f"light_{i}": _light_dict(li) for i, li in enumerate(lights.lights)})
    if ground is not None:
        g = ground_dict(ground, meshes)
        g["to_world"] = to_transform(g["to_world"].tolist())
        scene["ground"] = g
    return mi.load_dict(scene), shapes
