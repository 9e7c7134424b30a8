"""Fast exact evaluation of the SMPLicit decoder: the P_beta encoding folded into fc0_query.

The literal encoding P_beta(p) = concat_k [p - v_k] enters the network only through the
linear layer fc0_query, so with W_k the (128, 3) block of its weight acting on p - v_k:

    fc0_query(P_beta(p)) = sum_k W_k (p - v_k) + c = A p + b(v),
    A = sum_k W_k  (128, 3),   b(v) = c - sum_k W_k v_k  (a per-body constant).

Likewise the style branch and the z_cut columns of fc0 are per-garment constants that fold
into fc0's bias. What is left per point is a 3 -> 128 -> 256 -> 312 -> 312 -> 256 -> 128 -> 1
ReLU MLP, evaluated here as large (N, C) matmuls in chunks over N, without ever forming the
(N, 3K) encoding. The fold is exact algebra (float32 rounding differs from the literal form
at the 1e-6 level); ``udf_literal`` is the reference it is tested against.

Gradients w.r.t. z_cut, z_style, cluster_verts, the network weights and the query points
flow through ``FoldedDecoder`` when it is built and evaluated with autograd enabled; without
autograd the evaluation runs in ``torch.inference_mode`` with reused buffers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from smplicit.core.network import GarmentDecoder, encode_points_literal

DEFAULT_CHUNK = 4096
"""Points per chunk of the folded evaluation (tuned on 2 cores: 2k-8k best; activations
~5 MB so they stay near the L2 caches while the matmuls stay large)."""
ROW_BLOCK = 512
"""bfloat16 chunks are padded to a multiple of this many rows (``pad_rows``)."""
LITERAL_CHUNK = 2048
"""Points per chunk of the literal reference (it materialises (3K, chunk) per body)."""


def _check_points(points: Tensor, batch: int) -> None:
    if points.ndim != 3 or points.shape[0] != batch or points.shape[2] != 3:
        raise ValueError(f"points must be ({batch}, N, 3); got {tuple(points.shape)}")


def _check_cluster_verts(net: GarmentDecoder, cluster_verts: Tensor, batch: int) -> None:
    k = net.cfg.num_clusters
    if cluster_verts.shape != (batch, k, 3):
        raise ValueError(
            f"cluster_verts must be ({batch}, {k}, 3); got {tuple(cluster_verts.shape)}"
        )


def udf_literal(
    net: GarmentDecoder,
    points: Tensor,
    cluster_verts: Tensor,
    z_cut: Tensor | None,
    z_style: Tensor,
    chunk_size: int = LITERAL_CHUNK,
) -> Tensor:
    """Reference evaluation through the literal encoding and ``net.forward``.

    points (B, N, 3) float32, canonical frame, metres.
    cluster_verts (B, K, 3) float32, canonical frame, metres.
    z_cut (B, n_z_cut) float32 (None when n_z_cut = 0); z_style (B, n_z_style) float32.
    Returns (B, N) float32 unsigned distance in network units. Slow (3K-wide first layer).
    """
    z_cut = net.check_codes(z_cut, z_style)
    batch = z_style.shape[0]
    _check_points(points, batch)
    _check_cluster_verts(net, cluster_verts, batch)
    chunks = [
        net(z_cut, z_style, encode_points_literal(points[:, s : s + chunk_size], cluster_verts))
        for s in range(0, points.shape[1], chunk_size)
    ]
    if not chunks:
        return points.new_zeros(batch, 0)
    return torch.cat(chunks, dim=2)[:, 0]


def zero_subnormals_(tensors) -> None:
    """Set the subnormal entries (|x| < 1.2e-38) of trained tensors to zero, in place.

    Training calls this after each optimiser step, for the reason ``_flush_denormals`` gives
    (subnormal arithmetic is slow on CPUs). A weight this small adds nothing that float32 can
    represent to any activation.
    """
    with torch.no_grad():
        for t in tensors:
            t.masked_fill_(t.abs() < torch.finfo(t.dtype).tiny, 0.0)


def _flush_denormals(weight: Tensor) -> Tensor:
    """``weight`` with its subnormal entries (|w| < 1.2e-38) set to zero, unless it requires grad.

    Trained decoders carry hundreds of subnormal weights (dead units decayed towards zero).
    Products with them are subnormal too, and x86 handles those in microcode: the autograd
    gradient at a long skirt's 86k mesh vertices took 1.04 s with them and 0.55 s without.
    Zeroing them changes no output above 1e-38. Weights that are being trained keep theirs,
    so that their gradient is not cut (training zeroes them itself: ``zero_subnormals_``).
    """
    if weight.requires_grad:
        return weight
    return torch.where(weight.abs() < torch.finfo(weight.dtype).tiny, 0, weight)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class FoldedDecoder:
    """The decoder with encoding, style and z_cut folded into constants; see the module doc.

    Build with ``FoldedDecoder.from_network``. Hidden layer i computes
    ``relu(h @ weights_t[i] + biases[i][b])`` for body/garment b of the batch.
    """

    weights_t: tuple[Tensor, ...]
    """Transposed weights (in, out) of fc0_query(folded, in=3), fc1_query, fc0(point cols),
    fc1, fc2, fc3."""
    biases: tuple[Tensor, ...]
    """Matching biases (B or 1, out); fc0_query's and fc0's are per batch element."""
    out_weight: Tensor
    """fc4 weight (128,)."""
    out_bias: Tensor
    """fc4 bias (1,)."""
    batch_size: int
    """B, the number of (body, garment code) pairs folded."""
    compute_dtype: torch.dtype = torch.float32
    """dtype of layers after the first (float32 exact; bfloat16 ~3x faster, ~1e-2 relative)."""

    @staticmethod
    def from_network(
        net: GarmentDecoder,
        cluster_verts: Tensor,
        z_cut: Tensor | None,
        z_style: Tensor,
        compute_dtype: torch.dtype = torch.float32,
    ) -> FoldedDecoder:
        """Fold ``net`` for B (body, garment code) pairs. Differentiable when autograd is on.

        cluster_verts (B, K, 3) float32, canonical frame, metres.
        z_cut (B, n_z_cut) float32 (None when n_z_cut = 0); z_style (B, n_z_style) float32.
        compute_dtype: float32 (default, exact) or bfloat16 (inference only).
        """
        if compute_dtype not in (torch.float32, torch.bfloat16):
            raise ValueError(f"compute_dtype must be float32 or bfloat16; got {compute_dtype}")
        z_cut = net.check_codes(z_cut, z_style)
        batch = z_style.shape[0]
        _check_cluster_verts(net, cluster_verts, batch)
        k = net.cfg.num_clusters

        # 1. fc0_query on P_beta = A p + b(v); accumulate the K-term sums in float64.
        w_query = net.fc0_query.weight()[:, :, 0].reshape(-1, k, 3).double()  # (128, K, 3)
        point_w = w_query.sum(dim=1).float()  # (128, 3)
        point_b = (
            net.fc0_query.bias
            - torch.einsum("okc,bkc->bo", w_query, cluster_verts.double()).float()
        )  # (B, 128)

        # 2. fc0 on concat[style, point, z_cut]: style and z_cut columns become bias.
        w_fc0 = net.fc0.weight()[:, :, 0]  # (312, 128 + 256 + n_z_cut)
        n_style = net.fc0_cloth.out_features
        n_point = net.fc1_query.out_features
        style = net.style_features(z_style)  # (B, 128)
        fc0_b = (
            net.fc0.bias + style @ w_fc0[:, :n_style].T + z_cut @ w_fc0[:, n_style + n_point :].T
        )  # (B, 312)
        fc0_w = w_fc0[:, n_style : n_style + n_point]  # (312, 256)

        # 3. Layers that are per point only.
        fc1_query_w = net.fc1_query.weight()[:, :, 0]
        trunk = [(layer.weight()[:, :, 0], layer.bias) for layer in net.trunk_layers()]
        (fc1_w, fc1_b), (fc2_w, fc2_b), (fc3_w, fc3_b), (fc4_w, fc4_b) = trunk

        weights = (point_w, fc1_query_w, fc0_w, fc1_w, fc2_w, fc3_w)
        biases = (point_b, net.fc1_query.bias, fc0_b, fc1_b, fc2_b, fc3_b)
        low = compute_dtype != torch.float32
        weights_t = tuple(
            _flush_denormals(w.T.contiguous().to(compute_dtype if (low and i > 0) else torch.float32))
            for i, w in enumerate(weights)
        )
        biases_b = tuple(
            (bias if bias.ndim == 2 else bias[None]).to(
                compute_dtype if (low and i > 0) else torch.float32
            )
            for i, bias in enumerate(biases)
        )
        folded = FoldedDecoder(
            weights_t=weights_t,
            biases=biases_b,
            out_weight=_flush_denormals(fc4_w[0].to(compute_dtype)),
            out_bias=fc4_b.to(compute_dtype),
            batch_size=batch,
            compute_dtype=compute_dtype,
        )
        # Folded without autograd, nothing may require grad (a bare Parameter passes through
        # .to() unchanged), or ``udf`` would take the slower autograd path.
        return folded if torch.is_grad_enabled() else folded.detach()

    def detach(self) -> FoldedDecoder:
        """The same constants cut from the autograd graph (for no-grad evaluation)."""
        return FoldedDecoder(
            tuple(w.detach() for w in self.weights_t),
            tuple(b.detach() for b in self.biases),
            self.out_weight.detach(),
            self.out_bias.detach(),
            self.batch_size,
            self.compute_dtype,
        )

    def _needs_grad(self, points: Tensor) -> bool:
        if not torch.is_grad_enabled():
            return False
        tensors = (*self.weights_t, *self.biases, self.out_weight, self.out_bias, points)
        return any(t.requires_grad for t in tensors)

    def _bias(self, i: int, b: int) -> Tensor:
        bias = self.biases[i]
        return bias[b if bias.shape[0] > 1 else 0]

    def udf(self, points: Tensor, chunk_size: int = DEFAULT_CHUNK) -> Tensor:
        """Unsigned distance in network units, exactly the literal network's output.

        points (B, N, 3) float32, canonical frame, metres.
        Returns (B, N) float32. Memory per call is O(chunk_size * 312) without autograd;
        with autograd it is what backward needs for all N points.
        """
        _check_points(points, self.batch_size)
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1; got {chunk_size}")
        points = points.float()
        if self._needs_grad(points):
            if self.compute_dtype != torch.float32:
                raise ValueError("bfloat16 evaluation is inference-only; fold with float32")
            return self._udf_autograd(points, chunk_size)
        # A normal tensor filled in inference mode, so callers may still mix it into graphs.
        out = torch.empty(self.batch_size, points.shape[1], device=points.device)
        with torch.inference_mode():
            self._udf_inference(points, chunk_size, out)
        return out

    def udf_grad(self, points: Tensor, grad_dtype: torch.dtype | None = None,
                 chunk_size: int = DEFAULT_CHUNK) -> tuple[Tensor, Tensor]:
        """The field and its gradient w.r.t. the points, without autograd.

        points (B, N, 3) float32, canonical frame, metres.
        grad_dtype: dtype of the backward matmuls (None = ``compute_dtype``). The ReLU masks
        and the field come from the forward pass in ``compute_dtype``, so bfloat16 here only
        bends the gradient's direction (on learned garments ~0.06 degrees mean), never the
        field value (a float32 forward over every unit then: the same value to float32
        rounding, and backward matmuls of one shape, which oneDNN builds once).
        Returns (B, N) float32 unsigned distance in network units and (B, N, 3) float32 its
        gradient (network units per metre); equal to autograd's in float32.

        Why by hand: the backward of this MLP is one matmul per layer with the transposed
        weight, masked by the forward's ReLU pattern. Done chunk by chunk it keeps each
        chunk's activations in cache, where autograd keeps those of every point, and it lets
        the backward run in bfloat16 (3-4x faster matmuls on this CPU).
        """
        _check_points(points, self.batch_size)
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1; got {chunk_size}")
        grad_dtype = grad_dtype or self.compute_dtype
        if grad_dtype not in (torch.float32, torch.bfloat16):
            raise ValueError(f"grad_dtype must be float32 or bfloat16; got {grad_dtype}")
        points = points.float()
        n = points.shape[1]
        dist = torch.empty(self.batch_size, n, device=points.device)
        grad = torch.empty(self.batch_size, n, 3, device=points.device)
        f = self.detach()
        with torch.inference_mode():
            # (out, in) weights for the backward: dh_in = dh_out @ W.
            back = [w.T.to(grad_dtype).contiguous() for w in f.weights_t]
            out_w, out_w32 = f.out_weight.to(grad_dtype), f.out_weight.float()
            # Live units in float32 only (_live_units); a bfloat16 backward over them would
            # build a oneDNN kernel for every width (0.6 GB over the 12 prototypes).
            compact = f.compute_dtype == grad_dtype == torch.float32
            for b in range(self.batch_size):
                for s in range(0, n, chunk_size):
                    h = points[b, s : s + chunk_size]
                    c = h.shape[0]
                    h = h if compact else pad_rows(h)
                    acts, lives = [], []  # each layer's live units and their activations
                    for i, w_t in enumerate(f.weights_t):
                        rows = lives[-1] if lives else None
                        w_t = w_t if rows is None else w_t.index_select(0, rows)
                        h = torch.addmm(f._bias(i, b), h.to(w_t.dtype), w_t).relu_()
                        live = _live_units(h) if compact else None
                        h = h if live is None else h.index_select(1, live)
                        acts.append(h)
                        lives.append(live)
                    dist[b, s : s + c] = (h.float() @ _pick(out_w32, lives[-1]))[:c]
                    # d udf / d h_last = w_out where the last ReLU is open, then down the
                    # layers, each matmul over the units live in this chunk only.
                    g = torch.where(acts[-1] > 0, _pick(out_w, lives[-1]), 0)
                    for i in range(len(back) - 1, 0, -1):
                        w = _pick(_pick(back[i], lives[i]), lives[i - 1], dim=1)
                        g = torch.ops.aten.threshold_backward(g @ w, acts[i - 1].to(grad_dtype), 0)
                    grad[b, s : s + c] = (g @ _pick(back[0], lives[0]))[:c].float()
            dist.add_(f.out_bias.float())
        return dist, grad

    def udf_fn(self, index: int = 0, chunk_size: int = DEFAULT_CHUNK) -> Callable[[Tensor], Tensor]:
        """A single-field view for meshing: (N, 3) float32 points -> (N,) distances."""
        if not 0 <= index < self.batch_size:
            raise ValueError(f"index must be in [0, {self.batch_size}); got {index}")
        view = self.select(index)
        return lambda pts: view.udf(pts[None], chunk_size)[0]

    def select(self, index: int) -> FoldedDecoder:
        """The folded decoder of batch element ``index`` alone (B = 1)."""
        biases = tuple(b[index : index + 1] if b.shape[0] > 1 else b for b in self.biases)
        return FoldedDecoder(
            self.weights_t, biases, self.out_weight, self.out_bias, 1, self.compute_dtype
        )

    def _udf_autograd(self, points: Tensor, chunk_size: int) -> Tensor:
        rows = []
        for b in range(self.batch_size):
            chunks = []
            for s in range(0, points.shape[1], chunk_size):
                h = points[b, s : s + chunk_size]  # (C, 3)
                for i, w_t in enumerate(self.weights_t):
                    h = F.relu(torch.addmm(self._bias(i, b), h, w_t))
                chunks.append(h @ self.out_weight + self.out_bias)  # (C,)
            rows.append(torch.cat(chunks) if chunks else points.new_zeros(0))
        return torch.stack(rows)

    def _udf_inference(self, points: Tensor, chunk_size: int, out: Tensor) -> None:
        n = points.shape[1]
        if min(chunk_size, n) == 0:
            return
        low = self.compute_dtype != torch.float32
        out_w = self.out_weight.float()
        for b in range(self.batch_size):
            for s in range(0, n, chunk_size):
                h = points[b, s : s + chunk_size]
                c = h.shape[0]
                h = pad_rows(h) if low else h
                rows = None  # the previous layer's live units (float32 only, _live_units)
                for i, w_t in enumerate(self.weights_t):
                    w_t = w_t if rows is None else w_t.index_select(0, rows)
                    h = torch.addmm(self._bias(i, b), h, w_t).relu_()
                    if i == 0 and low:
                        h = h.to(self.compute_dtype)
                    if not low:
                        rows = _live_units(h)
                        h = h.index_select(1, rows)
                dst = out[b, s : s + c]
                # The last layer in float32: a bfloat16 matrix-vector product is unvectorised.
                dst.copy_((h.float() @ _pick(out_w, rows))[:c])
                dst.add_(self.out_bias.float())


def pad_rows(x: Tensor) -> Tensor:
    """x (..., C, D) padded with zero rows to C a multiple of ``ROW_BLOCK``: every new row
    count of a bfloat16 matmul builds and caches a oneDNN kernel, and the band's chunks (and
    the fit's point sets) come in every size."""
    pad = -x.shape[-2] % ROW_BLOCK
    return x if pad == 0 else F.pad(x, (0, 0, 0, pad))


def _pick(t: Tensor, index: Tensor | None, dim: int = 0) -> Tensor:
    """``t.index_select(dim, index)``, or t itself when index is None (every unit)."""
    return t if index is None else t.index_select(dim, index)


def _live_units(h: Tensor) -> Tensor:
    """Indices of the columns of a ReLU output h (C, n) that are nonzero for some row.

    A third of a trained decoder's units are dead, and more are silent over a chunk of nearby
    points; the next matmul skips them (on a garment's shell, about half the multiply-adds).
    Dropping exact zeros from a sum changes no value, only, at times, the last bit through
    the order of the remaining terms. Float32 only: selecting the columns of a bfloat16
    matrix runs 5x slower than of a float32 one, so in bfloat16 the full layers are cheaper
    (cold meshing of the 12 prototypes: 18.5 s with the selection, 10.0 s without).
    """
    return (h.sum(dim=0) > 0).nonzero().squeeze(1)  # h >= 0: a sum is 0 only if all are
