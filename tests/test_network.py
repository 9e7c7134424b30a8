"""SMPLicit decoder: official names and shapes, literal vs folded evaluation (values, grads)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import pytest
import torch
import torch.nn.functional as F
from conftest import assert_close
from torch import nn

from smplicit.core.network import (
    DECODER_PRESETS,
    UDF_CUTOFF,
    UDF_CUTOFF_METRES,
    UDF_UNITS_PER_METRE,
    DecoderConfig,
    GarmentDecoder,
    encode_points_literal,
    official_state_dict_shapes,
)
from smplicit.core.udf_eval import FoldedDecoder, udf_literal

UPPER_BOX = ((-0.8, -0.4, -0.3), (0.8, 0.6, 0.3))  # official upper-body box, metres


@dataclass(frozen=True)
class DecoderCase:
    """A random-weight decoder with random codes, cluster vertices and query points."""

    net: GarmentDecoder
    cluster_verts: torch.Tensor  # (B, K, 3) float32, canonical frame, metres
    z_cut: torch.Tensor  # (B, n_z_cut)
    z_style: torch.Tensor  # (B, n_z_style)
    points: torch.Tensor  # (B, N, 3) float32, canonical frame, metres


def make_case(cfg: DecoderConfig, batch: int, n_points: int, seed: int) -> DecoderCase:
    """Random weights, cluster vertices on a body-sized ellipsoid, points uniform in the
    upper-body box; also used by benchmarks/bench_udf.py.

    The default init gives a near-constant output; He-scaled row norms (g = sqrt 2) and
    random biases make it vary over points, as a trained decoder's does."""
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = GarmentDecoder(cfg)
    with torch.no_grad():
        for name, p in net.named_parameters():
            if name.endswith("weight_g"):
                p.fill_(2.0**0.5)
            elif name.endswith("bias"):
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))
    dirs = F.normalize(torch.randn(batch, cfg.num_clusters, 3, generator=gen), dim=-1)
    cluster_verts = dirs * torch.tensor([0.35, 0.6, 0.15])  # (B, K, 3)
    lo, hi = (torch.tensor(b) for b in UPPER_BOX)
    points = lo + (hi - lo) * torch.rand(batch, n_points, 3, generator=gen)
    z_cut = torch.randn(batch, cfg.n_z_cut, generator=gen)
    z_style = torch.randn(batch, cfg.n_z_style, generator=gen)
    return DecoderCase(net, cluster_verts, z_cut, z_style, points)


# --- Official names, shapes, units -------------------------------------------------------

# fmt: off
UPPER_SHAPES = {  # n_z_cut 6, n_z_style 12, K 500, written out from the official network.py
    "fc0_cloth.weight_g": (128, 1), "fc0_cloth.weight_v": (128, 12), "fc0_cloth.bias": (128,),
    "fc1_cloth.weight_g": (128, 1), "fc1_cloth.weight_v": (128, 128), "fc1_cloth.bias": (128,),
    "fc0_query.weight_g": (128, 1, 1), "fc0_query.weight_v": (128, 1500, 1),
    "fc0_query.bias": (128,),
    "fc1_query.weight_g": (256, 1, 1), "fc1_query.weight_v": (256, 128, 1),
    "fc1_query.bias": (256,),
    "fc0.weight_g": (312, 1, 1), "fc0.weight_v": (312, 390, 1), "fc0.bias": (312,),
    "fc1.weight_g": (312, 1, 1), "fc1.weight_v": (312, 312, 1), "fc1.bias": (312,),
    "fc2.weight_g": (256, 1, 1), "fc2.weight_v": (256, 312, 1), "fc2.bias": (256,),
    "fc3.weight_g": (128, 1, 1), "fc3.weight_v": (128, 256, 1), "fc3.bias": (128,),
    "fc4.weight_g": (1, 1, 1), "fc4.weight_v": (1, 128, 1), "fc4.bias": (1,),
}
# fmt: on
SHOES_SHAPES = UPPER_SHAPES | {  # n_z_cut 0, n_z_style 4, K 100
    "fc0_cloth.weight_v": (128, 4),
    "fc0_query.weight_v": (128, 300, 1),
    "fc0.weight_v": (312, 384, 1),
}


