"""Detectors: per-view 2D boxes (+ class, score) behind one interface.

- :mod:`dkpmv.detection.base`: ``Detection``, ``DetectionContext``, the ``Detector`` protocol.
- :mod:`dkpmv.detection.gt`: ``GtDetector`` (ground-truth boxes, optional simulated errors).
- :mod:`dkpmv.detection.yolo`: ``YoloDetector`` (Ultralytics YOLO11, optional extra ``yolo``,
  imported lazily).
- :mod:`dkpmv.detection.yolo_export`: the synthetic set in YOLO format (scripts/export_yolo.py).
"""

from dkpmv.detection.base import Detection, DetectionContext, Detector, detections_to_arrays

__all__ = ["Detection", "DetectionContext", "Detector", "detections_to_arrays"]
