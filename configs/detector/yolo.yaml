# Ultralytics YOLO11 (optional extra: pip install 'dkpmv[yolo]'), trained on the export of
# scripts/export_yolo.py (class = BOP obj_id - 1). dkpmv.detection.yolo.YoloDetectorConfig
# (conf 0.25, iou 0.7, imgsz 1280, max_det 300, device null = CUDA when present,
# filter_class true: only the scene's object class). The schema yolo_schema (dkpmv.schemas)
# holds the dataclass defaults, config.weights ??? (required: detector.config.weights=<best.pt>).
defaults:
  - yolo_schema
  - _self_