def test_presets_are_official():
    assert DecoderConfig.preset("upper") == DecoderConfig(6, 12, 500)
    for name in ("pants", "skirt", "hair"):
        assert DECODER_PRESETS[name] == DecoderConfig(6, 12, 500)
    assert DecoderConfig.preset("shoes") == DecoderConfig(n_z_cut=0, n_z_style=4, num_clusters=100)
    with pytest.raises(ValueError, match="unknown garment"):
        DecoderConfig.preset("hat")
    assert UDF_UNITS_PER_METRE * UDF_CUTOFF_METRES == pytest.approx(UDF_CUTOFF)
    assert UDF_CUTOFF_METRES == pytest.approx(0.010)


@pytest.mark.parametrize(("preset", "expected"), [("upper", UPPER_SHAPES), ("shoes", SHOES_SHAPES)])
def test_state_dict_keys_and_shapes(preset, expected):
    cfg = DecoderConfig.preset(preset)
    got = {k: tuple(v.shape) for k, v in GarmentDecoder(cfg).state_dict().items()}
    assert got == expected
    assert official_state_dict_shapes(cfg) == expected


@pytest.mark.parametrize("preset", ["upper", "shoes"])
def test_load_state_dict_strict(preset):
    cfg = DecoderConfig.preset(preset)
    gen = torch.Generator().manual_seed(3)
    state = {k: torch.randn(s, generator=gen) for k, s in official_state_dict_shapes(cfg).items()}
    net = GarmentDecoder(cfg)
    result = net.load_state_dict(state, strict=True)
    assert not result.missing_keys and not result.unexpected_keys
    for k, v in net.state_dict().items():
        assert torch.equal(v, state[k])


class OfficialNetwork(nn.Module):
    """The official SMPLicit network, written with torch's own (old) weight_norm."""

    def __init__(self, n_z_style: int, point_pos_size: int, n_z_cut: int):
        super().__init__()
        wn = nn.utils.weight_norm
        self.point_pos_size = point_pos_size
        self.fc0_cloth = wn(nn.Linear(n_z_style, 128))
        self.fc1_cloth = wn(nn.Linear(128, 128))
        self.fc0_query = wn(nn.Conv1d(point_pos_size, 128, 1))
        self.fc1_query = wn(nn.Conv1d(128, 256, 1))
        self.fc0 = wn(nn.Conv1d(128 + 256 + n_z_cut, 312, 1))
        self.fc1 = wn(nn.Conv1d(312, 312, 1))
        self.fc2 = wn(nn.Conv1d(312, 256, 1))
        self.fc3 = wn(nn.Conv1d(256, 128, 1))
        self.fc4 = wn(nn.Conv1d(128, 1, 1))

    def forward(self, z_cut, z_style, point_position):  # point_position (B, N, 3K)
        b, n = point_position.shape[:2]
        q = point_position.reshape(b, n, self.point_pos_size).permute(0, 2, 1)
        x_cloth = F.relu(self.fc1_cloth(F.relu(self.fc0_cloth(z_style))))
        x_pos = F.relu(self.fc1_query(F.relu(self.fc0_query(q))))
        z_cut = z_cut.unsqueeze(-1).repeat(1, 1, n)
        x_cloth = x_cloth.unsqueeze(1).repeat(1, n, 1).permute(0, 2, 1)
        x = torch.cat((x_cloth, x_pos, z_cut), 1)
        for layer in (self.fc0, self.fc1, self.fc2, self.fc3):
            x = F.relu(layer(x))
        return self.fc4(x)[:, 0]  # (B, N)


@pytest.mark.parametrize("cfg", [DecoderConfig(6, 12, 40), DecoderConfig(0, 4, 10)])
def test_official_network_weights_load_and_agree(cfg):
    torch.manual_seed(5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.nn.utils.weight_norm is deprecated
        official = OfficialNetwork(cfg.n_z_style, cfg.query_channels, cfg.n_z_cut)
    with torch.no_grad():
        for p in official.parameters():
            p.add_(0.1 * torch.randn_like(p))
    case = make_case(cfg, batch=2, n_points=300, seed=6)
    net = case.net
    net.load_state_dict(official.state_dict(), strict=True)
    query = encode_points_literal(case.points, case.cluster_verts)  # (B, 3K, N)
    with torch.no_grad():
        expected = official(case.z_cut, case.z_style, query.transpose(1, 2))
        got = net(case.z_cut, case.z_style, query)
        folded = FoldedDecoder.from_network(net, case.cluster_verts, case.z_cut, case.z_style)
        got_folded = folded.udf(case.points)
    assert got.shape == (2, 1, 300)
    assert_close(got[:, 0], expected, atol=1e-5)
    assert_close(got_folded, expected, atol=1e-5)


def test_encode_points_literal_layout():
    points = torch.tensor([[[1.0, 2.0, 3.0], [0.5, 0.0, -1.0]]])  # (1, 2, 3)
    verts = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.1, 0.2, 0.3]]])  # (1, 3, 3)
    enc = encode_points_literal(points, verts)
    assert enc.shape == (1, 9, 2)
    for n in range(2):
        for k in range(3):
            assert torch.equal(enc[0, 3 * k : 3 * k + 3, n], points[0, n] - verts[0, k])


