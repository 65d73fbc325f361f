# Predicted keypoints beside their labels, error-coloured, for checkpoints side by side
# (the paper's Figs. 3, 7, 8; rows = test crops, columns = checkpoints):
#   python scripts/show_keypoints.py object=gear \
#     'checkpoints=[pretrained,outputs/train/gear/<run>]' 'labels=[shipped,my run]' num_crops=16
#   python scripts/show_keypoints.py object=tube_fitting \
#     'checkpoints=[outputs/train/tube_fitting/sat_on,outputs/train/tube_fitting/sat_off]'
# Colours: <= 1 grid cell green, <= 2 yellow, < 4 orange, >= 4 red (dkpmv.visualize);
# labels are cyan rings. Schema: dkpmv.show_keypoints.ShowKeypointsConfig.
defaults:
  - show_keypoints_schema
  - object: gear
  - sensor: ensenso
  - paths: default            # meshes: paths.models_root; pretrained: <paths.weights>/<object>.pt
  - _self_

checkpoints: [pretrained]   # pretrained (weights/<object>.pt) | a run folder | a .pt file
labels: []                  # one column title per checkpoint; [] = from the checkpoints
num_crops: 16
seed: 0
min_visibility: 0.75        # preferred instances (ROBI's valid-GT rule); others fill up
data_root: ${paths.data_root}/synthetic   # ROBI test layout <root>/<RobiName>/Scene_<k>/
max_scenes: null            # null = every scene
panel_px: 256               # panels drawn at the smallest integer zoom reaching this size
device: auto
out: ${paths.outputs_root}/show_keypoints/${object.name}/keypoints.png

hydra:
  run:
    dir: ${paths.outputs_root}/show_keypoints/${object.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
