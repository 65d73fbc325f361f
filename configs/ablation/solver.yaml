# Table V: pose solvers on the same detections, keypoints and tracks (one model, one
# evaluation run: every solver of the list is scored on identical inputs); one row each.
# Schema dkpmv.ablation.AblationSpec.
defaults:
  - schema
  - _self_

name: solver
title: "Table V — solvers on the same keypoints (Gear, 4 views)"
paper: "ROBI Ensenso, 4 views, (5mm,10°): ours 88.7 vs Min3P (gP3P RANSAC) 73.2"
object: gear
train: []
eval: [views=4]
variants:
  - name: all_solvers
    label: "4 views"
    eval: ["solvers=[dkpmv,dkpmv_no_refine,min3p,min3p_refine,pnp_fusion,pnp_fusion_refine]"]
