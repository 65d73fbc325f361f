# Table IV: the keypoint graph's node update, attentional aggregation vs max-aggregation
# EdgeConv (CheckerPose's), at equal budgets, 4 views, our solver.
# Schema dkpmv.ablation.AblationSpec.
defaults:
  - schema
  - _self_

name: gnn
title: "Table IV — attention vs EdgeConv node updates (Zigzag, 4 views, solver dkpmv)"
paper: "ROBI, 4 views, (2mm,3°): 45.2 with EdgeConv, 48.0 with attention"
object: zigzag
train: []
eval: [views=4, "solvers=[dkpmv]"]
variants:
  - {name: edgeconv, label: "EdgeConv (max)", train: [gnn=edgeconv]}
  - {name: attention, label: "attention", train: [gnn=attention]}
