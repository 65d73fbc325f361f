# Ground-truth boxes (masks when the scene has them, else the projected model), optionally
# with simulated detector errors (dkpmv.detection.gt.GtDetectorConfig: source=auto, every
# error rate and jitter 0, scores 1); tables made with it must say detector=gt (scores are
# optimistic). hydra.utils.instantiate(cfg.detector) -> GtDetector(config=GtDetectorConfig(...)).
# The schema gt_schema (dkpmv.schemas) holds every field at its dataclass default; change one
# with detector.config.<field>=..., e.g. detector.config.jitter_scale=0.1 detector.config.miss_rate=0.05.
defaults:
  - gt_schema
  - _self_
