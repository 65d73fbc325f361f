# Estimate the poses in one multi-view scene and write poses JSON, BOP CSV and overlays:
#   python scripts/infer.py scene=data/synthetic/Gear/Scene_1 checkpoint=pretrained   # shipped weights
#   python scripts/infer.py scene=data/synthetic/Gear/Scene_1 checkpoint=outputs/train/gear/<run>
#   python scripts/infer.py scene=data/synthetic/Gear/Scene_1 keypoints=oracle   # GT keypoints
# The object comes from the checkpoint (keypoints=oracle, checkpoint=pretrained: from
# object=, else the scene's folder). Schema dkpmv.infer.InferConfig (its defaults are not
# restated here). Example overrides: views=4 (a seeded subset, view_seed), device=cpu,
# symmetric_fusion=true|false, pipeline.dedup=none (dkpmv.pipeline.PipelineConfig).
defaults:
  - infer_schema
  - paths: default     # paths.models_root=<ROBI meshes>, paths.weights=...
  - sensor: ensenso
  - detector: gt
  - matching: default
  - solver: dkpmv      # any configs/solver/<name>.yaml: solver=pnp_fusion_refine, ...
  - keypoints: network # network (checkpoint) | oracle (ground truth, configs/keypoints/oracle.yaml)
  - object: null       # keypoints=oracle / checkpoint=pretrained (default: the scene's folder)
  - _self_

hydra:
  run:
    dir: ${paths.outputs_root}/infer/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
