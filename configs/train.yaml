# Train KeypointNet-SAT for one object on its synthetic training set:
#   python scripts/train.py object=gear
#   python scripts/train.py object=zigzag model=tiny trainer.max_steps=2000 \
#       data.num_keypoints=128 sat=false gnn=edgeconv
# Continue a run:  python scripts/train.py object=gear run_dir=<run> resume=true
#                  (or resume=<path/to/last.pt>); 2 processes: torchrun --nproc_per_node=2 scripts/train.py ...
# Schema: dkpmv.train.TrainConfig (a typo in trainer.* / data.* / loss.* fails at composition).
defaults:
  - train_schema
  - object: gear
  - model: tiny
  - sensor: ensenso
  - _self_

sat: true            # symmetry-aware (canonical-pose) labels for symmetric objects
gnn: attention       # attention | edgeconv: the keypoint graph's node update (model.gnn: ${gnn})
resume: false        # false | true (<run_dir>/last.pt) | <path to a checkpoint>
run_dir: null        # stable output folder; null = the Hydra run dir below

trainer:
  max_steps: 20000
  batch_size: 32
  lr: 1.0e-3
  weight_decay: 1.0e-4
  warmup_steps: 500
  min_lr_ratio: 0.01
  grad_clip: 5.0
  amp: true              # CUDA only; CPU trains in float32
  amp_dtype: bfloat16
  num_workers: 2
  num_threads: null      # torch intra-op threads; null = torch default (1 on a busy CPU)
  log_every: 20
  val_every: 500
  ckpt_every: 500
  max_time_min: null     # wall-clock budget of this invocation (minutes)
  stop_at_step: null
  seed: 0
  device: auto           # cuda when present, else cpu

data:
  root: data/synthetic   # holds <Obj>_synthetic/ (rendered first when missing)
  models_root: null      # real ROBI <Obj>.stl meshes; null = procedural CAD models
  num_keypoints: null    # null = model.num_keypoints
  crop_size: null        # null = model.crop_size
  val_fraction: 0.1      # fraction of scenes held out
  min_visibility: 0.3

hydra:
  run:
    dir: outputs/train/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
