# Evaluate the multi-view pipeline with the ROBI protocol (DESIGN.md §1 step 6):
#   python scripts/eval_robi.py views=4 sensor=ensenso            # every object with a model
#   python scripts/eval_robi.py object=gear views=8 checkpoint=outputs/train/gear/<run>
#   python scripts/eval_robi.py data.robi_root=/data/ROBI data.models_root=/data/ROBI/models
#   python scripts/eval_robi.py -m views=4,8 sensor=ensenso,realsense   # Tables I/II
# Real ROBI is used when data.robi_root exists, else the embedded synthetic test set
# (rendered on first use). Schema: dkpmv.evaluate.EvalConfig.
defaults:
  - eval_schema
  - sensor: ensenso
  - detector: gt
  - matching: default
  - object: null        # null = every object; object=gear picks configs/object/gear.yaml
  - _self_

views: 4
view_seed: 0
# The first solver fills the main table; all run on the same detections, keypoints and
# tracks (Table V: ours with/without NO, Min3P with/without NO, per-view PnP fusion).
solvers: [dkpmv, dkpmv_no_refine, min3p, min3p_refine, pnp_fusion_refine]
checkpoint: null
checkpoints_dir: outputs/train
workers: 2
shard: 0
num_shards: 1
device: auto

data:
  robi_root: null
  synthetic_root: data/synthetic
  models_root: null
  render_if_missing: true
  test_scenes: 4
  test_views: 8
  test_seed: 100000
  render_scale: 0.5

protocol:
  visibility_threshold: 0.75
  visibility_aggregation: max   # max | mean | min over the chosen views
  add_mode: min_sym             # min_sym (min over symmetric GTs) | adds

pipeline:
  min_track_views: 2
  use_confidence_weights: true
  min_confidence: 0.0
  score: inlier_fraction

hydra:
  run:
    dir: outputs/eval/${sensor.name}_${views}views/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/eval/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${sensor.name}_${views}views_${hydra.job.num}
  job:
    chdir: false
