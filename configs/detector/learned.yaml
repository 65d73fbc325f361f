# The built-in CenterNet detector (torch only; dkpmv/detection/centernet/), one network
# per object, trained with scripts/train_detector.py; tables made with it say detector=learned.
# hydra.utils.instantiate(cfg.detector) -> LearnedDetector(config=LearnedDetectorConfig(...)).
# Fields and defaults: see dkpmv.detection.learned.LearnedDetectorConfig (the schema
# learned_schema, dkpmv.schemas); change one with detector.config.<field>=...
defaults:
  - learned_schema
  - _self_
