# Train the built-in CenterNet detector (dkpmv/detection/centernet/) for one object on its
# synthetic training set (whole views, random scale/rotation/flip canvases):
#   python scripts/train_detector.py object=gear
#   python scripts/train_detector.py object=gear trainer.max_time_min=20 trainer.num_threads=1
# Continue a run:  python scripts/train_detector.py object=gear run_dir=<run> resume=true
# Use it:          cp <run>/best.pt weights/detector_gear.pt; eval_robi ... detector=learned
# Schema: dkpmv.training.detector_config.TrainDetectorConfig (model.* = CenterNetConfig,
# trainer.* = DetectorTrainerConfig, data.* = DetectorDataConfig): its dataclass defaults
# are the settings, this file restates none of them, and a typo fails at composition.
defaults:
  - train_detector_schema
  - object: gear
  - sensor: ensenso
  - paths: default      # data.root=<paths.data_root>/synthetic, meshes: paths.models_root
  - _self_

hydra:
  run:
    dir: ${paths.outputs_root}/train_detector/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train_detector/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
