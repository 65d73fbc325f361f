# Evaluate the multi-view pipeline with the ROBI protocol (DESIGN.md §1 step 6):
#   python scripts/eval_robi.py views=4 sensor=ensenso            # every object with weights
#   python scripts/eval_robi.py views=4 checkpoint=pretrained      # the shipped weights only
#   python scripts/eval_robi.py object=gear views=8 checkpoint=outputs/train/gear/<run>
#   python scripts/eval_robi.py data.robi_root=/data/ROBI paths.models_root=/data/ROBI/models
#   python scripts/eval_robi.py -m views=4,8 sensor=ensenso,realsense   # Tables I/II
#   python scripts/eval_robi.py keypoints=oracle object=gear views=4   # GT keypoints, no checkpoint
# Real ROBI is used when data.robi_root exists, else the embedded synthetic test set
# (rendered on first use). Schema: dkpmv.eval.config.EvalConfig, which holds the defaults
# (not restated here): views=4, view_seed=0, solvers=[dkpmv, dkpmv_tight, dkpmv_no_refine, min3p,
# min3p_refine, pnp_fusion_refine] (the first fills the main table; all run on the same
# detections, keypoints and tracks: Table V), checkpoint=null (per object the newest
# <checkpoints_dir>/<object>/*/best.pt, else the shipped weights; pretrained: the shipped
# weights; a file or run folder: that checkpoint, with object=), checkpoints_dir=
# <paths.outputs_root>/train, symmetric_fusion=null (auto: give the solvers the symmetry
# group when the object is symmetric and the checkpoint was trained with SAT; true|false
# force it), workers=2, shard=0, num_shards=1, device=auto, data.* (robi_root,
# synthetic_root=<paths.data_root>/synthetic, the synthetic test set's test_scenes/
# test_views/test_seed/render_scale), protocol.* (visibility_threshold=0.75,
# visibility_aggregation=max|mean|min, add_mode=min_sym|adds) and pipeline.* (the fields
# of dkpmv.pipeline.PipelineConfig, e.g. pipeline.score_gate_px=6 pipeline.dedup=suppress).
defaults:
  - eval_schema
  - paths: default
  - sensor: ensenso
  - detector: gt
  - matching: default
  - object: null        # null = every object; object=gear picks configs/object/gear.yaml
  - keypoints: network  # network (trained checkpoint) | oracle (ground truth, configs/keypoints)
  # Every shipped solver config, by name; `solvers` picks the ones to run.
  # Change one: solver_configs.dkpmv.config.tau1_px=6; add one:
  # +solver@solver_configs.dkpmv_fast=dkpmv_fast 'solvers=[dkpmv,dkpmv_fast]'
  - /solver@solver_configs.dkpmv: dkpmv
  - /solver@solver_configs.dkpmv_no_refine: dkpmv_no_refine
  - /solver@solver_configs.dkpmv_tight: dkpmv_tight
  - /solver@solver_configs.min3p: min3p
  - /solver@solver_configs.min3p_refine: min3p_refine
  - /solver@solver_configs.pnp_fusion: pnp_fusion
  - /solver@solver_configs.pnp_fusion_refine: pnp_fusion_refine
  - _self_

hydra:
  run:
    dir: ${paths.outputs_root}/eval/${sensor.name}_${views}views/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/eval/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${sensor.name}_${views}views_${hydra.job.num}
  job:
    chdir: false
