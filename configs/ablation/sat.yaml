# Table III: symmetry-aware training (SAT) on/off over keypoint counts, on a symmetric
# object, 4 views, our solver. Schema dkpmv.ablation.AblationSpec.
defaults:
  - schema
  - _self_

name: sat
title: "Table III — SAT on/off over keypoint counts (Tube fitting, 4 views, solver dkpmv)"
paper: "Tube fitting, 256 keypoints, (5mm,10°): 53.6 without SAT, 89.4 with SAT"
object: tube_fitting
train: []
eval: [views=4, "solvers=[dkpmv]"]
variants:
  - {name: no_sat, label: "w/o SAT", train: [sat=false]}
  - {name: sat, label: "SAT", train: [sat=true]}
grid:
  - {name: N, key: data.num_keypoints, values: [64, 128, 256], target: train}
