# Train the built-in CenterNet detector (dkpmv/detection/centernet.py) for one object on its
# synthetic training set (whole views, random scale/rotation/flip canvases):
#   python scripts/train_detector.py object=gear
#   python scripts/train_detector.py object=gear trainer.max_time_min=20 trainer.num_threads=1
# Continue a run:  python scripts/train_detector.py object=gear run_dir=<run> resume=true
# Use it:          cp <run>/best.pt weights/detector_gear.pt; eval_robi ... detector=learned
# Schema: dkpmv.train_detector.TrainDetectorConfig (model.* = CenterNetConfig; a typo fails
# at composition). YAML holds only what differs from the schema or matters most.
defaults:
  - train_detector_schema
  - object: gear
  - sensor: ensenso
  - _self_

resume: false        # false | true (<run_dir>/last.pt) | <path to a checkpoint>
run_dir: null        # stable output folder; null = the Hydra run dir below

model: {}            # CenterNetConfig overrides, e.g. model.widths=[24,48,72,96]

trainer:
  max_steps: 6000
  batch_size: 8
  lr: 2.0e-3
  warmup_steps: 200
  num_workers: 2
  num_threads: null      # torch intra-op threads; null = torch default (1 on a busy CPU)
  log_every: 20
  val_every: 500
  ckpt_every: 500
  max_time_min: null     # wall-clock budget (minutes); the LR schedule then follows it
  stop_at_step: null
  seed: 0
  device: auto           # cuda when present, else cpu

data:
  root: data/synthetic   # holds <Obj>_synthetic/ (rendered first when missing)
  val_fraction: 0.1      # fraction of scenes (piles) held out
  train_size: [256, 256] # (W, H) training canvas, px
  min_visibility: 0.3    # weaker instances are ignore regions of the heatmap loss
  valid_visibility: 0.75 # validation: objects more visible than this are the positives

hydra:
  run:
    dir: outputs/train_detector/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train_detector/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