# --- Folded vs literal -------------------------------------------------------------------

FOLD_CASES = [  # (cfg, batch, n_points, chunk_size, seed)
    (DecoderConfig(6, 12, 500), 1, 3000, 1024, 0),
    (DecoderConfig(6, 12, 500), 2, 777, 8192, 1),
    (DecoderConfig(0, 4, 100), 3, 1500, 512, 2),
    (DecoderConfig(3, 7, 17), 2, 2049, 2048, 3),
    (DecoderConfig(1, 1, 1), 1, 5, 2, 4),
]


@pytest.mark.parametrize(("cfg", "batch", "n_points", "chunk", "seed"), FOLD_CASES)
def test_folded_matches_literal(cfg, batch, n_points, chunk, seed):
    case = make_case(cfg, batch, n_points, seed)
    args = (case.cluster_verts, case.z_cut, case.z_style)
    with torch.no_grad():
        expected = udf_literal(case.net, case.points, *args)
        folded = FoldedDecoder.from_network(case.net, *args)
        got = folded.udf(case.points, chunk_size=chunk)
    assert got.shape == (batch, n_points) and got.dtype == torch.float32
    assert expected.std() > 0.02  # the field varies over points: not a near-constant check
    assert_close(got, expected, atol=1e-5)
    # With autograd on, the other code path gives the same values.
    got_grad_path = FoldedDecoder.from_network(case.net, *args).udf(
        case.points.requires_grad_(True), chunk_size=chunk
    )
    assert_close(got_grad_path.detach(), expected, atol=1e-5)


@pytest.mark.parametrize(
    ("cfg", "seed"), [(DecoderConfig(6, 12, 500), 10), (DecoderConfig(0, 4, 100), 11)]
)
def test_folded_gradients_match_literal(cfg, seed):
    case = make_case(cfg, batch=2, n_points=400, seed=seed)
    weights = torch.randn(2, 400, generator=torch.Generator().manual_seed(seed))

    def grads(evaluate):
        leaves = [
            t.clone().requires_grad_(True)
            for t in (case.cluster_verts, case.z_cut, case.z_style, case.points)
        ]
        (evaluate(*leaves) * weights).sum().backward()
        return [t.grad for t in leaves]

    lit = grads(lambda v, zc, zs, p: udf_literal(case.net, p, v, zc, zs))
    fold = grads(
        lambda v, zc, zs, p: FoldedDecoder.from_network(case.net, v, zc, zs).udf(p, chunk_size=128)
    )
    for name, g_lit, g_fold in zip(("cluster_verts", "z_cut", "z_style", "points"), lit, fold):
        assert g_fold is not None, name
        scale = g_lit.abs().max().item() if g_lit.numel() else 1.0
        assert_close(g_fold, g_lit, atol=1e-5 * max(scale, 1.0), rtol=1e-4)
    assert lit[0].abs().max() > 0 and lit[2].abs().max() > 0


def test_network_weight_gradients_flow_through_fold():
    case = make_case(DecoderConfig(2, 3, 8), batch=1, n_points=64, seed=12)
    args = (case.cluster_verts, case.z_cut, case.z_style)
    FoldedDecoder.from_network(case.net, *args).udf(case.points).sum().backward()
    folded_grads = {k: p.grad.clone() for k, p in case.net.named_parameters()}
    case.net.zero_grad()
    udf_literal(case.net, case.points, *args).sum().backward()
    for k, p in case.net.named_parameters():
        assert_close(folded_grads[k], p.grad, atol=1e-4, rtol=1e-4)


