# The built-in CenterNet detector (torch only; dkpmv/detection/centernet/), one network
# per object, trained with scripts/train_detector.py. dkpmv.detection.learned.LearnedDetectorConfig
# (weights=pretrained: weights/detector_<object>.pt of the scene's object, or a path with
# "{object}" for the object's short name; score_threshold 0.3, top_k 100, nms_iou 0.7,
# input_scale null = training width / view width, device auto, fuse true, assign_gt_ids
# false); tables made with it say detector=learned.
# hydra.utils.instantiate(cfg.detector) -> LearnedDetector(config=LearnedDetectorConfig(...)).
# The schema learned_schema (dkpmv.schemas) holds the dataclass defaults: detector.config.<field>=...
defaults:
  - learned_schema
  - _self_
