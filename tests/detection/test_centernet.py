"""CenterNet detector (dkpmv/detection/centernet/): shapes, targets <-> decoding, loss,
BN fusion, preprocessing, and an overfit of a few synthetic images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dkpmv.detection.centernet import (
    OUTPUT_STRIDE,
    CenterNet,
    CenterNetConfig,
    CenterNetOutput,
    PreprocessConfig,
    box_nms,
    centernet_loss,
    decode_output,
    encode_targets,
    preprocess_images,
)
from dkpmv.eval.detection_metrics import DetectionAccumulator

MICRO = CenterNetConfig(stem_width=8, widths=(8, 16, 16, 16), depths=(1, 1, 1, 1),
                        kernel_size=3, fpn_width=16, head_width=16)


def _batch(targets) -> dict[str, torch.Tensor]:
    """Per-image targets stacked into (B, ...) tensors, as the DataLoader collates them."""
    return {name: torch.from_numpy(np.stack([getattr(t, name) for t in targets]))
            for name in ("heatmap", "weight", "size", "offset", "reg_mask")}


def _perfect_output(targets, eps: float = 1e-4) -> CenterNetOutput:
    """Logits / regressions that reproduce the targets exactly (decoding test oracle)."""
    heat = torch.from_numpy(np.clip(targets.heatmap, eps, 1 - eps))[None]
    return CenterNetOutput(heatmap=torch.logit(heat).double(),
                           size=torch.from_numpy(targets.size)[None].double(),
                           offset=torch.from_numpy(targets.offset)[None].double())


def test_forward_shapes_and_input_checks():
    net = CenterNet(MICRO)
    out = net(torch.zeros(2, 1, 64, 96))
    assert out.heatmap.shape == (2, 1, 16, 24)
    assert out.size.shape == out.offset.shape == (2, 2, 16, 24)
    # bias init: prior probability 0.1 everywhere
    assert torch.sigmoid(out.heatmap).mean().item() == pytest.approx(0.1, abs=0.05)
    with pytest.raises(ValueError, match="multiples of 32"):
        net(torch.zeros(1, 1, 60, 96))
    with pytest.raises(ValueError, match=r"x: expected shape \(B, 1"):
        net(torch.zeros(1, 3, 64, 64))
    with pytest.raises(ValueError, match="CenterNetConfig.widths"):
        CenterNetConfig(widths=(8, 8))


def test_encode_decode_round_trip_is_exact():
    boxes = np.array([[10.3, 20.7, 50.1, 44.9], [60.5, 5.25, 95.5, 40.0],
                      [-0.5, 30.0, 14.0, 63.5]])
    t = encode_targets(boxes, (128, 64), CenterNetConfig())
    assert t.heatmap.shape == (1, 16, 32) and t.size.shape == (2, 16, 32)
    assert t.num_objects == 3 and t.heatmap.max() == 1.0 and (t.heatmap == 1).sum() == 3
    peaks = t.reg_mask == 1
    assert peaks.sum() == 3 and np.all((t.offset[:, peaks] >= 0) & (t.offset[:, peaks] < 1))
    # dense regression: the cells around a centre carry the vector to it and its size
    assert (t.reg_mask > 0).sum() > 3 * 3 and t.reg_mask.max() == 1.0
    det = decode_output(_perfect_output(t), score_threshold=0.5, image_size=(128, 64))[0]
    assert len(det.boxes) == 3
    order = np.lexsort((det.boxes[:, 1], det.boxes[:, 0]))
    ref = boxes[np.lexsort((boxes[:, 1], boxes[:, 0]))]
    np.testing.assert_allclose(det.boxes[order], ref, atol=1e-5)
    assert np.all(det.scores > 0.99) and det.labels.tolist() == [0, 0, 0]


def test_centre_cell_convention():
    """A box centred on pixel (5.5, 9.5) lies at grid coordinate (6/4, 10/4): cell (1, 2),
    offset (0.5, 0.5)."""
    t = encode_targets(np.array([[1.5, 5.5, 9.5, 13.5]]), (32, 32), CenterNetConfig())
    assert t.reg_mask[2, 1] == 1.0 and t.heatmap[0, 2, 1] == 1.0
    np.testing.assert_allclose(t.offset[:, 2, 1], [0.5, 0.5])
    np.testing.assert_allclose(t.size[:, 2, 1], np.log([8 / OUTPUT_STRIDE, 8 / OUTPUT_STRIDE]))
    # a 40-px box centred on (21.5, 21.5): grid (5.5, 5.5); its neighbour cell (x 6, y 5)
    # regresses the vector to the centre, (-0.5, 0.5), and the same size
    t = encode_targets(np.array([[1.5, 1.5, 41.5, 41.5]]), (64, 64), CenterNetConfig())
    assert t.reg_mask[5, 5] == 1.0 and 0.3 <= t.reg_mask[5, 6] < 1.0
    np.testing.assert_allclose(t.offset[:, 5, 6], [-0.5, 0.5])
    np.testing.assert_allclose(t.size[:, 5, 6], np.log([10.0, 10.0]))
    assert t.reg_mask[5, 10] == 0.0 and t.offset[:, 5, 10].tolist() == [0.0, 0.0]


def test_ignore_regions_zero_the_weight_but_keep_positive_peaks():
    cfg = CenterNetConfig()
    pos = np.array([[10.0, 10.0, 30.0, 30.0]])
    ign = np.array([[40.0, 10.0, 60.0, 30.0], [12.0, 12.0, 28.0, 28.0]])
    t = encode_targets(pos, (64, 64), cfg, ignore_boxes=ign)
    assert t.num_objects == 1
    assert t.weight[0, 5, 12] == 0.0                    # the first ignored object's centre
    assert t.heatmap[0, 5, 5] == 1.0 and t.weight[0, 5, 5] == 1.0  # positive peak kept
    assert t.weight[0, 15, 0] == 1.0                    # far away: ordinary negative
    assert t.heatmap[0, 5, 12] < 0.05                   # ignored objects are no positives


def test_loss_gradients_and_perfect_prediction():
    cfg = MICRO
    boxes = np.array([[8.0, 8.0, 40.0, 30.0]])
    t = encode_targets(boxes, (64, 64), cfg)
    targets = _batch([t])
    net = CenterNet(cfg)
    losses = centernet_loss(net(torch.zeros(1, 1, 64, 64)), targets, cfg)
    assert losses.total.item() > 0 and losses.num_objects == 1
    losses.total.backward()
    grads = [p.grad for p in net.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    perfect = _perfect_output(t, eps=1e-6)
    p = centernet_loss(CenterNetOutput(perfect.heatmap.float(), perfect.size.float(),
                                       perfect.offset.float()), targets, cfg)
    # the penalty-reduced focal loss is not 0 at p = y off the peaks, but small
    assert p.size.item() < 1e-6 and p.offset.item() < 1e-6
    assert p.heatmap.item() < 0.05 * losses.heatmap.item()
    assert set(p.as_dict("t/")) == {"t/total", "t/heatmap", "t/size", "t/offset"}


def test_box_nms_and_decoding_nms():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30]], float)
    assert box_nms(boxes, np.array([0.8, 0.9, 0.5]), 0.5).tolist() == [1, 2]
    assert box_nms(boxes, np.array([0.8, 0.9, 0.5]), 0.95).tolist() == [1, 0, 2]


def test_fused_network_matches():
    torch.manual_seed(0)
    net = CenterNet(MICRO)
    net.train()
    for _ in range(3):  # move the BN running statistics away from identity
        net(torch.randn(2, 1, 64, 64))
    net.eval()
    x = torch.randn(1, 1, 64, 64)
    with torch.no_grad():
        ref = net(x)
        fused = net.fuse()(x)
    torch.testing.assert_close(fused.heatmap, ref.heatmap, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(fused.size, ref.size, atol=1e-4, rtol=1e-4)


def test_preprocess_pads_converts_and_rescales():
    pre = PreprocessConfig(grayscale=True, train_width=64)
    rgb = np.zeros((40, 128, 3), np.uint8)
    rgb[..., 0] = 255
    b = preprocess_images([rgb], pre)
    assert b.scale == 0.5 and b.sizes == [(64, 20)]
    assert b.tensor.shape == (1, 1, 32, 64)
    gray_red = round(0.299 * 255)
    assert b.tensor[0, 0, 0, 0].item() == pytest.approx((gray_red / 255 - 0.5) / 0.25, abs=0.02)
    assert b.tensor[0, 0, 31, 0].item() == pytest.approx(-2.0)  # padding = black
    b = preprocess_images([np.zeros((40, 50), np.uint8)], PreprocessConfig(grayscale=False),
                          scale=1.0)
    assert b.tensor.shape == (1, 3, 64, 64)


def _blob_images(n: int, rng: np.random.Generator, size=(64, 64)):
    """Gray images with 2-3 bright rectangles / ellipses and their boxes."""
    images, boxes = [], []
    W, H = size
    for _ in range(n):
        img = np.full((H, W), 40, np.uint8)
        bs = []
        for k in range(int(rng.integers(2, 4))):
            for _ in range(50):  # non-overlapping placement
                w, h = rng.integers(10, 22, 2)
                x0, y0 = rng.integers(0, W - w), rng.integers(0, H - h)
                b = np.array([x0 - 0.5, y0 - 0.5, x0 + w - 0.5, y0 + h - 0.5])
                if all(b[0] > c[2] + 2 or c[0] > b[2] + 2 or b[1] > c[3] + 2 or c[1] > b[3] + 2
                       for c in bs):
                    break
            if k % 2:
                img[y0:y0 + h, x0:x0 + w] = 220
            else:
                cv2.ellipse(img, (int(x0 + w // 2), int(y0 + h // 2)), (int(w // 2), int(h // 2)),
                            0, 0, 360, 200, -1)
                ys, xs = np.nonzero(img[y0:y0 + h, x0:x0 + w] == 200)
                b = np.array([x0 + xs.min() - 0.5, y0 + ys.min() - 0.5, x0 + xs.max() + 0.5,
                              y0 + ys.max() + 0.5])
            bs.append(b)
        images.append(img)
        boxes.append(np.array(bs))
    return images, boxes


def test_overfit_a_batch_reaches_ap50_one():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    cfg = MICRO
    pre = PreprocessConfig()
    images, boxes = _blob_images(4, rng)
    x = preprocess_images(images, pre, scale=1.0).tensor
    targets = _batch([encode_targets(b, (64, 64), cfg) for b in boxes])
    net = CenterNet(cfg)
    first, last = _fit(net, x, targets, cfg)
    assert last < 0.2 * first
    s = _summary(net, x, boxes)
    assert s.ap50 == 1.0 and s.recall == 1.0


def _fit(net, x, targets, cfg, steps: int = 250) -> tuple[float, float]:
    """Adam at 1e-2 on one batch: (first, last) total loss."""
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    losses = []
    for _ in range(steps):
        loss = centernet_loss(net(x), targets, cfg)
        losses.append(loss.total.item())
        opt.zero_grad()
        loss.total.backward()
        opt.step()
    return losses[0], losses[-1]


def _summary(net, x, boxes):
    """Detection summary of the network on its training batch (score threshold 0.3)."""
    net.eval()
    with torch.no_grad():
        dets = decode_output(net(x), score_threshold=0.05, nms_iou=0.7, image_size=(64, 64))
    acc = DetectionAccumulator(score_threshold=0.3)
    for d, gt in zip(dets, boxes):
        acc.add_view(d.boxes, d.scores, gt)
    return acc.summary()


ORIGIN = CenterNetConfig(**{**MICRO.__dict__, "center": "origin"})


def test_origin_centres_encode_and_decode_the_visible_boxes_exactly():
    """center='origin': the peaks mark the given points (e.g. projected object origins, here
    off the boxes' centres, one outside the image), and decoding peak + offset + shift gives
    back the visible boxes."""
    boxes = np.array([[10.3, 20.7, 50.1, 44.9], [60.5, 5.25, 95.5, 40.0],
                      [-0.5, 30.0, 14.0, 63.5]])
    centres = np.array([[22.0, 40.0], [90.0, 10.0], [-6.0, 50.0]])
    t = encode_targets(boxes, (128, 64), ORIGIN, centres=centres)
    peaks = np.argwhere(t.heatmap[0] == 1.0)                       # (row, col) cells
    clipped = np.clip(centres, -0.5, [127.5, 63.5])
    expected = np.floor((clipped + 0.5) / OUTPUT_STRIDE).astype(int)[:, ::-1]
    assert sorted(map(tuple, peaks)) == sorted(map(tuple, expected))
    # the shift points from the peak's point to the box centre, in cells
    r, c = expected[0]
    np.testing.assert_allclose(t.shift[:, r, c],
                               ((boxes[0, :2] + boxes[0, 2:]) / 2 - clipped[0]) / OUTPUT_STRIDE,
                               rtol=1e-6)
    out = _perfect_output(t)
    out.shift = torch.from_numpy(t.shift)[None].double()
    det = decode_output(out, score_threshold=0.5, image_size=(128, 64))[0]
    order = np.lexsort((det.boxes[:, 1], det.boxes[:, 0]))
    ref = boxes[np.lexsort((boxes[:, 1], boxes[:, 0]))]
    np.testing.assert_allclose(det.boxes[order], ref, atol=1e-5)
    # box mode ignores the centres and has no shift to regress
    assert np.all(encode_targets(boxes, (128, 64), MICRO, centres=centres).shift == 0)


def test_origin_centres_are_required_and_the_head_has_a_shift():
    boxes = np.array([[8.0, 8.0, 40.0, 30.0]])
    with pytest.raises(ValueError, match=r"centres: expected finite \(1, 2\) projected origins"):
        encode_targets(boxes, (64, 64), ORIGIN)
    with pytest.raises(ValueError, match="ignore_centres"):
        encode_targets(boxes, (64, 64), ORIGIN, centres=[[20.0, 20.0]], ignore_boxes=boxes)
    with pytest.raises(ValueError, match="CenterNetConfig.center"):
        CenterNetConfig(center="middle")
    net = CenterNet(ORIGIN)
    out = net(torch.zeros(1, 1, 64, 64))
    assert out.shift.shape == (1, 2, 16, 16)
    assert CenterNet(MICRO)(torch.zeros(1, 1, 64, 64)).shift is None
    t = encode_targets(boxes, (64, 64), ORIGIN, centres=[[20.0, 25.0]])
    targets = {**_batch([t]), "shift": torch.from_numpy(t.shift)[None]}
    losses = centernet_loss(out, targets, ORIGIN)
    assert losses.shift.item() > 0 and "shift" in losses.as_dict()
    losses.total.backward()
    assert net.reg_out.bias.grad[4:].abs().sum() > 0   # the shift channels learn
    with pytest.raises(ValueError, match="'shift' entry"):
        centernet_loss(net(torch.zeros(1, 1, 64, 64)), _batch([t]), ORIGIN)


def test_overfit_a_batch_with_origin_centres():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    images, boxes = _blob_images(4, rng)
    # points inside each box but off its centre, as a half-hidden part's origin would be
    centres = [b[:, :2] + (b[:, 2:] - b[:, :2]) * np.array([0.3, 0.6]) for b in boxes]
    x = preprocess_images(images, PreprocessConfig(), scale=1.0).tensor
    ts = [encode_targets(b, (64, 64), ORIGIN, centres=c) for b, c in zip(boxes, centres)]
    targets = {**_batch(ts), "shift": torch.from_numpy(np.stack([t.shift for t in ts]))}
    net = CenterNet(ORIGIN)
    _fit(net, x, targets, ORIGIN)
    assert _summary(net, x, boxes).ap50 == 1.0