def test_shoes_without_z_cut():
    cfg = DecoderConfig.preset("shoes")
    case = make_case(cfg, batch=1, n_points=100, seed=7)
    assert case.z_cut.shape == (1, 0)
    with torch.no_grad():
        expected = udf_literal(case.net, case.points, case.cluster_verts, None, case.z_style)
        got = FoldedDecoder.from_network(case.net, case.cluster_verts, None, case.z_style).udf(
            case.points
        )
        got_empty = FoldedDecoder.from_network(
            case.net, case.cluster_verts, case.z_cut, case.z_style
        ).udf(case.points)
    assert_close(got, expected, atol=1e-5)
    assert_close(got_empty, expected, atol=1e-5)


def test_bfloat16_is_close_and_inference_only():
    case = make_case(DecoderConfig(6, 12, 500), batch=1, n_points=2000, seed=8)
    args = (case.cluster_verts, case.z_cut, case.z_style)
    with torch.no_grad():
        expected = udf_literal(case.net, case.points, *args)
        bf16 = FoldedDecoder.from_network(case.net, *args, compute_dtype=torch.bfloat16)
        got = bf16.udf(case.points)
        ragged = bf16.udf(case.points, chunk_size=700)  # chunks of 700, 700, 600 rows, padded
    assert got.dtype == torch.float32 and ragged.shape == got.shape
    assert_close(got, expected, atol=2e-2 * expected.abs().max().item())
    assert_close(ragged, expected, atol=2e-2 * expected.abs().max().item())
    with pytest.raises(ValueError, match="inference-only"):
        bf16.udf(case.points.requires_grad_(True))


def test_no_grad_output_is_an_ordinary_tensor_and_udf_fn():
    case = make_case(DecoderConfig(2, 3, 8), batch=2, n_points=50, seed=9)
    with torch.no_grad():
        folded = FoldedDecoder.from_network(case.net, case.cluster_verts, case.z_cut, case.z_style)
        out = folded.udf(case.points)
    assert not torch.is_inference(out)
    w = torch.ones(1, requires_grad=True)
    (out * w).sum().backward()  # usable in a later graph
    fn = folded.udf_fn(index=1, chunk_size=7)
    assert_close(fn(case.points[1]), out[1], atol=1e-6)


def test_shape_errors_say_what_was_expected():
    case = make_case(DecoderConfig(2, 3, 8), batch=1, n_points=10, seed=0)
    net = case.net
    with pytest.raises(ValueError, match=r"z_style must be \(B, 3\)"):
        FoldedDecoder.from_network(net, case.cluster_verts, case.z_cut, torch.zeros(1, 4))
    with pytest.raises(ValueError, match=r"cluster_verts must be \(1, 8, 3\)"):
        FoldedDecoder.from_network(net, torch.zeros(1, 7, 3), case.z_cut, case.z_style)
    with pytest.raises(ValueError, match=r"z_cut \(B, 2\) is required"):
        FoldedDecoder.from_network(net, case.cluster_verts, None, case.z_style)
    folded = FoldedDecoder.from_network(net, case.cluster_verts, case.z_cut, case.z_style)
    with pytest.raises(ValueError, match=r"points must be \(1, N, 3\)"):
        folded.udf(torch.zeros(10, 3))
    with pytest.raises(ValueError, match=r"query must be \(1, 24, N\)"):
        net(case.z_cut, case.z_style, torch.zeros(1, 10, 24))


def test_fold_without_autograd_holds_no_graph():
    # A Parameter passed through unchanged would send udf down the slower autograd path.
    case = make_case(DecoderConfig(2, 3, 8), batch=1, n_points=10, seed=13)
    args = (case.cluster_verts, case.z_cut, case.z_style)
    with torch.no_grad():
        folded = FoldedDecoder.from_network(case.net, *args)
    tensors = (*folded.weights_t, *folded.biases, folded.out_weight, folded.out_bias)
    assert not any(t.requires_grad for t in tensors)
    assert not folded.udf(case.points).requires_grad
    with_graph = FoldedDecoder.from_network(case.net, *args)
    assert with_graph.udf(case.points).requires_grad


