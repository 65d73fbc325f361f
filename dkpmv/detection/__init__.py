"""Detectors: per-view 2D boxes (+ class, score) behind one interface.

- :mod:`dkpmv.detection.base`: ``Detection``, ``DetectionContext``, the ``Detector`` protocol.
- :mod:`dkpmv.detection.gt`: ``GtDetector`` (ground-truth boxes, optional simulated errors).
- :mod:`dkpmv.detection.learned`: ``LearnedDetector`` (the built-in CenterNet of
  :mod:`dkpmv.detection.centernet`, torch only, trained by scripts/train_detector.py) and
  the evaluation helpers ``view_ground_truth`` / ``assign_gt_instance_ids`` /
  ``accumulate_detections``; imported lazily (they need torch).
- :mod:`dkpmv.detection.yolo`: ``YoloDetector`` (Ultralytics YOLO11, optional extra ``yolo``,
  imported lazily).
- :mod:`dkpmv.detection.yolo_export`: the synthetic set in YOLO format (scripts/export_yolo.py).
"""

from dkpmv.detection.base import Detection, DetectionContext, Detector, detections_to_arrays

__all__ = ["Detection", "DetectionContext", "Detector", "detections_to_arrays"]
