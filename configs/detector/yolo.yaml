# Ultralytics YOLO11 (optional extra: pip install 'dkpmv[yolo]'), trained on the export of
# scripts/export_yolo.py (class = BOP obj_id - 1). dkpmv.detection.yolo.YoloDetectorConfig.
name: yolo
_target_: dkpmv.detection.yolo.YoloDetector
config:
  _target_: dkpmv.detection.yolo.YoloDetectorConfig
  weights: ???                  # path to best.pt (required)
  conf: 0.25
  iou: 0.7
  imgsz: 1280
  max_det: 300
  device: null                  # null = CUDA when present
  filter_class: true            # keep only the scene's object class
