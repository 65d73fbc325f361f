"""Keypoint validation metrics (dkpmv/training/metrics.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dkpmv.geometry.codes import encode_locations
from dkpmv.geometry.crop import CropWindow
from dkpmv.geometry.transforms import make_transform, random_rotation
from dkpmv.models import KeypointNetOutput
from dkpmv.objects import get_object
from dkpmv.training.metrics import draw_keypoint_panels, evaluate_keypoints, symmetric_labels


class _Oracle(torch.nn.Module):
    """Returns prepared outputs batch after batch (tests the metric, not a network)."""

    def __init__(self, outputs):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.outputs = iter(outputs)

    def forward(self, images, teacher_codes=None):
        return next(self.outputs)


def _labels(obj, kp, K, T, window, levels):
    x = kp @ T[:3, :3].T + T[:3, 3]
    uv = x[:, :2] / x[:, 2:] * K[0, 0] + K[:2, 2]
    uvc = window.image_to_crop(uv)
    return uvc, window.contains_crop(uvc), encode_locations(uvc, window.size, levels)


def test_evaluate_keypoints_symmetry_aware():
    """Predictions = the raw pose's projections, labels = a symmetric equivalent: the plain
    error is large, the symmetry-aware one is zero; ROI and bits are scored too."""
    obj = get_object("gear")
    sym = obj.symmetry_transforms()
    assert len(sym) > 1
    kp = obj.keypoints(16)
    rng = np.random.default_rng(3)
    K = np.array([[500.0, 0, 160], [0, 500, 128], [0, 0, 1]])
    S, L, B = 64, 4, 3
    batch = {k: [] for k in ("image", "keypoints", "roi", "codes", "crop", "K", "T_cam_obj_raw")}
    preds, roi_pred, bits = [], [], []
    for _ in range(B):
        T = make_transform(random_rotation(rng), np.array([0.0, 0.0, 300.0]))
        window = CropWindow(160.0, 128.0, 90.0, S)
        uv_raw, in_raw, codes_raw = _labels(obj, kp, K, T, window, L)
        uv_lab, in_lab, codes_lab = _labels(obj, kp, K, T @ sym[1], window, L)
        batch["image"].append(np.zeros((3, S, S), np.float32))
        batch["keypoints"].append(uv_lab)
        batch["roi"].append(in_lab)
        batch["codes"].append(codes_lab)
        batch["crop"].append(window.as_array())
        batch["K"].append(K)
        batch["T_cam_obj_raw"].append(T)
        preds.append(uv_raw)
        roi_pred.append(in_raw)
        bits.append(codes_raw)
    batch = {k: torch.as_tensor(np.stack(v)).float() for k, v in batch.items()}
    out = KeypointNetOutput(
        roi_logits=torch.as_tensor(np.where(np.stack(roi_pred), 5.0, -5.0)).float(),
        bit_logits=torch.as_tensor(np.where(np.stack(bits) > 0, 5.0, -5.0)).float(),
        keypoints_crop=torch.as_tensor(np.stack(preds)).float(), confidence=torch.ones(B, 16),
        mask_logits=None, bits=torch.as_tensor(np.stack(bits)).float(), sample_points=[])
    metrics = evaluate_keypoints(_Oracle([out]), [batch], keypoints_3d=kp, symmetries=sym,
                                 panels=2)
    assert metrics.num_crops == B
    assert metrics.err_px_mean > 1.0
    assert metrics.sym_err_px_mean == pytest.approx(0.0, abs=1e-3)
    assert metrics.sym_within_1_cell == 1.0 and metrics.within_1_cell < 1.0
    assert metrics.sym_roi_accuracy == 1.0
    scale = 90.0 / S
    assert metrics.err_img_px_mean == pytest.approx(metrics.err_px_mean * scale, rel=1e-5)
    assert set(metrics.scalars()) >= {"err_px_mean", "sym_err_px_mean", "bit_accuracy/l0"}
    assert "panels" not in metrics.scalars()
    img = draw_keypoint_panels(**metrics.panels)
    assert img.shape == (2, 2 * S, 2 * S, 3) and img.dtype == np.uint8
    assert (img[..., 1] == 255).any()  # green ground-truth dots drawn

    plain = evaluate_keypoints(_Oracle([out]), [batch])
    assert plain.sym_err_px_mean is None
    assert plain.err_px_mean == pytest.approx(metrics.err_px_mean)


def test_symmetric_labels_project_every_equivalent_pose_into_the_crop():
    """Under the identity the labels are the plain projection (pixel centres at integers);
    a symmetry moves them; points behind the camera are outside."""
    obj = get_object("gear")
    sym = obj.symmetry_transforms()
    kp = obj.keypoints(16)
    K = np.array([[500.0, 0, 160], [0, 500, 128], [0, 0, 1]])
    T = make_transform(random_rotation(np.random.default_rng(1)), np.array([0.0, 0.0, 300.0]))
    window = CropWindow(160.0, 128.0, 90.0, 64)
    uv, inside = symmetric_labels(kp, sym[:2], T[None], K[None], window.as_array()[None])
    assert uv.shape == (1, 2, 16, 2) and inside.shape == (1, 2, 16)
    uv_lab, in_lab, _ = _labels(obj, kp, K, T, window, 4)
    np.testing.assert_allclose(uv[0, 0], uv_lab, atol=1e-9)
    np.testing.assert_array_equal(inside[0, 0], in_lab)
    np.testing.assert_allclose(uv[0, 1], _labels(obj, kp, K, T @ sym[1], window, 4)[0],
                               atol=1e-9)
    behind = T.copy()
    behind[2, 3] = -300.0
    _, inside_b = symmetric_labels(kp, sym[:1], behind[None], K[None], window.as_array()[None])
    assert not inside_b.any()
