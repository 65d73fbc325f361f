# Ground-truth boxes (masks when the scene has them, else the projected model), optionally
# with simulated detector errors. dkpmv.detection.gt.GtDetectorConfig; tables made with it
# must say detector=gt (scores are optimistic).
# hydra.utils.instantiate(cfg.detector) -> GtDetector(config=GtDetectorConfig(...)).
name: gt
_target_: dkpmv.detection.gt.GtDetector
config:
  _target_: dkpmv.detection.gt.GtDetectorConfig
  source: auto                  # auto | mask | projection
  min_visibility: 0.0           # drop instances whose visibility in the view is <= this
  min_mask_pixels: 20
  jitter_scale: 0.0             # std of log box-size factor per axis
  jitter_shift: 0.0             # std of centre shift / box size
  miss_rate: 0.0                # P(a true instance is missed in a view)
  false_positive_rate: 0.0      # expected false boxes per view (Poisson)
  true_score_range: [1.0, 1.0]
  false_score_range: [0.2, 0.8]
  seed: 0
