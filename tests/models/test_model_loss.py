"""KeypointNet-SAT loss: ROI BCE on all keypoints, per-level code BCE masked by GT ROI."""

import math

import pytest
import torch

from dkpmv.models import KeypointNetOutput, LossConfig, keypoint_loss


def _output(roi_logits, bit_logits, mask_logits=None) -> KeypointNetOutput:
    b, n = roi_logits.shape
    return KeypointNetOutput(
        roi_logits=roi_logits, bit_logits=bit_logits,
        keypoints_crop=torch.zeros(b, n, 2), confidence=torch.zeros(b, n),
        mask_logits=mask_logits, bits=(bit_logits > 0).float(), sample_points=[],
    )


def _bce(logit: float, target: float) -> float:
    p = 1 / (1 + math.exp(-logit))
    return -(target * math.log(p) + (1 - target) * math.log(1 - p))


def test_hand_example_masks_codes_by_roi():
    roi_logits = torch.tensor([[2.0, -1.0, 0.5]])
    bit_logits = torch.tensor([[
        [[1.0, -2.0], [0.0, 3.0]],   # kp 0 (in crop)
        [[5.0, 5.0], [5.0, 5.0]],    # kp 1 (out of crop: its wrong bits must not count)
        [[-1.0, 0.5], [2.0, -0.5]],  # kp 2 (in crop)
    ]])
    codes = torch.tensor([[
        [[1.0, 0.0], [1.0, 1.0]],
        [[0.0, 0.0], [0.0, 0.0]],
        [[0.0, 1.0], [1.0, 0.0]],
    ]])
    roi = torch.tensor([[1.0, 0.0, 1.0]])
    out = keypoint_loss(_output(roi_logits, bit_logits), {"roi": roi, "codes": codes})
    want_roi = (_bce(2.0, 1) + _bce(-1.0, 0) + _bce(0.5, 1)) / 3
    assert out.roi.item() == pytest.approx(want_roi, rel=1e-6)
    for level in range(2):
        terms = [_bce(bit_logits[0, i, a, level].item(), codes[0, i, a, level].item())
                 for i in (0, 2) for a in (0, 1)]
        assert out.code_per_level[level].item() == pytest.approx(sum(terms) / 4, rel=1e-6)
    assert out.mask is None
    assert out.total.item() == pytest.approx(want_roi + out.code_per_level.sum().item(),
                                             rel=1e-6)
    logged = out.as_dict()
    assert set(logged) == {"loss/total", "loss/roi", "loss/code", "loss/code_level_1",
                           "loss/code_level_2"}


def test_weights_and_mask_term():
    g = torch.Generator().manual_seed(0)
    b, n, L, hm = 2, 5, 3, 4
    out = _output(torch.randn(b, n, generator=g), torch.randn(b, n, 2, L, generator=g),
                  torch.randn(b, 2, hm, hm, generator=g))
    batch = {
        "roi": torch.ones(b, n),
        "codes": torch.randint(0, 2, (b, n, 2, L), generator=g).float(),
        "mask_visible": torch.zeros(b, hm, hm),
        "mask_full": torch.ones(b, hm, hm),
    }
    base = keypoint_loss(out, batch)
    assert base.mask is not None
    cfg = LossConfig(roi_weight=2.0, code_weight=0.5, level_weights=[1.0, 0.0, 3.0],
                     mask_weight=0.25)
    w = keypoint_loss(out, batch, cfg)
    want = (2.0 * base.roi + 0.5 * (base.code_per_level[0] + 3 * base.code_per_level[2])
            + 0.25 * base.mask)
    torch.testing.assert_close(w.total, want)
    with pytest.raises(ValueError, match="level_weights"):
        keypoint_loss(out, batch, LossConfig(level_weights=[1.0]))
    del batch["mask_full"]
    with pytest.raises(ValueError, match="mask_full"):
        keypoint_loss(out, batch)


def test_no_keypoint_in_crop_gives_zero_code_loss():
    out = _output(torch.zeros(1, 4), torch.randn(1, 4, 2, 3))
    res = keypoint_loss(out, {"roi": torch.zeros(1, 4), "codes": torch.ones(1, 4, 2, 3)})
    assert torch.all(res.code_per_level == 0)


def test_bad_batch_shapes_raise():
    out = _output(torch.zeros(2, 4), torch.zeros(2, 4, 2, 3))
    with pytest.raises(ValueError, match="codes"):
        keypoint_loss(out, {"roi": torch.zeros(2, 4), "codes": torch.zeros(2, 4, 2, 4)})
    with pytest.raises(ValueError, match="roi"):
        keypoint_loss(out, {"codes": torch.zeros(2, 4, 2, 3)})


def _random_batch(b=3, n=6, levels=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    roi_logits = torch.randn(b, n, generator=g)
    bit_logits = torch.randn(b, n, 2, levels, generator=g, requires_grad=True)
    roi = (torch.rand(b, n, generator=g) > 0.3).float()
    codes = (torch.rand(b, n, 2, levels, generator=g) > 0.5).float()
    return _output(roi_logits, bit_logits), {"roi": roi, "codes": codes}


def test_min_over_group_loss_takes_each_crops_best_relabelling():
    """``relabelings``: each crop is scored against its best relabelled targets, so targets
    relabelled by any group element give the loss of the matching (identity) targets, and
    an identity-only group is the plain loss."""
    out, batch = _random_batch()
    n = batch["roi"].shape[1]
    cyc = torch.stack([torch.roll(torch.arange(n), k) for k in range(3)])  # a cyclic group
    plain = keypoint_loss(out, batch).total
    assert keypoint_loss(out, batch, relabelings=torch.arange(n)[None]).total == plain
    # Crop 1's targets permuted by the inverse of element 2: relabelling them by element 2
    # (keypoint j takes keypoint cyc[2, j]'s targets) recovers the originals.
    inv = torch.argsort(cyc[2])
    moved = {"roi": batch["roi"].clone(), "codes": batch["codes"].clone()}
    moved["roi"][1] = batch["roi"][1][inv]
    moved["codes"][1] = batch["codes"][1][inv]
    assert keypoint_loss(out, moved).total > keypoint_loss(out, moved, relabelings=cyc).total
    best = keypoint_loss(out, moved, relabelings=cyc).total
    assert best <= plain + 1e-6  # crop 1 can take its original targets back
    best.backward()
    assert out.bit_logits.grad is not None and out.bit_logits.grad.abs().sum() > 0


def test_min_over_group_loss_checks_its_arguments():
    out, batch = _random_batch()
    with pytest.raises(ValueError, match="relabelings"):
        keypoint_loss(out, batch, relabelings=torch.arange(5)[None])
    with pytest.raises(ValueError, match="loss.symmetry"):
        LossConfig(symmetry="both")
