"""The network can fit a fixed batch of 8 crops: codes are learnable end to end."""

import time

import pytest
import torch
from model_helpers import random_keypoints, small_config

from dkpmv.geometry.codes import encode_locations
from dkpmv.models import KeypointNetSAT, LossConfig, keypoint_loss


def _overfit(cfg, steps: int, lr: float = 3e-3, seed: int = 0):
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    model = KeypointNetSAT(cfg, random_keypoints(cfg.num_keypoints, seed))
    b, n, s = 8, cfg.num_keypoints, cfg.crop_size
    images = torch.randn(b, 3, s, s, generator=g)
    uv = torch.rand(b, n, 2, generator=g) * s - 0.5
    roi = (torch.rand(b, n, generator=g) > 0.2).float()
    codes = torch.from_numpy(encode_locations(uv.double().numpy(), s, cfg.levels)).float()
    batch = {"roi": roi, "codes": codes}
    if cfg.mask_head:
        batch["mask_visible"] = torch.zeros(b, s // 4, s // 4)
        batch["mask_full"] = torch.zeros(b, s // 4, s // 4)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    model.train()
    for _ in range(steps):
        out = model(images, batch["codes"])
        loss = keypoint_loss(out, batch, LossConfig())
        opt.zero_grad()
        loss.total.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        out = model(images)
    inside = roi.bool()
    bit_err = (out.bits != batch["codes"]).any(-1).any(-1)[inside].float().mean().item()
    cell = s / 2**cfg.levels
    centre = (torch.floor((uv + 0.5) / cell) + 0.5) * cell - 0.5
    px_err = (out.keypoints_crop - centre).norm(dim=-1)[inside]
    roi_acc = ((out.roi_logits > 0).float() == roi).float().mean().item()
    return bit_err, px_err, roi_acc


def test_small_model_overfits_8_crops():
    t0 = time.perf_counter()
    bit_err, px_err, roi_acc = _overfit(small_config(gnn="attention"), steps=250)
    # Fraction of in-crop keypoints with any wrong bit, after 250 Adam steps.
    assert bit_err <= 0.01, (bit_err, time.perf_counter() - t0)
    assert px_err.median().item() == 0.0
    assert roi_acc == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("gnn,teacher", [("edgeconv", False), ("attention", True)])
def test_tiny_sized_model_overfits_8_crops(gnn, teacher):
    cfg = small_config(crop_size=128, levels=5, initial_bits=3, num_keypoints=64,
                       stem_width=16, widths=[16, 32, 64, 128], decoder_widths=[64, 32, 32],
                       node_dim=64, knn=20, initial_gnn_layers=2, gnn=gnn,
                       teacher_forcing=teacher, mask_head=True)
    bit_err, px_err, roi_acc = _overfit(cfg, steps=400)
    assert bit_err <= 0.01
    assert px_err.median().item() == 0.0
    assert roi_acc == 1.0
