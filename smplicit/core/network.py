"""SMPLicit garment decoder: the official architecture with the official state_dict names.

The decoder maps a garment code (z_cut, z_style) and the literal body-aware encoding of a
query point, P_beta(p) = concat_k [p - v_k] over K body cluster vertices, to an unsigned
distance from the garment surface. Layer names, shapes and parameter names are exactly those
of the official ``SMPLicit/network.py``, so an official checkpoint loads with
``load_state_dict(strict=True)``:

    fc0_cloth  Linear(n_z_style, 128)       fc0  Conv1d(128 + 256 + n_z_cut, 312, 1)
    fc1_cloth  Linear(128, 128)             fc1  Conv1d(312, 312, 1)
    fc0_query  Conv1d(3K, 128, 1)           fc2  Conv1d(312, 256, 1)
    fc1_query  Conv1d(128, 256, 1)          fc3  Conv1d(256, 128, 1)
                                            fc4  Conv1d(128, 1, 1)

each weight-normalised (``<layer>.weight_g``, ``<layer>.weight_v``, ``<layer>.bias``), ReLU
after every layer except fc4, and fc0 fed ``concat[style features, point features, z_cut]``.

Two interface differences from the official code, both deliberate: ``forward`` takes the
query channels-first ``(B, 3K, N)`` and returns ``(B, 1, N)`` (the official one takes
``(B, N, 3K)`` and squeezes to ``(B, N)``); the weights are interchangeable.

Fast evaluation (the encoding folded into fc0_query) lives in ``smplicit.core.udf_eval``; this
module is the literal reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# --- Units -------------------------------------------------------------------------------
# The official decoder predicts distance in decimetres: 0.1 network units = 10 mm, the
# truncation distance used for training. Convert with these, never with a bare 10.
UDF_UNITS_PER_METRE = 10.0
"""Network output units per metre (output = 10 * distance in metres)."""
UDF_CUTOFF = 0.1
"""Truncation distance of the training targets, in network units (= 10 mm)."""
UDF_CUTOFF_METRES = UDF_CUTOFF / UDF_UNITS_PER_METRE
"""Truncation distance of the training targets, in metres (0.01)."""

STYLE_FEATURES = 128
"""Width of the style branch (fc0_cloth, fc1_cloth) output."""
POINT_FEATURES_0 = 128
"""Width of fc0_query's output."""
POINT_FEATURES = 256
"""Width of the point branch (fc1_query) output."""
TRUNK_WIDTHS = (312, 312, 256, 128)
"""Output widths of fc0..fc3; fc4 maps the last to one distance."""


@dataclass(frozen=True)
class DecoderConfig:
    """Sizes of one garment decoder; the official presets are ``DecoderConfig.preset(name)``."""

    n_z_cut: int
    """Length of the cut (geometry) code z_cut; 0 for shoes."""
    n_z_style: int
    """Length of the style code z_style."""
    num_clusters: int
    """K, the number of body cluster vertices in P_beta (input channels of fc0_query = 3K)."""

    def __post_init__(self) -> None:
        if self.n_z_cut < 0 or self.n_z_style < 1 or self.num_clusters < 1:
            raise ValueError(
                f"DecoderConfig needs n_z_cut >= 0, n_z_style >= 1, num_clusters >= 1; got {self}"
            )

    @property
    def query_channels(self) -> int:
        """3K, the width of the literal encoding P_beta."""
        return 3 * self.num_clusters

    @staticmethod
    def preset(name: str) -> DecoderConfig:
        """Official sizes for garment cluster ``name`` (upper, pants, skirt, hair, shoes)."""
        try:
            return DECODER_PRESETS[name]
        except KeyError:
            raise ValueError(
                f"unknown garment cluster {name!r}; expected one of {sorted(DECODER_PRESETS)}"
            ) from None


DECODER_PRESETS: dict[str, DecoderConfig] = {
    "upper": DecoderConfig(n_z_cut=6, n_z_style=12, num_clusters=500),
    "pants": DecoderConfig(n_z_cut=6, n_z_style=12, num_clusters=500),
    "skirt": DecoderConfig(n_z_cut=6, n_z_style=12, num_clusters=500),
    "hair": DecoderConfig(n_z_cut=6, n_z_style=12, num_clusters=500),
    "shoes": DecoderConfig(n_z_cut=0, n_z_style=4, num_clusters=100),
}


# --- Weight normalisation ----------------------------------------------------------------


