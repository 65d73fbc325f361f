# KeypointNet training labels, a PNG grid of crops with their keypoints drawn:
#   python scripts/show_dataset.py object=gear num=16
#   python scripts/show_dataset.py object=zigzag model=full clean=true sat=false
#   python scripts/show_dataset.py obj_dir=data/synthetic/Gear_synthetic out=/tmp/gear.png
# Crop size, keypoints and levels come from the model config (model=tiny as in training).
# Schema (fields and defaults): dkpmv.show_dataset.ShowDatasetConfig.
defaults:
  - show_dataset_schema
  - object: gear
  - model: tiny
  - paths: default      # root=<paths.data_root>/synthetic, meshes: paths.models_root
  - _self_

hydra:
  run:
    dir: ${paths.outputs_root}/show_dataset/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
