# Train KeypointNet-SAT for one object on its synthetic training set:
#   python scripts/train.py object=gear
#   python scripts/train.py object=zigzag model=tiny trainer.max_steps=2000 \
#       data.num_keypoints=128 sat=false gnn=edgeconv
# Continue a run:  python scripts/train.py object=gear run_dir=<run> resume=true
#                  (or resume=<path/to/last.pt>); 2 processes: torchrun --nproc_per_node=2 scripts/train.py ...
# Real ROBI meshes: paths.models_root=/data/ROBI/models (configs/paths/default.yaml).
# Schema: dkpmv.training.config.TrainConfig. Its dataclass defaults are the settings
# (sat, gnn, resume, run_dir; trainer.* = KeypointTrainerConfig, data.* = DataConfig,
# loss.* = LossConfig): this file restates none of them, and a typo fails at composition.
defaults:
  - train_schema
  - object: gear
  - model: tiny
  - sensor: ensenso
  - paths: default      # data.root=<paths.data_root>/synthetic, meshes: paths.models_root
  - _self_

hydra:
  run:
    dir: ${paths.outputs_root}/train/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
