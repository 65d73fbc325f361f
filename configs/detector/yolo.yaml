# Ultralytics YOLO11 (optional extra: pip install 'dkpmv[yolo]'), trained on the export of
# scripts/export_yolo.py (class = BOP obj_id - 1). Fields and defaults: see
# dkpmv.detection.yolo.YoloDetectorConfig (the schema yolo_schema, dkpmv.schemas);
# detector.config.weights is required: detector.config.weights=<best.pt>.
defaults:
  - yolo_schema
  - _self_
