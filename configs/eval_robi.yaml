# Evaluate the multi-view pipeline with the ROBI protocol (DESIGN.md §1 step 6):
#   python scripts/eval_robi.py views=4 sensor=ensenso            # every object with weights
#   python scripts/eval_robi.py views=4 checkpoint=pretrained      # the shipped weights only
#   python scripts/eval_robi.py object=gear views=8 checkpoint=outputs/train/gear/<run>
#   python scripts/eval_robi.py data.robi_root=/data/ROBI data.models_root=/data/ROBI/models
#   python scripts/eval_robi.py -m views=4,8 sensor=ensenso,realsense   # Tables I/II
#   python scripts/eval_robi.py keypoints=oracle object=gear views=4   # GT keypoints, no checkpoint
# Real ROBI is used when data.robi_root exists, else the embedded synthetic test set
# (rendered on first use). Schema: dkpmv.evaluate.EvalConfig.
defaults:
  - eval_schema
  - sensor: ensenso
  - detector: gt
  - matching: default
  - object: null        # null = every object; object=gear picks configs/object/gear.yaml
  - keypoints: network  # network (trained checkpoint) | oracle (ground truth, configs/keypoints)
  # Every shipped solver config, by name; `solvers` below picks the ones to run.
  # Change one: solver_configs.dkpmv.config.tau1_px=6; add one:
  # +solver@solver_configs.dkpmv_fast=dkpmv_fast 'solvers=[dkpmv,dkpmv_fast]'
  - /solver@solver_configs.dkpmv: dkpmv
  - /solver@solver_configs.dkpmv_no_refine: dkpmv_no_refine
  - /solver@solver_configs.min3p: min3p
  - /solver@solver_configs.min3p_refine: min3p_refine
  - /solver@solver_configs.pnp_fusion: pnp_fusion
  - /solver@solver_configs.pnp_fusion_refine: pnp_fusion_refine
  - _self_

views: 4
view_seed: 0
# The first solver fills the main table; all run on the same detections, keypoints and
# tracks (Table V: ours with/without NO, Min3P with/without NO, per-view PnP fusion).
solvers: [dkpmv, dkpmv_no_refine, min3p, min3p_refine, pnp_fusion_refine]
# null: per object the newest trained run <checkpoints_dir>/<object>/*/best.pt, else the
# shipped weights (weights/<object>.pt, weights/manifest.json); pretrained: the shipped
# weights; a file or run folder: that checkpoint (with object=).
checkpoint: null
checkpoints_dir: outputs/train
# SAT networks label each view with its own symmetry element; auto (symmetric object,
# checkpoint trained with sat=true) gives every solver the object's symmetry group so it
# resolves each view's element (dkpmv.pose). false = one labelling for all views.
symmetric_fusion: auto        # auto | true | false
workers: 2
shard: 0
num_shards: 1
device: auto

data:
  robi_root: null
  synthetic_root: data/synthetic
  models_root: null
  render_if_missing: true
  test_scenes: 10
  test_views: 8
  test_seed: 100000
  render_scale: 0.5

protocol:
  visibility_threshold: 0.75
  visibility_aggregation: max   # max | mean | min over the chosen views
  add_mode: min_sym             # min_sym (min over symmetric GTs) | adds

# pipeline: dkpmv.pipeline.PipelineConfig's fields and defaults (the schema is generated
# from it), e.g. pipeline.score_gate_px=6 pipeline.dedup=suppress

hydra:
  run:
    dir: outputs/eval/${sensor.name}_${views}views/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/eval/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${sensor.name}_${views}views_${hydra.job.num}
  job:
    chdir: false
