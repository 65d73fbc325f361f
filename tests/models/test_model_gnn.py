"""Keypoint graph and node updates against hand computations."""

import math

import numpy as np
import pytest
import torch

from dkpmv.models.gnn import (
    AttentionLayer,
    EdgeConvLayer,
    knn_graph,
    make_gnn_layer,
    normalise_keypoints,
)


def test_knn_graph_self_first_and_nearest():
    rng = np.random.default_rng(3)
    kp = rng.normal(size=(30, 3)) * 40
    nb = knn_graph(kp, 20)
    assert nb.shape == (30, 20) and nb.dtype == np.int64
    np.testing.assert_array_equal(nb[:, 0], np.arange(30))
    d = np.linalg.norm(kp[:, None] - kp[None], axis=-1)
    for i in range(30):
        chosen = d[i, nb[i]]
        others = np.delete(d[i], nb[i])
        assert chosen.max() <= others.min()
    assert knn_graph(kp[:5], 20).shape == (5, 5)  # k clipped to N
    with pytest.raises(ValueError, match="keypoints_3d"):
        knn_graph(kp[:, :2], 4)


def test_normalise_keypoints_unit_radius():
    kp = np.array([[10.0, 0, 0], [30.0, 0, 0], [20.0, 5.0, 0]])
    out = normalise_keypoints(kp)
    np.testing.assert_allclose(out.mean(0), 0, atol=1e-12)
    assert np.isclose(np.linalg.norm(out, axis=1).max(), 1.0)


def test_attention_message_hand_example():
    # One head, d = 2, identity projections: q = k = v = x.
    layer = AttentionLayer(2, num_heads=1)
    with torch.no_grad():
        for lin in (layer.q, layer.k, layer.v):
            lin.weight.copy_(torch.eye(2))
            lin.bias.zero_()
    x = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]]])
    nb = torch.tensor([[0, 1], [1, 2], [2, 0]])
    m = layer.message(x, nb)[0].detach()
    # node 0: scores (1, 0)/sqrt(2) -> weights w, 1-w over x0, x1
    w = math.exp(1 / math.sqrt(2)) / (math.exp(1 / math.sqrt(2)) + 1)
    np.testing.assert_allclose(m[0].numpy(), [w, 1 - w], rtol=1e-6)
    # node 1: scores (1, 2)/sqrt(2) over x1 = (0, 1), x2 = (2, 2)
    a = np.exp(np.array([1.0, 2.0]) / math.sqrt(2))
    a /= a.sum()
    np.testing.assert_allclose(m[1].numpy(), a[0] * np.array([0, 1]) + a[1] * np.array([2, 2]),
                               rtol=1e-6)
    # node 2: scores (8, 2)/sqrt(2) over x2, x0
    a = np.exp(np.array([8.0, 2.0]) / math.sqrt(2))
    a /= a.sum()
    np.testing.assert_allclose(m[2].numpy(), a[0] * np.array([2, 2]) + a[1] * np.array([1, 0]),
                               rtol=1e-6)


def _reference_attention(layer: AttentionLayer, x: np.ndarray, nb: np.ndarray) -> np.ndarray:
    """Loop implementation of the full layer update (eval-mode BN)."""
    p = {k: v.detach().double().numpy() for k, v in layer.state_dict().items()}
    b, n, d = x.shape
    h = layer.num_heads
    dh = d // h
    out = np.zeros_like(x)
    for bi in range(b):
        for i in range(n):
            q = p["q.weight"] @ x[bi, i] + p["q.bias"]
            m = np.zeros(d)
            for hh in range(h):
                sl = slice(hh * dh, (hh + 1) * dh)
                scores, vals = [], []
                for j in nb[i]:
                    k = p["k.weight"] @ x[bi, j] + p["k.bias"]
                    v = p["v.weight"] @ x[bi, j] + p["v.bias"]
                    scores.append(q[sl] @ k[sl] / math.sqrt(dh))
                    vals.append(v[sl])
                w = np.exp(np.array(scores) - max(scores))
                w /= w.sum()
                m[sl] = (w[:, None] * np.array(vals)).sum(0)
            y = p["mlp_in.weight"] @ np.concatenate([x[bi, i], m])
            y = (y - p["mlp_bn.running_mean"]) / np.sqrt(p["mlp_bn.running_var"] + 1e-5)
            y = np.maximum(y * p["mlp_bn.weight"] + p["mlp_bn.bias"], 0)
            out[bi, i] = x[bi, i] + p["mlp_out.weight"] @ y + p["mlp_out.bias"]
    return out


def test_attention_layer_matches_loop_reference():
    torch.manual_seed(0)
    layer = AttentionLayer(8, num_heads=4).double().eval()
    with torch.no_grad():  # leave the zero-init so the MLP path is exercised
        layer.mlp_out.weight.normal_()
        layer.mlp_out.bias.normal_()
        layer.mlp_bn.running_mean.normal_()
        layer.mlp_bn.running_var.uniform_(0.5, 2)
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 6, 8))
    nb = knn_graph(rng.normal(size=(6, 3)), 3)
    got = layer(torch.from_numpy(x), torch.from_numpy(nb)).detach().numpy()
    np.testing.assert_allclose(got, _reference_attention(layer, x, nb), rtol=1e-9, atol=1e-9)


def test_attention_layer_starts_as_identity():
    layer = AttentionLayer(16, 4)
    x = torch.randn(3, 10, 16)
    nb = torch.from_numpy(knn_graph(np.random.default_rng(0).normal(size=(10, 3)), 4))
    torch.testing.assert_close(layer(x, nb), x)


def test_edgeconv_matches_loop_reference():
    torch.manual_seed(0)
    layer = EdgeConvLayer(5, 7).double().eval()
    with torch.no_grad():
        layer.bn.running_mean.normal_()
        layer.bn.running_var.uniform_(0.5, 2)
        layer.bn.weight.normal_()
        layer.bn.bias.normal_()
    rng = np.random.default_rng(2)
    x = rng.normal(size=(2, 6, 5))
    nb = knn_graph(rng.normal(size=(6, 3)), 4)
    got = layer(torch.from_numpy(x), torch.from_numpy(nb)).detach().numpy()
    p = {k: v.detach().double().numpy() for k, v in layer.state_dict().items()}
    w = p["conv.weight"][:, :, 0, 0]
    want = np.zeros((2, 6, 7))
    for b in range(2):
        for i in range(6):
            e = np.stack([w @ np.concatenate([x[b, j] - x[b, i], x[b, i]]) for j in nb[i]])
            e = (e - p["bn.running_mean"]) / np.sqrt(p["bn.running_var"] + 1e-5)
            e = e * p["bn.weight"] + p["bn.bias"]
            e = np.where(e > 0, e, 0.2 * e)
            want[b, i] = e.max(0)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_make_gnn_layer_rejects_unknown():
    assert isinstance(make_gnn_layer("edgeconv", 8, 4), EdgeConvLayer)
    assert isinstance(make_gnn_layer("attention", 8, 4), AttentionLayer)
    with pytest.raises(ValueError, match="gnn"):
        make_gnn_layer("gat", 8, 4)