def weight_norm_weight(weight_g: Tensor, weight_v: Tensor) -> Tensor:
    """Effective weight ``g * v / ||v||``, the norm over all dims but 0 (old weight_norm, dim=0).

    weight_g (out, 1, ...) and weight_v (out, ...) float32 -> (out, ...) like weight_v.
    """
    norm = torch.linalg.vector_norm(weight_v, dim=tuple(range(1, weight_v.ndim)), keepdim=True)
    return weight_v * (weight_g / norm)


class _WeightNormLayer(nn.Module):
    """Parameters ``weight_g``, ``weight_v``, ``bias`` as ``torch.nn.utils.weight_norm`` names them.

    Implemented here rather than with ``torch.nn.utils.weight_norm`` (deprecated) or
    ``parametrizations.weight_norm`` (whose state_dict keys differ from official checkpoints).
    """

    def __init__(self, layer: nn.Linear | nn.Conv1d) -> None:
        super().__init__()
        weight = layer.weight.detach()
        norm = torch.linalg.vector_norm(weight, dim=tuple(range(1, weight.ndim)), keepdim=True)
        self.weight_g = nn.Parameter(norm.clone())
        self.weight_v = nn.Parameter(weight.clone())
        self.bias = nn.Parameter(layer.bias.detach().clone())

    def weight(self) -> Tensor:
        """The effective (normalised) weight, same shape as ``weight_v``."""
        return weight_norm_weight(self.weight_g, self.weight_v)

    @property
    def in_features(self) -> int:
        return self.weight_v.shape[1]

    @property
    def out_features(self) -> int:
        return self.weight_v.shape[0]


class WeightNormLinear(_WeightNormLayer):
    """Weight-normalised ``nn.Linear(in, out)``: weight_g (out, 1), weight_v (out, in)."""

    def __init__(self, in_features: int, out_features: int) -> None:
        super().__init__(nn.Linear(in_features, out_features))

    def forward(self, x: Tensor) -> Tensor:
        """x (..., in) -> (..., out)."""
        return F.linear(x, self.weight(), self.bias)


class WeightNormConv1x1(_WeightNormLayer):
    """Weight-normalised ``nn.Conv1d(in, out, 1)``: weight_g (out, 1, 1), weight_v (out, in, 1)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(nn.Conv1d(in_channels, out_channels, kernel_size=1))

    def forward(self, x: Tensor) -> Tensor:
        """x (B, in, N) -> (B, out, N)."""
        return F.conv1d(x, self.weight(), self.bias)


# --- Encoding and decoder ----------------------------------------------------------------


def encode_points_literal(points: Tensor, cluster_verts: Tensor) -> Tensor:
    """Literal body-aware encoding P_beta(p) = concat_k [p - v_k], channels first.

    points (B, N, 3) float32, canonical frame, metres.
    cluster_verts (B, K, 3) float32, canonical frame, metres.
    Returns (B, 3K, N): channel 3k + c is coordinate c (x, y, z) of p - v_k, the official
    layout. Materialises B * 3K * N floats: reference use and small N only.
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, N, 3); got {tuple(points.shape)}")
    if cluster_verts.ndim != 3 or cluster_verts.shape[-1] != 3:
        raise ValueError(f"cluster_verts must be (B, K, 3); got {tuple(cluster_verts.shape)}")
    if cluster_verts.shape[0] != points.shape[0]:
        raise ValueError(
            f"batch mismatch: points {tuple(points.shape)}, cluster_verts "
            f"{tuple(cluster_verts.shape)}"
        )
    b, n, _ = points.shape
    k = cluster_verts.shape[1]
    offsets = points[:, :, None, :] - cluster_verts[:, None, :, :]  # (B, N, K, 3)
    return offsets.reshape(b, n, 3 * k).transpose(1, 2)  # (B, 3K, N)


