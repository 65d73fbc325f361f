# Estimate the poses in one multi-view scene and write poses JSON, BOP CSV and overlays:
#   python scripts/infer.py scene=data/synthetic/Gear/Scene_1 checkpoint=pretrained   # shipped weights
#   python scripts/infer.py scene=data/synthetic/Gear/Scene_1 checkpoint=outputs/train/gear/<run>
#   python scripts/infer.py scene=data/synthetic/Gear/Scene_1 keypoints=oracle   # GT keypoints
# The object comes from the checkpoint (keypoints=oracle, checkpoint=pretrained: from
# object=, else the scene's folder). Plain keys, read by dkpmv.infer.infer_scene.
defaults:
  - sensor: ensenso
  - detector: gt
  - matching: default
  - solver: dkpmv      # any configs/solver/<name>.yaml: solver=pnp_fusion_refine, ...
  - keypoints: network # network (checkpoint) | oracle (ground truth, configs/keypoints/oracle.yaml)
  - object: null       # keypoints=oracle / checkpoint=pretrained (default: the scene's folder)
  - pipeline: default  # dkpmv.pipeline.PipelineConfig's fields and defaults, e.g. pipeline.dedup=none
  - _self_

scene: null          # <root>/<Obj>/Scene_<k> in the ROBI test layout
checkpoint: null     # best.pt, a training run folder, or pretrained (weights/<object>.pt)
views: null          # null = every view of the scene; else a seeded subset of this size
view_seed: 0
models_root: null
device: auto
symmetric_fusion: auto   # auto | true | false: per-view SAT symmetry resolution (eval_robi.yaml)

hydra:
  run:
    dir: outputs/infer/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
