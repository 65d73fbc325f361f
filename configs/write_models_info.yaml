# Export the catalogue's meshes and BOP models_info.json (scripts/write_models_info.py):
#   python scripts/write_models_info.py out_dir=data/models
#   python scripts/write_models_info.py out_dir=/tmp/m objects=[gear,zigzag] paths.models_root=/data/robi/models
# Schema dkpmv.objects.config.WriteModelsInfoConfig holds the defaults (not restated here):
# out_dir=<paths.data_root>/models, objects=every catalogue object; the meshes are
# paths.models_root's real ones when set, else the procedural CAD models.
defaults:
  - write_models_info_schema
  - paths: default
  - _self_

hydra:
  run:
    dir: ${paths.outputs_root}/write_models_info/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
