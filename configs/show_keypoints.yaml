# Predicted keypoints beside their labels, error-coloured, for checkpoints side by side
# (the paper's Figs. 3, 7, 8; rows = test crops, columns = checkpoints):
#   python scripts/show_keypoints.py object=gear \
#     'checkpoints=[pretrained,outputs/train/gear/<run>]' 'labels=[shipped,my run]' num_crops=16
#   python scripts/show_keypoints.py object=tube_fitting \
#     'checkpoints=[outputs/train/tube_fitting/sat_on,outputs/train/tube_fitting/sat_off]'
# Colours: <= 1 grid cell green, <= 2 yellow, < 4 orange, >= 4 red (dkpmv.visualize);
# labels are cyan rings. Schema (fields and defaults): dkpmv.show_keypoints.ShowKeypointsConfig.
defaults:
  - show_keypoints_schema
  - object: gear
  - sensor: ensenso
  - paths: default            # meshes: paths.models_root; pretrained: <paths.weights>/<object>.pt
  - _self_

out: ${paths.outputs_root}/show_keypoints/${object.name}/keypoints.png

hydra:
  run:
    dir: ${paths.outputs_root}/show_keypoints/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
