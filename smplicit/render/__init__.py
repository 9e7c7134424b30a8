"""Rendering with Mitsuba 3 (RGB) and exact ray casting (index/depth pass).

`import mitsuba` only through `smplicit.render.variant.get_mitsuba` (see variant.py: an
unverified LLVM variant can abort the whole process).
"""

from smplicit.render.render import (
    IndexPass,
    pixel_rays,
    render_index,
    render_overlay,
    render_rgb,
    render_side_view,
    side_camera,
)
from smplicit.render.scene import (
    DirectionalLight,
    GroundPlane,
    LightRig,
    PointLight,
    RenderMesh,
    RenderSettings,
    random_light_rig,
    studio_light_rig,
)
from smplicit.render.variant import get_mitsuba, select_variant

__all__ = [
    "DirectionalLight", "GroundPlane", "IndexPass", "LightRig", "PointLight", "RenderMesh",
    "RenderSettings", "get_mitsuba", "pixel_rays", "random_light_rig", "render_index",
    "render_overlay", "render_rgb", "render_side_view", "select_variant", "side_camera",
    "studio_light_rig",
]
