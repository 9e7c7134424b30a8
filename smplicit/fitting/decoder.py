"""The decoder split for fitting: the point branch, which does not depend on z, computed
once per garment, and the trunk, which does, folded per call from precomputed features."""

from __future__ import annotations

import weakref
from typing import Any

import torch

from smplicit.core.udf_eval import FoldedDecoder, _flush_denormals, pad_rows


def point_branch(net, cluster_verts: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The z-independent point branch up to fc0's point columns: (W0 (3, 128), b0 (128,),
    W1, b1, W2 (256, 312)). Any z gives the same branch."""
    dec = net.cfg
    z_style = torch.zeros(1, dec.n_z_style)
    z_cut = torch.zeros(1, dec.n_z_cut) if dec.n_z_cut else None
    with torch.no_grad():
        f = FoldedDecoder.from_network(net, cluster_verts, z_cut, z_style)
        return (f.weights_t[0], f.biases[0][0], f.weights_t[1], f.biases[1][0], f.weights_t[2])


def point_branch_features(mlp: tuple[torch.Tensor, ...], points: torch.Tensor) -> torch.Tensor:
    """fc0's input from the points (..., N, 3) -> (..., N, 312), without fc0's z-dependent
    bias; gradients flow to the points when they carry them."""
    w0, b0, w1, b1, w2 = mlp
    h = torch.relu(points @ w0 + b0)
    return torch.relu(h @ w1 + b1) @ w2

def decoder_trunk(net, cluster_verts, z_cut, z_style, features: torch.Tensor,
                  compute_dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """UDF (B, N) float32 in network units from precomputed point features, (N, 312) shared
    by the B codes or (B, N, 312) one set per code; grads to z in float32. ``compute_dtype``
    bfloat16 (forward only) runs the trunk in bfloat16 on features given in bfloat16.

    The same numbers as ``FoldedDecoder.from_network`` folds, but only the part that depends
    on z is folded per call: fc0's bias from z; fc1..fc4 come from ``trunk_weights``.
    """
    if any(p.requires_grad for p in net.parameters()):  # training: fold it all, with grads
        f = FoldedDecoder.from_network(net, cluster_verts.expand(z_style.shape[0], -1, -1),
                                       z_cut, z_style, compute_dtype=compute_dtype)
        fc0_bias, layers, out_w, out_b = f.biases[2], zip(f.weights_t[3:], f.biases[3:]), \
            f.out_weight, f.out_bias
    else:
        const = trunk_weights(net, compute_dtype)
        z_cut = net.check_codes(z_cut, z_style)
        n_style, n_point = net.fc0_cloth.out_features, net.fc1_query.out_features
        w_fc0 = const["fc0"]
        fc0_bias = (net.fc0.bias + net.style_features(z_style) @ w_fc0[:, :n_style].T
                    + z_cut @ w_fc0[:, n_style + n_point:].T).to(compute_dtype)
        layers, out_w, out_b = const["layers"], const["out_weight"], const["out_bias"]
    features = features if features.dim() == 3 else features[None]
    n = features.shape[1]
    if compute_dtype != torch.float32:  # few row counts, few oneDNN kernels
        features = pad_rows(features)
    h = torch.relu(features + fc0_bias[:, None, :])
    for w_t, b in layers:
        h = torch.relu(h @ w_t + b[:, None, :])
    return (h @ out_w + out_b).float()[:, :n]


_TRUNK_WEIGHTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def trunk_weights(net, compute_dtype: torch.dtype) -> dict[str, Any]:
    """A frozen network's z-independent constants as ``FoldedDecoder.from_network`` makes
    them: fc0's weight, fc1..fc3 ((in, out) weights, (1, out) biases) and fc4, in
    ``compute_dtype`` after fc0. Cached per network and dtype until a parameter changes."""
    versions = tuple(p._version for p in net.parameters())
    cached = _TRUNK_WEIGHTS.setdefault(net, {}).get(compute_dtype)
    if cached is not None and cached[0] == versions:
        return cached[1]
    with torch.no_grad():
        trunk = [(layer.weight()[:, :, 0], layer.bias) for layer in net.trunk_layers()]
        *hidden, (fc4_w, fc4_b) = trunk
        const = {
            "fc0": net.fc0.weight()[:, :, 0],
            "layers": tuple((_flush_denormals(w.T.contiguous().to(compute_dtype)),
                             b[None].to(compute_dtype)) for w, b in hidden),
            "out_weight": _flush_denormals(fc4_w[0].to(compute_dtype)),
            "out_bias": fc4_b.to(compute_dtype),
        }
    _TRUNK_WEIGHTS[net][compute_dtype] = (versions, const)
    return const
