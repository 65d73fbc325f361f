# 4 vs 8 views: one trained model (both variants share the training overrides, so one
# training folder), evaluated on 4 and on 8 views of the same scenes.
# Schema dkpmv.ablation.AblationSpec.
defaults:
  - schema
  - _self_

name: views
title: "4 vs 8 views (Gear, solver dkpmv)"
paper: "ROBI Ensenso, ADD / (5mm,10°): 4 views 93.0 / 88.7, 8 views 94.0 / 92.0"
object: gear
train: []
eval: ["solvers=[dkpmv]"]
variants:
  - {name: views4, label: "4 views", eval: [views=4]}
  - {name: views8, label: "8 views", eval: [views=8]}