@pytest.mark.parametrize(
    ("cfg", "batch", "chunk", "seed"),
    [(DecoderConfig(6, 12, 500), 2, 300, 14), (DecoderConfig(0, 4, 100), 1, 4096, 15)],
)
def test_udf_grad_matches_autograd(cfg, batch, chunk, seed):
    """The hand-written backward gives autograd's gradient in float32; a bfloat16 backward
    keeps the field exact and the gradient's direction within a degree or so."""
    case = make_case(cfg, batch=batch, n_points=1000, seed=seed)
    args = (case.cluster_verts, case.z_cut, case.z_style)
    with torch.no_grad():
        folded = FoldedDecoder.from_network(case.net, *args)
    points = case.points.clone().requires_grad_(True)
    with torch.enable_grad():
        expected = folded.udf(points)
        (expected_grad,) = torch.autograd.grad(expected.sum(), points)
    dist, grad = folded.udf_grad(case.points, chunk_size=chunk)
    assert dist.shape == (batch, 1000) and grad.shape == (batch, 1000, 3)
    assert_close(dist, expected.detach(), atol=3e-6, rtol=0)  # float32 summation order
    scale = expected_grad.abs().max().item()
    assert scale > 0
    assert_close(grad, expected_grad, atol=1e-5 * scale, rtol=1e-5)

    dist_bf, grad_bf = folded.udf_grad(case.points, torch.bfloat16, chunk_size=chunk)
    # The field comes from a float32 forward (over every unit, so only the summation order
    # differs from the forward above).
    assert_close(dist_bf, expected.detach(), atol=3e-6, rtol=0)
    cos = F.cosine_similarity(grad_bf, grad, dim=2)
    assert cos.median() > 0.9999 and cos.min() > 0.98
    with pytest.raises(ValueError, match="grad_dtype"):
        folded.udf_grad(case.points, torch.float16)


def test_units_silent_over_a_chunk_are_skipped_exactly():
    """Inference and ``udf_grad`` skip the units a chunk never activates (``_live_units``):
    with a third of every hidden layer dead, and more silent where the points are near each
    other, the field and its gradient stay those of the literal network and of autograd."""
    case = make_case(DecoderConfig(6, 12, 500), batch=2, n_points=3000, seed=17)
    with torch.no_grad():
        for layer in (case.net.fc1_query, case.net.fc0, case.net.fc1, case.net.fc2, case.net.fc3):
            layer.bias[: layer.bias.shape[0] // 3] = -1e3  # dead for every input
    args = (case.cluster_verts, case.z_cut, case.z_style)
    points = case.points[:, case.points[0, :, 0].argsort()]  # chunks of nearby points
    with torch.no_grad():
        expected = udf_literal(case.net, points, *args)
        folded = FoldedDecoder.from_network(case.net, *args)
        got = folded.udf(points, chunk_size=500)
    assert expected.std() > 0.02
    assert_close(got, expected, atol=1e-5)
    with torch.enable_grad():
        p = points.clone().requires_grad_(True)
        (expected_grad,) = torch.autograd.grad(folded.udf(p).sum(), p)
    dist, grad = folded.udf_grad(points, chunk_size=500)
    assert_close(dist, got, atol=3e-6)
    assert_close(grad, expected_grad, atol=1e-5 * expected_grad.abs().max().item(), rtol=1e-5)


def test_subnormal_weights_are_zeroed_in_the_fold_only_when_frozen():
    """Subnormal weights (a trained decoder's dead units) slow x86 matmuls several-fold; the
    fold zeroes them without changing the field, but not while they are being trained."""
    case = make_case(DecoderConfig(2, 3, 8), batch=1, n_points=200, seed=16)
    with torch.no_grad():
        case.net.fc2.weight_v[:, :40] = 1e-39  # -> weights ~1e-40 after the weight norm
    args = (case.cluster_verts, case.z_cut, case.z_style)
    tiny = torch.finfo(torch.float32).tiny

    def subnormal(t):
        return int(((t != 0) & (t.abs() < tiny)).sum())

    assert subnormal(case.net.fc2.weight()) > 0
    with torch.no_grad():
        expected = udf_literal(case.net, case.points, *args)
        folded = FoldedDecoder.from_network(case.net, *args)
    assert sum(subnormal(w) for w in folded.weights_t) == 0
    assert_close(folded.udf(case.points), expected, atol=1e-5)
    training = FoldedDecoder.from_network(case.net, *args)  # weights require grad
    assert subnormal(training.weights_t[4]) > 0