class GarmentDecoder(nn.Module):
    """The official SMPLicit decoder network (``SMPLicit.network.Network``), literal form."""

    def __init__(self, cfg: DecoderConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.fc0_cloth = WeightNormLinear(cfg.n_z_style, STYLE_FEATURES)
        self.fc1_cloth = WeightNormLinear(STYLE_FEATURES, STYLE_FEATURES)
        self.fc0_query = WeightNormConv1x1(cfg.query_channels, POINT_FEATURES_0)
        self.fc1_query = WeightNormConv1x1(POINT_FEATURES_0, POINT_FEATURES)
        w0, w1, w2, w3 = TRUNK_WIDTHS
        self.fc0 = WeightNormConv1x1(STYLE_FEATURES + POINT_FEATURES + cfg.n_z_cut, w0)
        self.fc1 = WeightNormConv1x1(w0, w1)
        self.fc2 = WeightNormConv1x1(w1, w2)
        self.fc3 = WeightNormConv1x1(w2, w3)
        self.fc4 = WeightNormConv1x1(w3, 1)

    def trunk_layers(self) -> tuple[WeightNormConv1x1, ...]:
        """fc1..fc4, the layers after the concatenation point (fc0)."""
        return (self.fc1, self.fc2, self.fc3, self.fc4)

    def style_features(self, z_style: Tensor) -> Tensor:
        """Style branch: z_style (B, n_z_style) -> (B, 128), after both ReLUs."""
        return F.relu(self.fc1_cloth(F.relu(self.fc0_cloth(z_style))))

    def check_codes(self, z_cut: Tensor | None, z_style: Tensor) -> Tensor:
        """Validate the code shapes; returns z_cut, (B, 0) when n_z_cut = 0 and None is given."""
        cfg = self.cfg
        if z_style.ndim != 2 or z_style.shape[1] != cfg.n_z_style:
            raise ValueError(f"z_style must be (B, {cfg.n_z_style}); got {tuple(z_style.shape)}")
        if z_cut is None:
            if cfg.n_z_cut != 0:
                raise ValueError(f"z_cut (B, {cfg.n_z_cut}) is required; got None")
            z_cut = z_style.new_zeros(z_style.shape[0], 0)
        if z_cut.shape != (z_style.shape[0], cfg.n_z_cut):
            raise ValueError(
                f"z_cut must be ({z_style.shape[0]}, {cfg.n_z_cut}); got {tuple(z_cut.shape)}"
            )
        return z_cut

    def forward(self, z_cut: Tensor | None, z_style: Tensor, query: Tensor) -> Tensor:
        """Unsigned distance in network units (``UDF_UNITS_PER_METRE`` per metre).

        z_cut (B, n_z_cut) float32 (None allowed when n_z_cut = 0).
        z_style (B, n_z_style) float32.
        query (B, 3K, N) float32, the literal encoding ``encode_points_literal``.
        Returns (B, 1, N) float32.
        """
        z_cut = self.check_codes(z_cut, z_style)
        b = z_style.shape[0]
        if query.ndim != 3 or query.shape[:2] != (b, self.cfg.query_channels):
            raise ValueError(
                f"query must be ({b}, {self.cfg.query_channels}, N); got {tuple(query.shape)}"
            )
        n = query.shape[2]
        x_cloth = self.style_features(z_style)  # (B, 128)
        x_point = F.relu(self.fc1_query(F.relu(self.fc0_query(query))))  # (B, 256, N)
        x = torch.cat(
            (x_cloth[:, :, None].expand(b, -1, n), x_point, z_cut[:, :, None].expand(b, -1, n)),
            dim=1,
        )  # (B, 128 + 256 + n_z_cut, N)
        x = F.relu(self.fc0(x))
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        x = F.relu(self.fc3(x))
        return self.fc4(x)  # (B, 1, N)


def official_state_dict_shapes(cfg: DecoderConfig) -> dict[str, tuple[int, ...]]:
    """The state_dict keys and shapes of the official checkpoint for ``cfg``."""
    k3 = cfg.query_channels
    w0, w1, w2, w3 = TRUNK_WIDTHS
    linear = {
        "fc0_cloth": (STYLE_FEATURES, cfg.n_z_style),
        "fc1_cloth": (STYLE_FEATURES, STYLE_FEATURES),
    }
    conv = {
        "fc0_query": (POINT_FEATURES_0, k3),
        "fc1_query": (POINT_FEATURES, POINT_FEATURES_0),
        "fc0": (w0, STYLE_FEATURES + POINT_FEATURES + cfg.n_z_cut),
        "fc1": (w1, w0),
        "fc2": (w2, w1),
        "fc3": (w3, w2),
        "fc4": (1, w3),
    }
    shapes: dict[str, tuple[int, ...]] = {}
    for name, (out, inp) in linear.items():
        shapes |= {f"{name}.weight_g": (out, 1), f"{name}.weight_v": (out, inp)}
        shapes[f"{name}.bias"] = (out,)
    for name, (out, inp) in conv.items():
        shapes |= {f"{name}.weight_g": (out, 1, 1), f"{name}.weight_v": (out, inp, 1)}
        shapes[f"{name}.bias"] = (out,)
    return shapes
