# The built-in CenterNet detector (torch only; dkpmv/detection/centernet/), one network
# per object, trained with scripts/train_detector.py. dkpmv.detection.learned.LearnedDetectorConfig;
# tables made with it say detector=learned.
# hydra.utils.instantiate(cfg.detector) -> LearnedDetector(config=LearnedDetectorConfig(...)).
name: learned
_target_: dkpmv.detection.learned.LearnedDetector
config:
  _target_: dkpmv.detection.learned.LearnedDetectorConfig
  weights: pretrained           # weights/detector_<object>.pt of the scene's object, or a path
                                # ("{object}" in it becomes the object's short name)
  score_threshold: 0.3
  top_k: 100
  nms_iou: 0.7                  # box NMS after the peak NMS; null = off
  input_scale: null             # null = training width / view width (1 for half-res renders)
  device: auto                  # cuda when present
  fuse: true                    # fold BatchNorm into the convs (same outputs, faster)
  assign_gt_ids: false          # evaluation: label detections with GT ids (IoU >= 0.5)
