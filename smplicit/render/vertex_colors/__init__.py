"""Per-vertex colours of the layered meshes, sampled from the input photo.

For every layer of every person in one image (``layered``: ``{person id: {layer: (vertices
(V, 3) float32 world metres, faces (F, 3) int)}}``, the ``layered_meshes`` format of
``stages.mesh_export``), each vertex that the camera sees takes the colour of the image
where it projects; the others are filled from the visible ones along the mesh.

1. *Visible* = in front of the camera and inside the image, facing it (``backface``), and
   not hidden by any surface of any layer of any person in the image:
   - ``visibility="zbuffer"`` (default): one exact index/depth pass of all layers
     (``render_index``, a ray through each pixel centre); a vertex is visible when its pixel
     and every pixel within ``edge_erosion_px`` (a square) shows its own layer, at the
     vertex's depth (``depth_tolerance_m`` plus half a pixel's depth change
     along the surface's slope; this only rejects folds of the same mesh in front of it).
   - ``visibility="raycast"``: one ray from the camera centre to each vertex; hidden when it
     hits anything more than ``depth_tolerance_m`` before the vertex (the literal reference;
     its silhouette erosion still takes the index pass).
   With a parse ``label_map``, a visible vertex whose pixel is not labelled as its layer's
   class (``layer_labels``; eroded by ``edge_erosion_px`` too) counts as hidden: a fit a few
   pixels off would otherwise paint skin onto a sleeve.
2. *Sampling*: per-channel median of ``(2 footprint_px + 1)^2`` bilinear taps spaced one
   camera pixel apart around the projected point (``footprint_px = 0``: one bilinear tap).
   Keep ``footprint_px < edge_erosion_px``: the median then outvotes the taps that reach
   the mixed pixels along the region's edge.
3. *Fill*: each hidden vertex takes the colour of its nearest visible vertex along the mesh
   (multi-source Dijkstra over edge lengths), then ``smooth_iterations`` rounds of
   neighbour averaging smooth the hidden vertices (visible ones stay as sampled). A layer
   with fewer than ``min_visible_vertices`` visible vertices gets the median image colour of
   its class's labelled pixels of its person, else ``default_color``; the body is then left
   uncoloured (absent from ``colors``). ``records`` says which happened, per layer.

Image size: the image may be the camera's size, or a uniform scale of it (the pipeline
works at a capped resolution): a point at camera pixel (u, v) is read at (u * sx, v * sy),
sx = image width / camera width (pixel edges scale, as ``Camera.resized``). The label map
and the person regions must be the camera's size or the image's.

Colours are sRGB uint8; medians, bilinear taps and averages are taken on sRGB values.
Everything is deterministic (numpy, scipy, open3d ray casting). Not differentiable.
"""

from smplicit.render.vertex_colors.coloring import sample_vertex_colors
from smplicit.render.vertex_colors.config import (
    BACKFACE_RULES,
    BODY_LAYER,
    COLOR_LAYERS,
    FILL_METHODS,
    VISIBILITY_METHODS,
    LayerColorRecord,
    VertexColorConfig,
    VertexColoring,
)
from smplicit.render.vertex_colors.inputs import layer_label_ids
from smplicit.render.vertex_colors.sampling import fill_hidden, sample_image
from smplicit.render.vertex_colors.visibility import visible_vertices

__all__ = [
    "BACKFACE_RULES", "BODY_LAYER", "COLOR_LAYERS", "FILL_METHODS", "VISIBILITY_METHODS",
    "LayerColorRecord", "VertexColorConfig", "VertexColoring", "fill_hidden",
    "layer_label_ids", "sample_image", "sample_vertex_colors", "visible_vertices",
]
