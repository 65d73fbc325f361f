"""Detector validation: pooled AP50 / recall / precision on full held-out views
(:mod:`dkpmv.eval.detection_metrics`) and the TensorBoard panels of the first views."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from dkpmv.detection.centernet import CenterNet, PreprocessConfig, decode_output, preprocess_images
from dkpmv.eval.detection_metrics import DetectionAccumulator, DetectionSummary, valid_gt_mask
from dkpmv.training.detector_samples import frame_ground_truth

__all__ = ["draw_detection_panels", "evaluate_detector"]


@torch.no_grad()
def evaluate_detector(model: CenterNet, frames: Sequence[tuple[Path, Any]],
                      preprocess: PreprocessConfig, *, valid_visibility: float = 0.75,
                      score_threshold: float = 0.3, min_score: float = 0.05,
                      nms_iou: float | None = 0.7, max_views: int | None = None,
                      panels: int = 0, device: torch.device | str | None = None
                      ) -> tuple[DetectionSummary, np.ndarray | None]:
    """Pooled AP50 / recall / precision of ``model`` on full synthetic views.

    Args:
        model: the detector (run in eval mode, its mode restored afterwards).
        frames: ``(obj_dir, SyntheticFrame)`` pairs; ground truth from their masks.
        preprocess: input normalisation (no resizing: views at their native size).
        valid_visibility: objects with visibility > this are the positives; the others
            are ignore regions (:mod:`dkpmv.eval.detection_metrics`).
        score_threshold: of the reported recall / precision.
        min_score: decoding threshold (AP ranks every detection above it).
        nms_iou: box NMS after decoding (None = none).
        max_views: evaluate at most this many views.
        panels: also draw the first ``panels`` views (:func:`draw_detection_panels`).

    Returns:
        (summary, (P, H, W, 3) uint8 panels or None).
    """
    was_training = model.training
    model.eval()
    if device is None:
        device = next(model.parameters()).device
    acc = DetectionAccumulator(visibility_threshold=valid_visibility,
                               score_threshold=score_threshold)
    drawn = []
    try:
        for k, (_, frame) in enumerate(frames):
            if max_views is not None and k >= max_views:
                break
            image = frame.load_image(grayscale=preprocess.grayscale)
            gt, vis, _, _ = frame_ground_truth(frame.load_mask(), frame.instances)
            batch = preprocess_images([image], preprocess, scale=1.0)
            out = model(batch.tensor.to(device))
            det = decode_output(out, score_threshold=min_score, nms_iou=nms_iou,
                                image_size=batch.sizes[0])[0]
            acc.add_view(det.boxes, det.scores, gt, vis)
            if len(drawn) < panels:
                keep = det.scores >= score_threshold
                drawn.append(draw_detection_panels(
                    image, gt, valid_gt_mask(vis, valid_visibility), det.boxes[keep],
                    det.scores[keep]))
    finally:
        model.train(was_training)
    if acc.summary().num_views == 0:
        raise ValueError("frames: no validation views to evaluate")
    return acc.summary(), (np.stack(drawn) if drawn else None)


def draw_detection_panels(image: np.ndarray, gt_boxes: np.ndarray, gt_valid: np.ndarray,
                          boxes: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """One view with ground-truth boxes (green valid, yellow ignored) and detections (red,
    score printed); returns (H, W, 3) uint8 RGB."""
    rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    canvas = np.ascontiguousarray(rgb.copy())

    def rect(b, colour, thick):
        p0 = (int(round(b[0] + 0.5)), int(round(b[1] + 0.5)))
        p1 = (int(round(b[2] - 0.5)), int(round(b[3] - 0.5)))
        cv2.rectangle(canvas, p0, p1, colour, thick)

    for b, ok in zip(np.asarray(gt_boxes).reshape(-1, 4), np.asarray(gt_valid).reshape(-1)):
        if np.all(np.isfinite(b)):
            rect(b, (0, 220, 0) if ok else (230, 230, 0), 1)
    for b, s in zip(np.asarray(boxes).reshape(-1, 4), np.asarray(scores).reshape(-1)):
        rect(b, (255, 40, 40), 1)
        cv2.putText(canvas, f"{s:.2f}", (int(b[0]), max(int(b[1]) - 2, 8)),
                    cv2.FONT_HERSHEY_PLAIN, 0.7, (255, 40, 40), 1, cv2.LINE_AA)
    return canvas
