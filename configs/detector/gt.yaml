# Ground-truth boxes (masks when the scene has them, else the projected model), optionally
# with simulated detector errors; tables made with it must say detector=gt (scores are
# optimistic). hydra.utils.instantiate(cfg.detector) -> GtDetector(config=GtDetectorConfig(...)).
# Fields and defaults: see dkpmv.detection.gt.GtDetectorConfig (the schema gt_schema,
# dkpmv.schemas); change one with detector.config.<field>=..., e.g.
# detector.config.jitter_scale=0.1 detector.config.miss_rate=0.05.
defaults:
  - gt_schema
  - _self_
