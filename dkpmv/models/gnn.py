"""Keypoint graph and its node updates (DESIGN.md §4).

The graph is static: the k nearest 3D model keypoints of every keypoint, itself included.
Node features are (B, N, d); ``neighbours`` is (N, k) long, row i listing i's neighbours
(column 0 is i itself).

Two node updates, switchable by config (the paper's Table IV compares them):

- :class:`EdgeConvLayer` (CheckerPose / DGCNN): edge feature [x_j - x_i, x_i] ->
  1x1 conv -> BN -> LeakyReLU -> max over the k neighbours.
- :class:`AttentionLayer` (KeypointNet-SAT): multi-head attention of x_i over its k
  neighbours, m_i = sum_j softmax_j(q_i . k_j / sqrt(d_h)) v_j (d_h the head width), and
  a residual update x_i <- x_i + MLP([x_i, m_i]) whose last layer is zero-initialised.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "knn_graph",
    "normalise_keypoints",
    "EdgeConvLayer",
    "AttentionLayer",
    "make_gnn_layer",
]


def normalise_keypoints(keypoints_3d: np.ndarray) -> np.ndarray:
    """(N, 3) mm -> (N, 3) centred on the centroid and divided by the model radius.

    The radius is the largest distance of a keypoint from the centroid (1 if all coincide).
    """
    kp = np.asarray(keypoints_3d, dtype=np.float64)
    if kp.ndim != 2 or kp.shape[1] != 3 or kp.shape[0] < 1:
        raise ValueError(f"keypoints_3d: expected shape (N, 3) with N >= 1, got {kp.shape}")
    if not np.all(np.isfinite(kp)):
        raise ValueError("keypoints_3d: expected finite coordinates")
    centred = kp - kp.mean(axis=0)
    radius = float(np.linalg.norm(centred, axis=1).max())
    return centred / (radius if radius > 0 else 1.0)


def knn_graph(keypoints_3d: np.ndarray, k: int) -> np.ndarray:
    """(N, min(k, N)) int64 indices of each keypoint's nearest keypoints, self first.

    Ties are broken by index (stable sort), so the graph is deterministic.
    """
    kp = np.asarray(keypoints_3d, dtype=np.float64)
    if kp.ndim != 2 or kp.shape[1] != 3:
        raise ValueError(f"keypoints_3d: expected shape (N, 3), got {kp.shape}")
    n = kp.shape[0]
    k = min(int(k), n)
    if k < 1:
        raise ValueError(f"k: expected a positive neighbour count, got {k}")
    d2 = ((kp[:, None, :] - kp[None, :, :]) ** 2).sum(-1)
    d2[np.arange(n), np.arange(n)] = -1.0  # self always first, even with duplicate points
    return np.argsort(d2, axis=1, kind="stable")[:, :k].astype(np.int64)


def _gather(x: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """(B, N, C), (N, k) -> (B, N, k, C) features of each node's neighbours."""
    return x[:, neighbours]


class EdgeConvLayer(nn.Module):
    """EdgeConv: max_j LeakyReLU(BN(W [x_j - x_i, x_i])) over the k neighbours j of i.

    W [x_j - x_i, x_i] = W1 x_j + (W2 - W1) x_i is computed per node before gathering,
    which is the same linear map at a k-th of the cost.
    """

    def __init__(self, dim_in: int, dim_out: int):
        super().__init__()
        self.conv = nn.Conv2d(2 * dim_in, dim_out, 1, bias=False)
        self.bn = nn.BatchNorm2d(dim_out)

    def forward(self, x: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
        """x (B, N, d_in), neighbours (N, k) -> (B, N, d_out)."""
        w = self.conv.weight[:, :, 0, 0]  # (d_out, 2 d_in): [W1 | W2]
        d_in = x.shape[-1]
        w1, w2 = w[:, :d_in], w[:, d_in:]
        xj = _gather(x @ w1.T, neighbours)  # (B, N, k, d_out)
        xi = x @ (w2 - w1).T  # (B, N, d_out)
        e = (xj + xi[:, :, None, :]).permute(0, 3, 1, 2)  # (B, d_out, N, k)
        e = F.leaky_relu(self.bn(e), 0.2)
        return e.amax(dim=-1).transpose(1, 2).contiguous()


class AttentionLayer(nn.Module):
    """Multi-head attentional aggregation over the k graph neighbours + residual MLP.

    q_i = Wq x_i, k_j = Wk x_j, v_j = Wv x_j, split into H heads of d_h = d / H;
    m_i = concat_h sum_j softmax_j(q_i^h . k_j^h / sqrt(d_h)) v_j^h;
    x_i <- x_i + MLP([x_i, m_i]) with MLP = Linear(2d, 2d) -> BN -> ReLU -> Linear(2d, d),
    the last Linear zero-initialised so the layer starts as the identity.
    """

    def __init__(self, dim: int, num_heads: int = 4):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"num_heads: must divide dim={dim}, got {num_heads}")
        self.dim = dim
        self.num_heads = num_heads
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(dim, dim)
        self.v = nn.Linear(dim, dim)
        self.mlp_in = nn.Linear(2 * dim, 2 * dim, bias=False)
        self.mlp_bn = nn.BatchNorm1d(2 * dim)
        self.mlp_out = nn.Linear(2 * dim, dim)
        nn.init.zeros_(self.mlp_out.weight)
        nn.init.zeros_(self.mlp_out.bias)

    def message(self, x: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
        """The aggregated message m (B, N, d) for x (B, N, d), neighbours (N, k)."""
        b, n, d = x.shape
        h, dh = self.num_heads, d // self.num_heads
        q = self.q(x).view(b, n, h, dh)
        k = _gather(self.k(x), neighbours).view(b, n, -1, h, dh)  # (B, N, k, H, dh)
        v = _gather(self.v(x), neighbours).view(b, n, -1, h, dh)
        scores = torch.einsum("bnhc,bnkhc->bnhk", q, k) / dh**0.5
        attn = scores.softmax(dim=-1)
        return torch.einsum("bnhk,bnkhc->bnhc", attn, v).reshape(b, n, d)

    def forward(self, x: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
        """x (B, N, d), neighbours (N, k) -> (B, N, d)."""
        m = self.message(x, neighbours)
        y = self.mlp_in(torch.cat([x, m], dim=-1))  # (B, N, 2d)
        y = F.relu(self.mlp_bn(y.transpose(1, 2)).transpose(1, 2))
        return x + self.mlp_out(y)


def make_gnn_layer(kind: str, dim: int, num_heads: int) -> nn.Module:
    """A d -> d node update of the given kind (``"edgeconv"`` or ``"attention"``)."""
    if kind == "edgeconv":
        return EdgeConvLayer(dim, dim)
    if kind == "attention":
        return AttentionLayer(dim, num_heads)
    raise ValueError(f"gnn: expected 'edgeconv' or 'attention', got {kind!r}")
