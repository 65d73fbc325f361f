# Table V: pose solvers on the same detections, keypoints and tracks (one model, one
# evaluation run: every solver of the list is scored on identical inputs); one row each.
# Schema dkpmv.ablation.AblationSpec; solver_notes say which paper variant each row is.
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
    eval:
      - "+solver@solver_configs.min3p_plain=min3p_plain"
      - "+solver@solver_configs.min3p_plain_refine=min3p_plain_refine"
      - "solvers=[dkpmv,dkpmv_no_refine,min3p_plain,min3p_plain_refine,min3p,min3p_refine,pnp_fusion,pnp_fusion_refine]"
solver_notes:
  dkpmv: "Ours (paper: Ours): stages 1-3, noise-adaptive gates, IRLS-LM stage 3"
  dkpmv_no_refine: "Ours w/o NO (paper: Ours w/o NO): stages 1-2, no stage 3"
  min3p_plain: "Min3P w/o NO (paper: Min3P): gP3P in plain MSAC RANSAC, no LO, no refinement"
  min3p_plain_refine: "Min3P w/ NO (paper: Min3P + NO): min3p_plain + our stage 3"
  min3p: "not in the paper: PoseLib LO-RANSAC (gP3P) + its Cauchy bundle adjustment"
  min3p_refine: "not in the paper: PoseLib LO-RANSAC + bundle adjustment + our stage 3"
  pnp_fusion: "not in the paper: per-view OpenCV PnP RANSAC, best multi-view pose"
  pnp_fusion_refine: "not in the paper: per-view PnP fusion + our stage 3"
