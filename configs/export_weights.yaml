# Ship a training run as the object's pretrained weights (weights/<object>.pt + manifest):
#   python scripts/export_weights.py object=gear run=outputs/train/gear/zoo_tiny \
#     'eval_dirs=[outputs/eval/zoo/gear_4views,outputs/eval/zoo/gear_8views]'
# The training command and time are read from the run's Hydra folders; float16 is kept
# only when it raises the validation error by at most max_half_error_increase_px.
# Schema: dkpmv.export_weights.ExportConfig.
defaults:
  - export_weights_schema
  - object: gear
  - paths: default
  - _self_

run: ${paths.outputs_root}/train/${object.name}/zoo_tiny
half: true
max_half_error_increase_px: 0.02
val_crops: null
render_command: python scripts/render_synthetic.py object=${object.name} split=train num_scenes=200 views=4
machine: null
commit: null
eval_dirs: []
weights_dir: ${paths.weights}   # null = $DKPMV_WEIGHTS, else weights/

hydra:
  run:
    dir: ${paths.outputs_root}/export_weights/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
